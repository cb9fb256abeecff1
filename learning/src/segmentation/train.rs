//! `train segmenter`: synthetic frames, the training loop and the held-out evaluation.
//!
//! Read top to bottom: render the training set with domain randomisation; train on random
//! 160×120 crops (the network is fully convolutional, and a crop costs a quarter of a frame)
//! with class-weighted cross-entropy and Adam; export to ONNX; check the ONNX file against
//! burn on a frame; evaluate the file through ONNX Runtime on frames rendered with a seed the
//! training never saw.

use std::path::Path;
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::log_softmax;
use serde::{Deserialize, Serialize};
use twin::noise::NoiseSource;
use vision::{
    CameraCalibration, Class, LabelledFrame, Randomisation, SyntheticCamera, random_tool_pose,
};

use vision::segmentation::{IOU_CLASSES, IouCounts, MIN_TIP_PIXELS, locate_tip, planar};
use vision::segmenter::{Segmenter, VisionError};

use super::net::{SegNet, image_tensor};
use crate::Interrupt;
use crate::nets::{default_device, to_vec, training_device};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmenterConfig {
    /// Training frames rendered (each seen as many random crops).
    pub frames: usize,
    pub steps: usize,
    pub batch: usize,
    pub crop_width: usize,
    pub crop_height: usize,
    pub learning_rate: f64,
    /// Cross-entropy weights for background, shaft, tip, target: the small classes count more
    /// so that the thin shaft and the tip are not given up for the board.
    pub class_weights: [f32; 4],
}

impl Default for SegmenterConfig {
    fn default() -> Self {
        SegmenterConfig {
            frames: 1200,
            steps: 1500,
            batch: 8,
            crop_width: 160,
            crop_height: 120,
            learning_rate: 3e-3,
            class_weights: [1.0, 2.0, 4.0, 2.0],
        }
    }
}

/// Seeds of training frames and evaluation frames never meet: evaluation sets the top bit.
const EVALUATION_SEED_BIT: u64 = 1 << 63;

/// Renders `n` labelled frames from `seed` with `randomisation`, on two threads.
pub fn render_frames(
    n: usize,
    seed: u64,
    randomisation: &Randomisation,
    on_frame: &(dyn Fn() + Sync),
) -> Vec<LabelledFrame> {
    let per_thread = n.div_ceil(2).max(1);
    let mut out: Vec<Option<LabelledFrame>> = vec![None; n];
    std::thread::scope(|scope| {
        for (t, chunk) in out.chunks_mut(per_thread).enumerate() {
            let randomisation = randomisation.clone();
            scope.spawn(move || {
                for (k, slot) in chunk.iter_mut().enumerate() {
                    // Each frame has its own seed, so the set does not depend on the thread count.
                    let index = (t * per_thread + k) as u64;
                    let frame_seed = seed.wrapping_mul(1_000_003).wrapping_add(index);
                    let mut rng = NoiseSource::new(frame_seed);
                    let q = random_tool_pose(&mut rng);
                    let mut camera = SyntheticCamera::new(
                        CameraCalibration::board_camera(),
                        randomisation.clone(),
                        frame_seed,
                    );
                    *slot = Some(camera.render(&q));
                    on_frame();
                }
            });
        }
    });
    out.into_iter()
        .map(|f| f.expect("every slot rendered"))
        .collect()
}

/// One crop batch as (images `[b, 3, h, w]`, weighted one-hot `[b, 4, h, w]`, weight sum).
fn batch(
    frames: &[LabelledFrame],
    config: &SegmenterConfig,
    rng: &mut NoiseSource,
    device: &Device,
) -> (Tensor<4>, Tensor<4>, f32) {
    let (cw, ch) = (config.crop_width, config.crop_height);
    let mut images = Vec::with_capacity(config.batch * 3 * cw * ch);
    let mut targets = vec![0f32; config.batch * Class::COUNT * cw * ch];
    let mut weight_sum = 0f32;
    for b in 0..config.batch {
        let f = &frames[(rng.uniform() * frames.len() as f64) as usize % frames.len()];
        let (w, h) = (f.frame.width, f.frame.height);
        // Crop origins on the 8-pixel grid, like whole frames, so the stride-8 layers see the
        // same phase in training and in use.
        let x0 = 8 * ((rng.uniform() * ((w - cw) / 8 + 1) as f64) as usize).min((w - cw) / 8);
        let y0 = 8 * ((rng.uniform() * ((h - ch) / 8 + 1) as f64) as usize).min((h - ch) / 8);
        let mut crop = Vec::with_capacity(cw * ch * 3);
        for y in y0..y0 + ch {
            crop.extend_from_slice(&f.frame.rgb[3 * (y * w + x0)..3 * (y * w + x0 + cw)]);
        }
        images.extend(planar(&crop, cw, ch));
        for y in 0..ch {
            for x in 0..cw {
                let c = f.classes[(y0 + y) * w + x0 + x] as usize;
                let weight = config.class_weights[c];
                targets[((b * Class::COUNT + c) * ch + y) * cw + x] = weight;
                weight_sum += weight;
            }
        }
    }
    (
        Tensor::from_data(TensorData::new(images, [config.batch, 3, ch, cw]), device),
        Tensor::from_data(
            TensorData::new(targets, [config.batch, Class::COUNT, ch, cw]),
            device,
        ),
        weight_sum,
    )
}

