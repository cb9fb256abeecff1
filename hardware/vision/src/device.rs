//! USB cameras through nokhwa (V4L2 on Linux), behind [`CameraSource`]. Formats nokhwa can
//! turn into RGB without a JPEG library: YUYV, NV12, greyscale and raw RGB.

use nokhwa::Camera;
use nokhwa::pixel_format::RgbFormat;
use nokhwa::utils::{ApiBackend, CameraIndex, RequestedFormat, RequestedFormatType};

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, TrySendError, sync_channel};
use std::time::Duration;

use super::{CameraError, CameraSource, Frame};

/// The cameras present: (index, name).
pub fn list() -> Result<Vec<(u32, String)>, CameraError> {
    let cameras =
        nokhwa::query(ApiBackend::Auto).map_err(|e| CameraError::Backend(e.to_string()))?;
    Ok(cameras
        .iter()
        .filter_map(|c| match c.index() {
            CameraIndex::Index(i) => Some((*i, c.human_name())),
            CameraIndex::String(_) => None,
        })
        .collect())
}

/// A USB camera. nokhwa's camera handle may not cross threads, so it lives on a capture
/// thread of its own, which hands frames over a one-frame channel (the newest wins).
pub struct UsbCamera {
    frames: Receiver<Result<Frame, CameraError>>,
    stop: Arc<AtomicBool>,
    index: u32,
    name: String,
}

impl UsbCamera {
    /// Opens camera `index` at its highest frame rate and starts streaming.
    pub fn open(index: u32) -> Result<Self, CameraError> {
        let present = list().unwrap_or_default();
        let Some((_, name)) = present.iter().find(|(i, _)| *i == index).cloned() else {
            let names: Vec<String> = present.iter().map(|(i, n)| format!("{i}: {n}")).collect();
            return Err(CameraError::NotFound(
                index,
                if names.is_empty() {
                    "none".into()
                } else {
                    names.join(", ")
                },
            ));
        };
        let (tx, frames) = sync_channel(1);
        let (opened_tx, opened) = sync_channel(1);
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread_name = name.clone();
        std::thread::Builder::new()
            .name(format!("camera {index}"))
            .spawn(move || {
                let format = RequestedFormat::new::<RgbFormat>(
                    RequestedFormatType::AbsoluteHighestFrameRate,
                );
                let camera = Camera::new(CameraIndex::Index(index), format)
                    .and_then(|mut c| c.open_stream().map(|_| c));
                let mut camera = match camera {
                    Ok(c) => {
                        let _ = opened_tx.send(Ok(()));
                        c
                    }
                    Err(e) => {
                        let _ = opened_tx
                            .send(Err(CameraError::Backend(format!("{thread_name}: {e}"))));
                        return;
                    }
                };
                while !flag.load(Ordering::SeqCst) {
                    let frame = camera
                        .frame()
                        .map_err(|e| CameraError::Disconnected(format!("{thread_name}: {e}")))
                        .and_then(|buffer| {
                            let image = buffer.decode_image::<RgbFormat>().map_err(|e| {
                                CameraError::Backend(format!(
                                    "{thread_name}: cannot decode the frame: {e}"
                                ))
                            })?;
                            let (width, height) = (image.width() as usize, image.height() as usize);
                            Ok(Frame {
                                width,
                                height,
                                rgb: image.into_raw(),
                                depth_m: None,
                            })
                        });
                    let failed = matches!(frame, Err(CameraError::Disconnected(_)));
                    match tx.try_send(frame) {
                        Ok(()) | Err(TrySendError::Full(_)) => {}
                        Err(TrySendError::Disconnected(_)) => return,
                    }
                    if failed {
                        return;
                    }
                }
            })
            .map_err(|e| CameraError::Backend(format!("cannot start the capture thread: {e}")))?;
        match opened.recv_timeout(OPEN_TIMEOUT) {
            Ok(Ok(())) => Ok(UsbCamera {
                frames,
                stop,
                index,
                name,
            }),
            Ok(Err(e)) => Err(e),
            Err(_) => {
                stop.store(true, Ordering::SeqCst);
                Err(CameraError::Backend(format!(
                    "{name}: did not open within {OPEN_TIMEOUT:?}"
                )))
            }
        }
    }
}

const OPEN_TIMEOUT: Duration = Duration::from_secs(5);
const FRAME_TIMEOUT: Duration = Duration::from_secs(2);

impl Drop for UsbCamera {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

impl CameraSource for UsbCamera {
    fn describe(&self) -> String {
        format!("USB camera {}: {}", self.index, self.name)
    }

    fn grab(&mut self) -> Result<Frame, CameraError> {
        // An unplugged camera ends its capture thread or stops delivering: both read as a
        // disconnection, and the caller reopens the camera when it is back.
        match self.frames.recv_timeout(FRAME_TIMEOUT) {
            Ok(frame) => frame,
            Err(RecvTimeoutError::Timeout) => Err(CameraError::Disconnected(format!(
                "{}: no frame for {FRAME_TIMEOUT:?}",
                self.name
            ))),
            Err(RecvTimeoutError::Disconnected) => Err(CameraError::Disconnected(format!(
                "{}: the capture stopped",
                self.name
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_that_is_not_there_is_an_error_not_a_crash() {
        let present = list().unwrap_or_default();
        let absent = (0..64)
            .find(|i| present.iter().all(|(p, _)| p != i))
            .unwrap();
        match UsbCamera::open(absent) {
            Err(CameraError::NotFound(i, _)) => assert_eq!(i, absent),
            Err(other) => panic!("expected NotFound, got {other}"),
            Ok(_) => panic!("camera {absent} is not listed yet opened"),
        }
    }
}
