//! The rig and its digital twin.
//!
//! Everything here follows `shared/design/rig-model.md` (the fixed spec); section numbers in
//! comments refer to it. This crate knows nothing of Bevy or of learning: the station and the
//! training code both build on it.
//!
//! - [`joints`], [`kinematics`], [`board`]: the 4-DOF remote-centre-of-motion rig and the
//!   training board (§1, §2).
//! - [`actuator`]: the servo model with its catalogue of effects, and the simulator (§3).
//! - [`model_file`], [`csv`], [`measurement`], [`trajectory`], [`session`]: files (§4, §5).
//! - [`safety`]: the limiter every device path applies (§6).
//! - [`protocol`], [`device`], [`rig`], [`pty`]: the framed serial protocol, the device
//!   firmware logic, the host side behind the [`rig::Rig`] trait, and the simulated rig
//!   served over a pseudo-terminal.
//! - [`camera`]: camera sources (synthetic and USB), the calibration, labelled frames.

pub mod actuator;
pub mod board;
pub mod camera;
pub mod clock;
pub mod csv;
pub mod device;
pub mod error;
pub mod identify;
pub mod joints;
pub mod kinematics;
pub mod measurement;
pub mod model_file;
pub mod noise;
pub mod plot_font;
pub mod protocol;
pub mod pty;
pub mod rig;
pub mod safety;
pub mod session;
pub mod trajectory;

pub use joints::{Joint, JointVector, N_JOINTS};
