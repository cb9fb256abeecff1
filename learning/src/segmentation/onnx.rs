//! The ONNX exporter for [`SegNet`]: the graph, built from the protobuf messages that
//! `vision::onnx` declares (the loader there reads the same messages).

use prost::Message;
use vision::onnx::{
    AttributeProto, Dimension, FLOAT, GraphProto, INPUT_NAME, INT64, IR_VERSION, ModelProto,
    NodeProto, OPSET, OUTPUT_NAME, OperatorSetIdProto, StringStringEntryProto, TensorProto,
    TensorShapeProto, TensorTypeProto, TypeProto, ValueInfoProto, attribute_type,
};

use super::net::{LAYERS, SegNet};
use crate::nets::to_vec;

/// A dimension: a fixed size, or a named free one.
pub enum Dim {
    Fixed(i64),
    Free(&'static str),
}

pub fn value_info(name: &str, elem_type: i32, dims: &[Dim]) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type,
                shape: Some(TensorShapeProto {
                    dim: dims
                        .iter()
                        .map(|d| match d {
                            Dim::Fixed(v) => Dimension {
                                dim_value: Some(*v),
                                dim_param: None,
                            },
                            Dim::Free(p) => Dimension {
                                dim_value: None,
                                dim_param: Some((*p).into()),
                            },
                        })
                        .collect(),
                }),
            }),
        }),
    }
}

pub fn float_tensor(name: &str, dims: &[i64], data: Vec<f32>) -> TensorProto {
    TensorProto {
        dims: dims.to_vec(),
        data_type: FLOAT,
        float_data: data,
        name: name.into(),
        ..Default::default()
    }
}

pub fn int64_tensor(name: &str, data: Vec<i64>) -> TensorProto {
    TensorProto {
        dims: vec![data.len() as i64],
        data_type: INT64,
        int64_data: data,
        name: name.into(),
        ..Default::default()
    }
}

pub fn ints(name: &str, values: &[i64]) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        ints: values.to_vec(),
        r#type: attribute_type::INTS,
        ..Default::default()
    }
}

pub fn int(name: &str, value: i64) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        i: value,
        r#type: attribute_type::INT,
        ..Default::default()
    }
}

pub fn string(name: &str, value: &str) -> AttributeProto {
    AttributeProto {
        name: name.into(),
        s: value.as_bytes().to_vec(),
        r#type: attribute_type::STRING,
        ..Default::default()
    }
}

pub fn node(
    op: &str,
    name: &str,
    inputs: &[&str],
    outputs: &[&str],
    attribute: Vec<AttributeProto>,
) -> NodeProto {
    NodeProto {
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: outputs.iter().map(|s| s.to_string()).collect(),
        name: name.into(),
        op_type: op.into(),
        attribute,
    }
}

pub fn model(graph: GraphProto, doc: &str, metadata: &[(&str, String)]) -> ModelProto {
    ModelProto {
        ir_version: IR_VERSION,
        producer_name: "lapsim learning".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: doc.into(),
        graph: Some(graph),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        metadata_props: metadata
            .iter()
            .map(|(k, v)| StringStringEntryProto {
                key: (*k).into(),
                value: v.clone(),
            })
            .collect(),
    }
}

/// The segmenter as an ONNX graph: input `image` `[1, 3, H, W]` float in [0, 1], output
/// `class_logits` `[1, 4, H, W]` (H and W free, multiples of 8).
pub fn export_segnet(net: &SegNet, metadata: &[(&str, String)]) -> Vec<u8> {
    let mut initializer = Vec::new();
    let mut nodes = Vec::new();
    for (shape, conv) in LAYERS.iter().zip(net.convs()) {
        let w = to_vec(conv.weight.val());
        let b = to_vec(conv.bias.as_ref().expect("every layer has a bias").val());
        let k = shape.kernel as i64;
        initializer.push(float_tensor(
            &format!("{}.weight", shape.name),
            &[shape.output as i64, shape.input as i64, k, k],
            w,
        ));
        initializer.push(float_tensor(
            &format!("{}.bias", shape.name),
            &[shape.output as i64],
            b,
        ));
    }
    initializer.push(float_tensor("up.scales", &[4], vec![1.0, 1.0, 2.0, 2.0]));
    let conv_node = |name: &str, input: &str, output: &str| {
        let shape = LAYERS.iter().find(|l| l.name == name).expect("known layer");
        let p = shape.padding() as i64;
        node(
            "Conv",
            name,
            &[input, &format!("{name}.weight"), &format!("{name}.bias")],
            &[output],
            vec![
                ints("kernel_shape", &[shape.kernel as i64; 2]),
                ints("strides", &[shape.stride as i64; 2]),
                ints("dilations", &[shape.dilation as i64; 2]),
                ints("pads", &[p, p, p, p]),
            ],
        )
    };
    let relu =
        |name: &str, input: &str, output: &str| node("Relu", name, &[input], &[output], vec![]);
    let up = |name: &str, input: &str, output: &str| {
        node(
            "Resize",
            name,
            &[input, "", "up.scales"],
            &[output],
            vec![
                string("mode", "nearest"),
                string("coordinate_transformation_mode", "asymmetric"),
                string("nearest_mode", "floor"),
            ],
        )
    };
    let concat = |name: &str, a: &str, b: &str, output: &str| {
        node("Concat", name, &[a, b], &[output], vec![int("axis", 1)])
    };
    for (name, input) in [
        ("e1", INPUT_NAME),
        ("e2", "e1.out"),
        ("e3", "e2.out"),
        ("e4", "e3.out"),
    ] {
        nodes.push(conv_node(name, input, &format!("{name}.pre")));
        nodes.push(relu(
            &format!("{name}.relu"),
            &format!("{name}.pre"),
            &format!("{name}.out"),
        ));
    }
    for (name, below, skip) in [
        ("d2", "e4.out", "e2.out"),
        ("d1", "d2.out", "e1.out"),
        ("h", "d1.out", INPUT_NAME),
    ] {
        nodes.push(up(
            &format!("{name}.up"),
            below,
            &format!("{name}.upsampled"),
        ));
        nodes.push(concat(
            &format!("{name}.cat"),
            &format!("{name}.upsampled"),
            skip,
            &format!("{name}.in"),
        ));
        nodes.push(conv_node(
            name,
            &format!("{name}.in"),
            &format!("{name}.pre"),
        ));
        nodes.push(relu(
            &format!("{name}.relu"),
            &format!("{name}.pre"),
            &format!("{name}.out"),
        ));
    }
    nodes.push(conv_node("logits", "h.out", OUTPUT_NAME));
    let graph = GraphProto {
        node: nodes,
        name: "segnet".into(),
        initializer,
        input: vec![value_info(
            INPUT_NAME,
            FLOAT,
            &[
                Dim::Fixed(1),
                Dim::Fixed(3),
                Dim::Free("height"),
                Dim::Free("width"),
            ],
        )],
        output: vec![value_info(
            OUTPUT_NAME,
            FLOAT,
            &[
                Dim::Fixed(1),
                Dim::Fixed(4),
                Dim::Free("height"),
                Dim::Free("width"),
            ],
        )],
    };
    model(
        graph,
        "Board segmenter: per-pixel logits for background, shaft, tip, target.",
        metadata,
    )
    .encode_to_vec()
}
