//! Vision in the station: a background thread takes frames from the chosen camera, segments
//! them with the ONNX model, locates the tool tip and compares it with the forward kinematics
//! of the joints the rig measured at that moment (the live sim-to-real tip error), and tells
//! which target the trainee heads for, from the masks and from the motion.
//!
//! Nothing here can stop the station: a missing ONNX Runtime library, a bad model file or a
//! lost camera only set [`Vision::status`], which the camera panel shows.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use bevy::prelude::*;
use twin::board::TargetId;
use twin::kinematics::forward;
use vision::segmentation::{
    Heading, TipEstimate, locate_tip, mask_distances, overlay, world_distances,
};
use vision::segmenter::Segmenter;
use vision::{
    CameraCalibration, CameraError, CameraSource, PoseFeed, Randomisation, SyntheticCamera,
    SyntheticCameraSource,
};

use crate::config::{CameraChoice, Dirs, StationConfig};
use crate::rig_link::{ReadRig, RigStatus};

/// The shipped segmenter, relative to the working directory or the install.
pub const DEFAULT_SEGMENTER: &str = "assets/models/segmenter.onnx";
/// The vision thread's highest frame rate: enough for the overlay and the heading, and it
/// leaves the second core to the rig link and the renderer.
pub const MAX_FPS: f64 = 10.0;
/// How far ahead the heading extrapolates each target's distance.
pub const HEADING_HORIZON_S: f64 = 0.5;

/// One processed frame.
#[derive(Clone, Debug)]
pub struct VisionFrame {
    pub seq: u64,
    pub width: usize,
    pub height: usize,
    /// The camera image with the masks blended in (RGB).
    pub overlay: Vec<u8>,
    pub tip: Option<TipEstimate>,
    /// The forward-kinematics tip of the joints measured when the frame was taken.
    pub fk_tip: nalgebra::Vector3<f64>,
    pub tip_error_mm: Option<f64>,
    pub heading_from_masks: Option<TargetId>,
    pub heading_from_motion: Option<TargetId>,
    /// Seconds since vision started.
    pub time_s: f64,
}

enum Update {
    Status { running: bool, line: String },
    Frame(Box<VisionFrame>, f64),
}

#[derive(Resource)]
pub struct Vision {
    /// In words: what the camera and the model are doing, or why vision is off.
    pub status: String,
    /// Frames are arriving.
    pub running: bool,
    pub latest: Option<VisionFrame>,
    /// Processed frames a second (segmentation, tip and heading together).
    pub fps: f64,
    /// (time s, tip error mm) over the last minute, for the panel's plot.
    pub error_history: VecDeque<[f64; 2]>,
    pose: PoseFeed,
    /// The camera the settings choose; the thread switches when it changes.
    choice: Arc<Mutex<CameraChoice>>,
    updates: Mutex<Option<Receiver<Update>>>,
    stop: Arc<AtomicBool>,
}

impl Default for Vision {
    fn default() -> Self {
        Vision {
            status: "vision starting".into(),
            running: false,
            latest: None,
            fps: 0.0,
            error_history: VecDeque::new(),
            pose: PoseFeed::default(),
            choice: Arc::new(Mutex::new(CameraChoice::Synthetic)),
            updates: Mutex::new(None),
            stop: Arc::new(AtomicBool::new(false)),
        }
    }
}

impl Drop for Vision {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

pub(crate) fn plugin(app: &mut App) {
    app.init_resource::<Vision>()
        .add_systems(Startup, start)
        .add_systems(
            PreUpdate,
            (feed_pose, follow_camera_choice, receive)
                .chain()
                .after(ReadRig),
        );
}

/// Where the segmenter is read from: the settings' choice, else the shipped one.
pub fn model_path(config: &StationConfig) -> PathBuf {
    config
        .vision_model
        .clone()
        .unwrap_or_else(|| crate::models::shipped(DEFAULT_SEGMENTER))
}

fn start(config: Res<StationConfig>, dirs: Res<Dirs>, mut vision: ResMut<Vision>) {
    if !config.vision {
        vision.status = "vision off in the settings".into();
        return;
    }
    *vision.choice.lock().unwrap_or_else(|p| p.into_inner()) = config.camera.clone();
    let (tx, rx) = channel();
    *vision.updates.lock().unwrap_or_else(|p| p.into_inner()) = Some(rx);
    let job = Job {
        model: model_path(&config),
        library: config.onnx_runtime.clone(),
        choice: vision.choice.clone(),
        calibration_file: dirs.config.join("camera.toml"),
        pose: vision.pose.clone(),
        stop: vision.stop.clone(),
        tx,
    };
    let spawned = crate::priority::spawn_worker("vision", move || job.run());
    if let Err(e) = spawned {
        vision.status = format!("vision off: cannot start its thread: {e}");
    }
}

fn follow_camera_choice(config: Res<StationConfig>, vision: Res<Vision>) {
    if config.is_changed() {
        *vision.choice.lock().unwrap_or_else(|p| p.into_inner()) = config.camera.clone();
    }
}

/// The rig's latest measured joints go to the synthetic camera (and stamp each frame).
fn feed_pose(status: Res<RigStatus>, vision: Res<Vision>) {
    vision.pose.set(status.q);
}

fn receive(mut vision: ResMut<Vision>) {
    let updates: Vec<Update> = match vision
        .updates
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .as_ref()
    {
        Some(rx) => rx.try_iter().collect(),
        None => return,
    };
    for u in updates {
        match u {
            Update::Status { running, line } => {
                vision.running = running;
                vision.status = line;
            }
            Update::Frame(frame, fps) => {
                vision.running = true;
                vision.fps = fps;
                if let Some(e) = frame.tip_error_mm {
                    vision.error_history.push_back([frame.time_s, e]);
                }
                while vision
                    .error_history
                    .front()
                    .is_some_and(|p| p[0] < frame.time_s - 60.0)
                {
                    vision.error_history.pop_front();
                }
                vision.latest = Some(*frame);
            }
        }
    }
}

struct Job {
    model: PathBuf,
    library: Option<PathBuf>,
    choice: Arc<Mutex<CameraChoice>>,
    calibration_file: PathBuf,
    pose: PoseFeed,
    stop: Arc<AtomicBool>,
    tx: Sender<Update>,
}

impl Job {
    fn say(&self, running: bool, line: impl Into<String>) -> bool {
        self.tx
            .send(Update::Status {
                running,
                line: line.into(),
            })
            .is_ok()
    }

