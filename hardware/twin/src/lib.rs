//! The rig's digital twin: what the rig is and how it moves, with no I/O beyond its files.
//!
//! Everything here follows `shared/design/rig-model.md` (the fixed spec); section numbers in
//! comments refer to it. This crate knows nothing of the serial link, the calibration
//! engine, cameras, plots, Bevy or learning: every other crate builds on it.
//!
//! - [`joints`], [`kinematics`], [`board`]: the 4-DOF remote-centre-of-motion rig and the
//!   training board (§1, §2).
//! - [`actuator`]: the servo model with its catalogue of effects, and the simulator (§3);
//!   [`fast_math`]: the inlined transcendental functions of its inner loop.
//! - [`true_model`]: the simulated rig's "true" dynamics and encoder noise.
//! - [`model_file`], [`csv`], [`measurement`], [`trajectory`], [`session`]: files (§4, §5);
//!   [`error`]: the file error that names the place, and atomic writes.
//! - [`safety`]: the limiter every device path applies (§6).
//! - [`noise`], [`clock`], [`stats`]: seeded noise, wall-clock stamps, sample statistics.

pub mod actuator;
pub mod board;
pub mod clock;
pub mod csv;
pub mod custom_term;
pub mod error;
pub mod fast_math;
pub mod import;
pub mod joints;
pub mod kinematics;
pub mod measurement;
pub mod model_file;
pub mod noise;
pub mod safety;
pub mod session;
pub mod stats;
pub mod trajectory;
pub mod true_model;

pub use joints::{Joint, JointVector, N_JOINTS};