/// What a training run reports after each step.
pub struct Progress {
    pub step: usize,
    pub loss: f64,
}

/// Trains a segmenter on `frames`. Stops early (returning what it has) when interrupted.
pub fn train_segmenter(
    frames: &[LabelledFrame],
    config: &SegmenterConfig,
    seed: u64,
    interrupt: &Interrupt,
    on_step: &mut dyn FnMut(Progress),
) -> (SegNet, usize) {
    let device = training_device();
    let mut net = SegNet::new(seed, &device);
    let mut optimizer = AdamConfig::new().init();
    let mut rng = NoiseSource::new(seed ^ 0x5E6);
    let mut steps_done = 0;
    for step in 0..config.steps {
        if interrupt.is_set() {
            break;
        }
        // Step decay: full rate, then a third after 60 %, a tenth after 85 %.
        let progress = step as f64 / config.steps as f64;
        let lr = config.learning_rate
            * if progress < 0.6 {
                1.0
            } else if progress < 0.85 {
                0.3
            } else {
                0.1
            };
        let (images, targets, weight_sum) = batch(frames, config, &mut rng, &device);
        let log_p = log_softmax(net.forward(images), 1);
        let loss = -(log_p * targets).sum() / weight_sum;
        let loss_value = to_vec(loss.clone())[0] as f64;
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optimizer.step(lr, net, grads);
        steps_done = step + 1;
        on_step(Progress {
            step: steps_done,
            loss: loss_value,
        });
    }
    (net, steps_done)
}

/// Largest absolute difference between burn's logits for `net` and ONNX Runtime's for the
/// exported `model`, on one frame.
pub fn onnx_vs_burn(
    net: &SegNet,
    model: &Path,
    library: Option<&Path>,
    frame: &vision::Frame,
) -> Result<f64, VisionError> {
    let burn = burn_logits(net, &frame.rgb, frame.width, frame.height);
    let onnx = Segmenter::open(model, library, frame.width, frame.height)?.logits(frame)?;
    Ok(burn
        .iter()
        .zip(&onnx)
        .map(|(a, b)| (a - b).abs() as f64)
        .fold(0.0, f64::max))
}

/// Logits of `net` (burn, CPU) for one frame, `[4 · H · W]`.
pub fn burn_logits(net: &SegNet, rgb: &[u8], width: usize, height: usize) -> Vec<f32> {
    let device = default_device();
    let net = net.clone().to_device(&device);
    to_vec(net.forward(image_tensor(rgb, width, height, &device)))
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Evaluation {
    pub images: usize,
    pub seed: u64,
    /// IoU per class over all the frames' pixels: tool (shaft and tip), shaft, tip, target.
    pub iou: std::collections::BTreeMap<String, f64>,
    /// Mean distance of the located tip from the forward-kinematics tip, over frames where
    /// the tip was found.
    pub tip_error_mm: f64,
    pub tip_error_p95_mm: f64,
    /// Frames in which the tip was found (the rest have it hidden or out of view).
    pub tip_found: usize,
    pub tip_visible: usize,
    /// Inference rate through ONNX Runtime (segmentation only, not rendering).
    pub fps: f64,
}

/// Evaluates an ONNX model through ONNX Runtime on `images` fresh held-out frames.
pub fn evaluate(
    model: &Path,
    library: Option<&Path>,
    images: usize,
    seed: u64,
    on_frame: &(dyn Fn() + Sync),
) -> Result<Evaluation, VisionError> {
    let calibration = CameraCalibration::board_camera();
    let mut segmenter = Segmenter::open(model, library, calibration.width, calibration.height)?;
    let frames = render_frames(
        images,
        seed | EVALUATION_SEED_BIT,
        &Randomisation::evaluation(),
        on_frame,
    );
    let mut counts = IouCounts::default();
    let mut errors = Vec::new();
    let mut tip_visible = 0;
    for f in &frames {
        let seg = segmenter.segment(&f.frame)?;
        counts.add(&seg.classes, &f.classes);
        let visible =
            f.classes.iter().filter(|&&c| c == Class::Tip as u8).count() >= MIN_TIP_PIXELS;
        tip_visible += visible as usize;
        if visible && let Some(tip) = locate_tip(&seg, &f.frame, &calibration) {
            errors.push((tip.world - f.tip_world).norm() * 1e3);
        }
    }
    // A second timed pass on the same frames, once the runtime is warm.
    let start = Instant::now();
    for f in &frames {
        segmenter.segment(&f.frame)?;
    }
    let warm_s = start.elapsed().as_secs_f64();
    errors.sort_by(f64::total_cmp);
    let mean = if errors.is_empty() {
        f64::NAN
    } else {
        errors.iter().sum::<f64>() / errors.len() as f64
    };
    let p95 = errors
        .get(((errors.len() as f64 * 0.95) as usize).min(errors.len().saturating_sub(1)))
        .copied()
        .unwrap_or(f64::NAN);
    Ok(Evaluation {
        images,
        seed,
        iou: IOU_CLASSES
            .iter()
            .enumerate()
            .map(|(k, name)| (name.to_string(), counts.iou(k)))
            .collect(),
        tip_error_mm: mean,
        tip_error_p95_mm: p95,
        tip_found: errors.len(),
        tip_visible,
        fps: frames.len() as f64 / warm_s.max(1e-9),
    })
}
