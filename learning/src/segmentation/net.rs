//! The segmenter: a compact encoder–decoder (a small U-Net) giving per-pixel class logits.
//!
//! Why not Mask R-CNN, the paper's model: a ResNet-50 Mask R-CNN needs about 130 GMAC a frame
//! at 320×240, seconds on a 2-core CPU. Our scene has one tool and twelve targets that never
//! overlap one another, so semantic classes plus connected components give the instances; a
//! U-Net of about 0.2 GMAC runs in real time on the station's CPU and learns from a few
//! thousand synthetic frames. Layers (H×W the input size, which must be a multiple of 8):
//!
//! ```text
//! e1 = relu(conv3×3/2  3→12)            H/2   edges, colours
//! e2 = relu(conv3×3/2 12→24)            H/4
//! e3 = relu(conv3×3/2 24→32)            H/8
//! e4 = relu(conv3×3 dilation 2, 32→32)  H/8   context (≈ 40 px receptive field)
//! d2 = relu(conv3×3 [up(e4), e2] →24)   H/4   skip connections keep the edges
//! d1 = relu(conv3×3 [up(d2), e1] →12)   H/2
//! h  = relu(conv1×1 [up(d1), image] →16) H    full-resolution boundaries from the pixels
//! logits = conv1×1 16→4                  H
//! ```
//!
//! `up` repeats each value 2×2 (ONNX `Resize`, nearest). The exporter in [`super::onnx`]
//! writes exactly these layers.

use burn::module::{Module, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::relu;
use twin::noise::NoiseSource;
use vision::Class;
use vision::segmentation::planar;

/// One convolution as the exporter needs it.
#[derive(Clone, Copy, Debug)]
pub struct ConvShape {
    pub name: &'static str,
    pub input: usize,
    pub output: usize,
    pub kernel: usize,
    pub stride: usize,
    pub dilation: usize,
}

impl ConvShape {
    pub fn padding(&self) -> usize {
        self.dilation * (self.kernel / 2)
    }
}

pub const LAYERS: [ConvShape; 8] = [
    ConvShape {
        name: "e1",
        input: 3,
        output: 12,
        kernel: 3,
        stride: 2,
        dilation: 1,
    },
    ConvShape {
        name: "e2",
        input: 12,
        output: 24,
        kernel: 3,
        stride: 2,
        dilation: 1,
    },
    ConvShape {
        name: "e3",
        input: 24,
        output: 32,
        kernel: 3,
        stride: 2,
        dilation: 1,
    },
    ConvShape {
        name: "e4",
        input: 32,
        output: 32,
        kernel: 3,
        stride: 1,
        dilation: 2,
    },
    ConvShape {
        name: "d2",
        input: 32 + 24,
        output: 24,
        kernel: 3,
        stride: 1,
        dilation: 1,
    },
    ConvShape {
        name: "d1",
        input: 24 + 12,
        output: 12,
        kernel: 3,
        stride: 1,
        dilation: 1,
    },
    ConvShape {
        name: "h",
        input: 12 + 3,
        output: 16,
        kernel: 1,
        stride: 1,
        dilation: 1,
    },
    ConvShape {
        name: "logits",
        input: 16,
        output: Class::COUNT,
        kernel: 1,
        stride: 1,
        dilation: 1,
    },
];

#[derive(Module, Debug)]
pub struct SegNet {
    pub e1: Conv2d,
    pub e2: Conv2d,
    pub e3: Conv2d,
    pub e4: Conv2d,
    pub d2: Conv2d,
    pub d1: Conv2d,
    pub h: Conv2d,
    pub logits: Conv2d,
}

/// He-initialised convolution from our seeded generator (reproducible across threads).
fn conv(shape: &ConvShape, rng: &mut NoiseSource, device: &Device) -> Conv2d {
    let fan_in = shape.input * shape.kernel * shape.kernel;
    let std = (2.0 / fan_in as f64).sqrt();
    let n = shape.output * fan_in;
    let weights: Vec<f32> = (0..n).map(|_| (std * rng.gaussian()) as f32).collect();
    let weight = Tensor::from_data(
        TensorData::new(
            weights,
            [shape.output, shape.input, shape.kernel, shape.kernel],
        ),
        device,
    );
    let p = shape.padding();
    Conv2d {
        weight: Param::from_tensor(weight),
        bias: Some(Param::from_tensor(Tensor::zeros([shape.output], device))),
        stride: [shape.stride; 2],
        kernel_size: [shape.kernel; 2],
        dilation: [shape.dilation; 2],
        groups: 1,
        padding: PaddingConfig2d::Explicit(p, p, p, p),
    }
}

/// Each value repeated 2×2: `[b, c, h, w] → [b, c, 2h, 2w]`.
fn up(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    x.reshape([b, c, h, 1, w, 1])
        .expand([b, c, h, 2, w, 2])
        .reshape([b, c, 2 * h, 2 * w])
}

impl SegNet {
    pub fn new(seed: u64, device: &Device) -> Self {
        let mut rng = NoiseSource::new(seed);
        let mut next = |i: usize| conv(&LAYERS[i], &mut rng, device);
        SegNet {
            e1: next(0),
            e2: next(1),
            e3: next(2),
            e4: next(3),
            d2: next(4),
            d1: next(5),
            h: next(6),
            logits: next(7),
        }
    }

    /// `[b, 3, H, W]` RGB in [0, 1] → `[b, 4, H, W]` class logits.
    pub fn forward(&self, image: Tensor<4>) -> Tensor<4> {
        let e1 = relu(self.e1.forward(image.clone()));
        let e2 = relu(self.e2.forward(e1.clone()));
        let e3 = relu(self.e3.forward(e2.clone()));
        let e4 = relu(self.e4.forward(e3));
        let d2 = relu(self.d2.forward(Tensor::cat(vec![up(e4), e2], 1)));
        let d1 = relu(self.d1.forward(Tensor::cat(vec![up(d2), e1], 1)));
        let h = relu(self.h.forward(Tensor::cat(vec![up(d1), image], 1)));
        self.logits.forward(h)
    }

    /// The layers in [`LAYERS`] order, for the exporter.
    pub fn convs(&self) -> [&Conv2d; 8] {
        [
            &self.e1,
            &self.e2,
            &self.e3,
            &self.e4,
            &self.d2,
            &self.d1,
            &self.h,
            &self.logits,
        ]
    }

    /// Multiply–accumulates for one `width × height` frame.
    pub fn macs(width: usize, height: usize) -> usize {
        let scale = [2, 4, 8, 8, 4, 2, 1, 1];
        LAYERS
            .iter()
            .zip(scale)
            .map(|(l, s)| (width / s) * (height / s) * l.output * l.input * l.kernel * l.kernel)
            .sum()
    }
}

/// An RGB frame as the network's `[1, 3, H, W]` input in [0, 1].
pub fn image_tensor(rgb: &[u8], width: usize, height: usize, device: &Device) -> Tensor<4> {
    Tensor::from_data(
        TensorData::new(planar(rgb, width, height), [1, 3, height, width]),
        device,
    )
}
