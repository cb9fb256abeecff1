//! Inference through ONNX Runtime (`ort`, loaded at run time from the library that
//! `packaging/setup.sh` installs). Two model signatures are accepted:
//!
//! - **ours** (`learning`'s exporter): `image [1, 3, H, W]` → `class_logits [1, 4, H, W]`;
//! - **torchvision Mask R-CNN** as `torch.onnx.export` writes it: `images [3, H, W]` →
//!   `boxes [N, 4]`, `labels [N]` (int64), `scores [N]`, `masks [N, 1, H, W]`, with label 1 the
//!   shaft, 2 the tip and 3 a target (a clinic training on its own footage uses that order).
//!
//! Anything else is refused with the signature found, so a wrong file is never half-used.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::{Class, Frame};
use ort::session::Session;
use ort::value::{Tensor, TensorElementType, ValueType};
use prost::Message;

use crate::onnx::{INPUT_NAME, ModelProto, OUTPUT_NAME};
use crate::segmentation::{Segmentation, planar};

/// Where the ONNX Runtime library is looked for when no path is given: `ORT_DYLIB_PATH`,
/// then the place `packaging/setup.sh` installs it, then the loader's search path.
pub fn default_library() -> PathBuf {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        return PathBuf::from(p);
    }
    let installed = Path::new("/usr/local/lib/libonnxruntime.so");
    if installed.exists() {
        installed.to_path_buf()
    } else {
        PathBuf::from("libonnxruntime.so")
    }
}

#[derive(Debug, Clone, thiserror::Error)]
pub enum VisionError {
    #[error(
        "ONNX Runtime library not loaded from {path}: {message}. Install it with packaging/setup.sh \
         or point ORT_DYLIB_PATH at libonnxruntime.so"
    )]
    Library { path: String, message: String },
    #[error("{path}: cannot read the model: {message}")]
    Read { path: String, message: String },
    #[error("{path}: not a valid ONNX model (truncated or corrupt?): {message}")]
    Corrupt { path: String, message: String },
    #[error(
        "{path}: unsupported model signature {found}; expected ours (image [1,3,H,W] → class_logits [1,4,H,W]) or a torchvision Mask R-CNN export (images [3,H,W] → boxes, labels, scores, masks)"
    )]
    Signature { path: String, found: String },
    #[error("ONNX Runtime: {0}")]
    Runtime(String),
}

static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, VisionError>> = OnceLock::new();

/// Loads the ONNX Runtime library once per process. The first call's path wins (the library
/// cannot be swapped in a running process); later calls return its result.
pub fn init_runtime(library: Option<&Path>) -> Result<ort::environment::Environment, VisionError> {
    ENVIRONMENT
        .get_or_init(|| {
            let path = library
                .map(Path::to_path_buf)
                .unwrap_or_else(default_library);
            let library_error = |message: String| VisionError::Library {
                path: path.display().to_string(),
                message,
            };
            let builder = ort::init_from(&path).map_err(|e| library_error(e.to_string()))?;
            builder.build().map_err(|e| library_error(e.to_string()))
        })
        .clone()
}

/// Which of the two signatures a model has.
#[derive(Clone, Debug, PartialEq)]
pub enum Signature {
    Ours,
    MaskRcnn {
        input: String,
        boxes: String,
        labels: String,
        scores: String,
        masks: String,
    },
}

pub struct Segmenter {
    session: Session,
    pub signature: Signature,
    pub path: PathBuf,
    /// The input size the model is fed: frames of another size are scaled to it first.
    pub width: usize,
    pub height: usize,
    /// Detections below this score are ignored (Mask R-CNN models).
    pub min_score: f32,
}

fn describe(outlet: &ort::value::Outlet) -> String {
    match outlet.dtype() {
        ValueType::Tensor { ty, shape, .. } => {
            format!("{} {:?} {:?}", outlet.name(), ty, &shape[..])
        }
        other => format!("{} {other:?}", outlet.name()),
    }
}

fn tensor_of(outlet: &ort::value::Outlet) -> Option<(TensorElementType, Vec<i64>)> {
    match outlet.dtype() {
        ValueType::Tensor { ty, shape, .. } => Some((*ty, shape.to_vec())),
        _ => None,
    }
}

impl Segmenter {
    /// Opens `model` with the library from [`init_runtime`] (`library` or the default), checking
    /// the file and its signature. `width × height` is the size frames are scaled to.
    pub fn open(
        model: &Path,
        library: Option<&Path>,
        width: usize,
        height: usize,
    ) -> Result<Self, VisionError> {
        if width % 8 != 0 || height % 8 != 0 {
            return Err(VisionError::Runtime(format!(
                "the input size {width}×{height} must be a multiple of 8"
            )));
        }
        let environment = init_runtime(library)?;
        let path = model.display().to_string();
        let bytes = std::fs::read(model).map_err(|e| VisionError::Read {
            path: path.clone(),
            message: e.to_string(),
        })?;
        let decoded = ModelProto::decode(bytes.as_slice()).map_err(|e| VisionError::Corrupt {
            path: path.clone(),
            message: e.to_string(),
        })?;
        if decoded.graph.is_none() {
            return Err(VisionError::Corrupt {
                path,
                message: "the file has no graph".into(),
            });
        }
        let session = Session::builder(&environment)
            .map_err(|e| VisionError::Runtime(e.to_string()))?
            .with_intra_threads(2)
            .map_err(|e| VisionError::Runtime(e.to_string()))?
            .commit_from_memory(&bytes)
            .map_err(|e| VisionError::Corrupt {
                path: path.clone(),
                message: e.to_string(),
            })?;
        let signature = Self::signature(&session).ok_or_else(|| {
            let list =
                |o: &[ort::value::Outlet]| o.iter().map(describe).collect::<Vec<_>>().join(", ");
            VisionError::Signature {
                path: path.clone(),
                found: format!(
                    "inputs [{}], outputs [{}]",
                    list(session.inputs()),
                    list(session.outputs())
                ),
            }
        })?;
        Ok(Segmenter {
            session,
            signature,
            path: model.to_path_buf(),
            width,
            height,
            min_score: 0.5,
        })
    }

