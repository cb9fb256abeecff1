//! Cameras: one [`CameraSource`] trait for the synthetic camera that renders our own board and
//! a real USB camera ([`device`], feature `webcam`), the pinhole [`CameraCalibration`] that turns pixels
//! into world points, the labelled synthetic frames the segmenter is trained on, what the
//! segmenter's output means ([`segmentation`]) and, with feature `segmenter`, running it through
//! ONNX Runtime ([`segmenter`], [`onnx`]).
//!
//! Images are row-major, top row first, RGB with 8 bits a channel. Depth, where a source has
//! it (the paper's rig has a depth sensor; our synthetic camera renders one), is the distance
//! along the camera's optical axis in metres.

mod calibration;
#[cfg(feature = "webcam")]
pub mod device;
#[cfg(feature = "segmenter")]
pub mod onnx;
pub mod scene;
pub mod segmentation;
#[cfg(feature = "segmenter")]
pub mod segmenter;
mod synthetic;

pub use calibration::{CalibrationError, CameraCalibration};
pub use synthetic::{
    Class, LabelledFrame, PoseFeed, Randomisation, SyntheticCamera, SyntheticCameraSource,
    random_tool_pose,
};

/// One image from a camera.
#[derive(Clone, Debug)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    /// `width · height · 3` bytes, RGB.
    pub rgb: Vec<u8>,
    /// `width · height` depths in metres along the optical axis; `None` for a colour-only
    /// camera. Pixels without a reading are NaN.
    pub depth_m: Option<Vec<f32>>,
}

impl Frame {
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// This frame scaled to `width × height` by averaging (or repeating) source pixels, so a
    /// 640×480 camera feeds a 320×240 model. Depth takes the nearest sample. A frame already
    /// that size is borrowed, not copied (the live path segments every frame).
    pub fn resized(&self, width: usize, height: usize) -> std::borrow::Cow<'_, Frame> {
        if width == self.width && height == self.height {
            return std::borrow::Cow::Borrowed(self);
        }
        let mut rgb = vec![0u8; width * height * 3];
        let mut depth = self
            .depth_m
            .as_ref()
            .map(|_| vec![f32::NAN; width * height]);
        for y in 0..height {
            let y0 = y * self.height / height;
            let y1 = ((y + 1) * self.height / height).max(y0 + 1);
            for x in 0..width {
                let x0 = x * self.width / width;
                let x1 = ((x + 1) * self.width / width).max(x0 + 1);
                let mut sum = [0u32; 3];
                for sy in y0..y1 {
                    for sx in x0..x1 {
                        let p = self.pixel(sx, sy);
                        for c in 0..3 {
                            sum[c] += p[c] as u32;
                        }
                    }
                }
                let n = ((y1 - y0) * (x1 - x0)) as u32;
                for c in 0..3 {
                    rgb[3 * (y * width + x) + c] = (sum[c] / n) as u8;
                }
                if let (Some(d), Some(src)) = (depth.as_mut(), self.depth_m.as_ref()) {
                    d[y * width + x] = src[((y0 + y1) / 2) * self.width + (x0 + x1) / 2];
                }
            }
        }
        std::borrow::Cow::Owned(Frame {
            width,
            height,
            rgb,
            depth_m: depth,
        })
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// The camera went away (unplugged, driver reset). The caller may try to open it again.
    #[error("camera disconnected: {0}")]
    Disconnected(String),
    #[error("no camera at index {0}; cameras found: {1}")]
    NotFound(u32, String),
    #[error("camera: {0}")]
    Backend(String),
}

/// Something that delivers frames: the synthetic camera or a real one.
pub trait CameraSource: Send {
    /// What to show the user: "synthetic (board camera)", "USB camera 0: HD Webcam".
    fn describe(&self) -> String;
    /// The next frame. Blocks at most about one frame period.
    fn grab(&mut self) -> Result<Frame, CameraError>;
}

/// The USB cameras present, `(index, name)`; empty in a build without the `webcam` feature.
pub fn list_devices() -> Vec<(u32, String)> {
    #[cfg(feature = "webcam")]
    {
        device::list().unwrap_or_default()
    }
    #[cfg(not(feature = "webcam"))]
    {
        Vec::new()
    }
}

/// Opens USB camera `index`.
pub fn open_device(index: u32) -> Result<Box<dyn CameraSource>, CameraError> {
    #[cfg(feature = "webcam")]
    {
        device::UsbCamera::open(index).map(|c| Box::new(c) as Box<dyn CameraSource>)
    }
    #[cfg(not(feature = "webcam"))]
    {
        Err(CameraError::Backend(format!(
            "USB camera {index}: this build has no USB camera support (feature `webcam`)"
        )))
    }
}

/// Writes an RGB image as PNG, atomically (see [`twin::error::write_atomically`]).
pub fn write_png(
    path: &std::path::Path,
    width: usize,
    height: usize,
    rgb: &[u8],
) -> Result<(), twin::error::FileError> {
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, width as u32, height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let fail = |e: png::EncodingError| {
            twin::error::FileError::new(path, format!("cannot encode PNG: {e}"))
        };
        let mut writer = encoder.write_header().map_err(fail)?;
        writer.write_image_data(rgb).map_err(fail)?;
    }
    twin::error::write_atomically(path, &bytes)
        .map_err(|e| twin::error::FileError::new(path, format!("cannot write: {e}")))
}