    fn chosen(&self) -> CameraChoice {
        self.choice
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    fn open_camera(
        &self,
        choice: &CameraChoice,
        calibration: &CameraCalibration,
    ) -> Result<Box<dyn CameraSource>, CameraError> {
        match *choice {
            CameraChoice::Synthetic => {
                // The live synthetic view: the nominal scene with sensor noise, one sample a pixel.
                let randomisation = Randomisation {
                    max_noise: 3.0 / 255.0,
                    depth_noise_m: 0.0008,
                    ..Randomisation::none()
                };
                let mut camera = SyntheticCamera::new(calibration.clone(), randomisation, 1);
                camera.supersample = false;
                Ok(Box::new(SyntheticCameraSource {
                    camera,
                    feed: self.pose.clone(),
                }))
            }
            CameraChoice::Device { index } => vision::open_device(index),
        }
    }

    fn run(self) {
        let calibration = if self.calibration_file.exists() {
            match CameraCalibration::load(&self.calibration_file) {
                Ok(c) => c,
                Err(e) => {
                    self.say(false, format!("vision off: {e}"));
                    return;
                }
            }
        } else {
            CameraCalibration::board_camera()
        };
        let mut segmenter = match Segmenter::open(&self.model, self.library.as_deref(), 320, 240) {
            Ok(s) => s,
            Err(e) => {
                self.say(false, format!("vision off: {e}"));
                return;
            }
        };
        let started = Instant::now();
        let mut camera: Option<Box<dyn CameraSource>> = None;
        let mut opened_choice = self.chosen();
        let mut by_masks = Heading::for_masks(HEADING_HORIZON_S);
        let mut by_motion = Heading::for_motion(HEADING_HORIZON_S);
        let mut seq = 0u64;
        let mut rate = 0.0f64;
        while !self.stop.load(Ordering::SeqCst) {
            let tick = Instant::now();
            let wanted = self.chosen();
            if wanted != opened_choice {
                camera = None;
                opened_choice = wanted.clone();
            }
            let source = match camera.as_mut() {
                Some(c) => c,
                None => match self.open_camera(&wanted, &calibration) {
                    Ok(c) => {
                        if !self.say(
                            true,
                            format!("{}: {}", c.describe(), segmenter.path.display()),
                        ) {
                            return;
                        }
                        camera.insert(c)
                    }
                    Err(e) => {
                        if !self.say(false, format!("camera: {e}; retrying every second")) {
                            return;
                        }
                        std::thread::sleep(Duration::from_secs(1));
                        continue;
                    }
                },
            };
            let q = self.pose.get();
            let frame = match source.grab() {
                Ok(f) => f,
                Err(e) => {
                    camera = None;
                    if !self.say(false, format!("camera: {e}; reconnecting")) {
                        return;
                    }
                    std::thread::sleep(Duration::from_secs(1));
                    continue;
                }
            };
            let seg = match segmenter.segment(&frame) {
                Ok(s) => s,
                Err(e) => {
                    self.say(false, format!("vision off: {e}"));
                    return;
                }
            };
            let time_s = started.elapsed().as_secs_f64();
            // The frame at the size it was segmented at (borrowed when the sizes agree).
            let frame = frame.resized(seg.width, seg.height);
            let tip = locate_tip(&seg, &frame, &calibration);
            let fk_tip = forward(&q);
            by_masks.push(time_s, mask_distances(&seg, &calibration));
            by_motion.push(time_s, world_distances(&fk_tip));
            seq += 1;
            let shown = overlay(&frame.rgb, &seg, 0.6);
            let out = VisionFrame {
                seq,
                width: seg.width,
                height: seg.height,
                overlay: shown,
                tip,
                fk_tip,
                tip_error_mm: tip.map(|t| (t.world - fk_tip).norm() * 1e3),
                heading_from_masks: by_masks.current().map(|h| h.0),
                heading_from_motion: by_motion.current().map(|h| h.0),
                time_s,
            };
            let spent = tick.elapsed().as_secs_f64();
            let period = spent.max(1.0 / MAX_FPS);
            rate = if rate == 0.0 {
                1.0 / period
            } else {
                0.8 * rate + 0.2 / period
            };
            if self.tx.send(Update::Frame(Box::new(out), rate)).is_err() {
                return;
            }
            if spent < 1.0 / MAX_FPS {
                std::thread::sleep(Duration::from_secs_f64(1.0 / MAX_FPS - spent));
            }
        }
    }
}
