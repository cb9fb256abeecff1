//! Training the camera's segmenter. The paper uses Mask R-CNN; we cannot download its
//! weights, so [`net::SegNet`] (a compact U-Net, reasons in its docs) is trained here with
//! burn on frames from the synthetic camera ([`vision::SyntheticCamera`]) and exported to ONNX
//! by our own writer ([`onnx`]). What its output means and how the station runs it are
//! `vision::segmentation` and `vision::segmenter`.
//!
//! - [`train`]: `train segmenter` — data, the training loop, the held-out evaluation.

pub mod net;
pub mod onnx;
pub mod train;