    fn signature(session: &Session) -> Option<Signature> {
        let (inputs, outputs) = (session.inputs(), session.outputs());
        if inputs.len() != 1 {
            return None;
        }
        let (in_ty, in_shape) = tensor_of(&inputs[0])?;
        if in_ty != TensorElementType::Float32 {
            return None;
        }
        if outputs.len() == 1 {
            let (out_ty, out_shape) = tensor_of(&outputs[0])?;
            let ours = in_shape.len() == 4
                && (in_shape[1] == 3)
                && out_ty == TensorElementType::Float32
                && out_shape.len() == 4
                && out_shape[1] == Class::COUNT as i64
                && inputs[0].name() == INPUT_NAME
                && outputs[0].name() == OUTPUT_NAME;
            return ours.then_some(Signature::Ours);
        }
        if outputs.len() == 4 && in_shape.len() == 3 && in_shape[0] == 3 {
            let find = |name: &str| outputs.iter().find(|o| o.name() == name);
            let (boxes, labels, scores, masks) = (
                find("boxes")?,
                find("labels")?,
                find("scores")?,
                find("masks")?,
            );
            let ok = tensor_of(boxes)?.1.len() == 2
                && tensor_of(labels)?.0 == TensorElementType::Int64
                && tensor_of(scores)?.1.len() == 1
                && tensor_of(masks)?.1.len() == 4;
            return ok.then(|| Signature::MaskRcnn {
                input: inputs[0].name().into(),
                boxes: boxes.name().into(),
                labels: labels.name().into(),
                scores: scores.name().into(),
                masks: masks.name().into(),
            });
        }
        None
    }

    fn run_ours(&mut self, input: Vec<f32>) -> Result<Vec<f32>, VisionError> {
        let runtime = |e: ort::Error| VisionError::Runtime(e.to_string());
        let tensor =
            Tensor::from_array(([1usize, 3, self.height, self.width], input)).map_err(runtime)?;
        let outputs = self
            .session
            .run(ort::inputs![INPUT_NAME => tensor])
            .map_err(runtime)?;
        let (_, logits) = outputs[OUTPUT_NAME]
            .try_extract_tensor::<f32>()
            .map_err(runtime)?;
        Ok(logits.to_vec())
    }

    /// The raw `[4 · H · W]` logits of one of our models (for comparing with burn).
    pub fn logits(&mut self, frame: &Frame) -> Result<Vec<f32>, VisionError> {
        if self.signature != Signature::Ours {
            return Err(VisionError::Runtime(
                "logits exist only for our own models".into(),
            ));
        }
        let frame = frame.resized(self.width, self.height);
        self.run_ours(planar(&frame.rgb, self.width, self.height))
    }

    /// Segments one frame (scaled to the model's input size first).
    pub fn segment(&mut self, frame: &Frame) -> Result<Segmentation, VisionError> {
        let frame = frame.resized(self.width, self.height);
        let (w, h) = (self.width, self.height);
        let input = planar(&frame.rgb, w, h);
        let runtime = |e: ort::Error| VisionError::Runtime(e.to_string());
        match self.signature.clone() {
            Signature::Ours => {
                let logits = self.run_ours(input)?;
                Ok(Segmentation::from_logits(&logits, w, h))
            }
            Signature::MaskRcnn {
                input: name,
                labels,
                scores,
                masks,
                ..
            } => {
                let tensor = Tensor::from_array(([3usize, h, w], input)).map_err(runtime)?;
                let outputs = self
                    .session
                    .run(ort::inputs![name => tensor])
                    .map_err(runtime)?;
                let (_, labels) = outputs[labels.as_str()]
                    .try_extract_tensor::<i64>()
                    .map_err(runtime)?;
                let (_, scores) = outputs[scores.as_str()]
                    .try_extract_tensor::<f32>()
                    .map_err(runtime)?;
                let (mask_shape, masks) = outputs[masks.as_str()]
                    .try_extract_tensor::<f32>()
                    .map_err(runtime)?;
                let (mh, mw) = (mask_shape[2] as usize, mask_shape[3] as usize);
                let mut classes = vec![Class::Background as u8; w * h];
                let mut best = vec![0f32; w * h];
                for (k, (&label, &score)) in labels.iter().zip(scores).enumerate() {
                    let class = match label {
                        1 => Class::Shaft,
                        2 => Class::Tip,
                        3 => Class::Target,
                        _ => continue,
                    };
                    if score < self.min_score {
                        continue;
                    }
                    let mask = &masks[k * mh * mw..(k + 1) * mh * mw];
                    for y in 0..h {
                        for x in 0..w {
                            let m = mask[(y * mh / h) * mw + x * mw / w];
                            let i = y * w + x;
                            if m >= 0.5 && m * score > best[i] {
                                best[i] = m * score;
                                classes[i] = class as u8;
                            }
                        }
                    }
                }
                Ok(Segmentation {
                    width: w,
                    height: h,
                    classes,
                })
            }
        }
    }
}
