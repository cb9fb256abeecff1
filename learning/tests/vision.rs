//! The segmenter through ONNX Runtime: our export agrees with burn, a torchvision-style
//! Mask R-CNN export is read, and wrong or broken files are refused with a clear error.

use learning::segmentation::net::SegNet;
use learning::segmentation::onnx::{self, Dim, float_tensor, int64_tensor, node, value_info};
use learning::segmentation::train::{burn_logits, onnx_vs_burn};
use prost::Message;
use vision::onnx::{FLOAT, GraphProto, INT64};
use vision::segmenter::{Segmenter, Signature, VisionError};
use vision::{CameraCalibration, Class, Frame, Randomisation, SyntheticCamera};

fn write(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.path().join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn the_onnx_export_agrees_with_burn() {
    let net = SegNet::new(11, &learning::nets::default_device());
    let dir = tempfile::tempdir().unwrap();
    let path = write(&dir, "seg.onnx", &onnx::export_segnet(&net, &[]));
    let cal = CameraCalibration::board_camera();
    let frame = SyntheticCamera::new(cal.clone(), Randomisation::evaluation(), 3)
        .render(&twin::board::HOME);
    let segmenter = Segmenter::open(&path, None, cal.width, cal.height).unwrap();
    assert_eq!(segmenter.signature, Signature::Ours);
    let max = onnx_vs_burn(&net, &path, None, &frame.frame).unwrap();
    let from_burn = burn_logits(&net, &frame.frame.rgb, cal.width, cal.height);
    let scale = from_burn.iter().map(|v| v.abs()).fold(0.0f32, f32::max);
    assert!(scale > 0.01, "logits not trivially zero");
    assert!(max < 1e-4, "max |onnx - burn| = {max}");
}

/// A graph with a torchvision Mask R-CNN export's signature: one detection, label 3 (a target),
/// whose mask is the image's red channel.
fn mask_rcnn_like() -> Vec<u8> {
    let graph = GraphProto {
        node: vec![
            node("Identity", "boxes", &["boxes.value"], &["boxes"], vec![]),
            node("Identity", "labels", &["labels.value"], &["labels"], vec![]),
            node("Identity", "scores", &["scores.value"], &["scores"], vec![]),
            node(
                "Slice",
                "red",
                &["images", "red.starts", "red.ends", "red.axes"],
                &["red"],
                vec![],
            ),
            node(
                "Unsqueeze",
                "masks",
                &["red", "masks.axes"],
                &["masks"],
                vec![],
            ),
        ],
        name: "mask-rcnn-like".into(),
        initializer: vec![
            float_tensor("boxes.value", &[1, 4], vec![0.0, 0.0, 320.0, 240.0]),
            int64_tensor("labels.value", vec![3]),
            float_tensor("scores.value", &[1], vec![0.9]),
            int64_tensor("red.starts", vec![0]),
            int64_tensor("red.ends", vec![1]),
            int64_tensor("red.axes", vec![0]),
            int64_tensor("masks.axes", vec![1]),
        ],
        input: vec![value_info(
            "images",
            FLOAT,
            &[Dim::Fixed(3), Dim::Free("height"), Dim::Free("width")],
        )],
        output: vec![
            value_info("boxes", FLOAT, &[Dim::Free("n"), Dim::Fixed(4)]),
            value_info("labels", INT64, &[Dim::Free("n")]),
            value_info("scores", FLOAT, &[Dim::Free("n")]),
            value_info(
                "masks",
                FLOAT,
                &[
                    Dim::Free("n"),
                    Dim::Fixed(1),
                    Dim::Free("height"),
                    Dim::Free("width"),
                ],
            ),
        ],
    };
    onnx::model(graph, "test double of a torchvision export", &[]).encode_to_vec()
}

#[test]
fn a_mask_rcnn_export_is_read_as_detections() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(&dir, "maskrcnn.onnx", &mask_rcnn_like());
    let mut segmenter = Segmenter::open(&path, None, 320, 240).unwrap();
    assert!(matches!(segmenter.signature, Signature::MaskRcnn { .. }));
    // A red square on black: the detection's mask is exactly the square.
    let (w, h) = (320, 240);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 100..140 {
        for x in 150..200 {
            rgb[3 * (y * w + x)] = 255;
        }
    }
    let seg = segmenter
        .segment(&Frame {
            width: w,
            height: h,
            rgb,
            depth_m: None,
        })
        .unwrap();
    let targets = seg
        .classes
        .iter()
        .filter(|&&c| c == Class::Target as u8)
        .count();
    assert_eq!(targets, 40 * 50);
    assert!(seg.is(120 * w + 170, Class::Target) && seg.is(10 * w + 10, Class::Background));
    // A low-scoring detection is ignored.
    segmenter.min_score = 0.95;
    let seg = segmenter
        .segment(&Frame {
            width: w,
            height: h,
            rgb: vec![255; w * h * 3],
            depth_m: None,
        })
        .unwrap();
    assert!(seg.classes.iter().all(|&c| c == Class::Background as u8));
}

#[test]
fn wrong_and_broken_model_files_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    // A valid ONNX model with another signature.
    let graph = GraphProto {
        node: vec![node("Relu", "relu", &["x"], &["y"], vec![])],
        name: "other".into(),
        input: vec![value_info("x", FLOAT, &[Dim::Fixed(1), Dim::Fixed(10)])],
        output: vec![value_info("y", FLOAT, &[Dim::Fixed(1), Dim::Fixed(10)])],
        ..Default::default()
    };
    let other = write(
        &dir,
        "other.onnx",
        &onnx::model(graph, "", &[]).encode_to_vec(),
    );
    let err = Segmenter::open(&other, None, 320, 240)
        .err()
        .expect("refused");
    assert!(matches!(err, VisionError::Signature { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("other.onnx") && text.contains("x ") && text.contains("y "),
        "{text}"
    );
    // A truncated copy of a real model.
    let bytes = onnx::export_segnet(&SegNet::new(1, &learning::nets::default_device()), &[]);
    let truncated = write(&dir, "truncated.onnx", &bytes[..bytes.len() / 2]);
    let err = Segmenter::open(&truncated, None, 320, 240)
        .err()
        .expect("refused");
    assert!(matches!(err, VisionError::Corrupt { .. }), "{err}");
    assert!(err.to_string().contains("truncated.onnx"), "{err}");
    // Not a file at all.
    let err = Segmenter::open(&dir.path().join("absent.onnx"), None, 320, 240)
        .err()
        .expect("refused");
    assert!(err.to_string().contains("absent.onnx"), "{err}");
}
