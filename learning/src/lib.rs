//! The offline half of the paper: the reaching environment on the hardware twin, PPO and its
//! baselines (DDPG, RRT, synthetic experts, a trajectory-optimisation upper bound), and the
//! algorithms the Fig. 6 protocol runs (the protocol, its figures and the `train` command are
//! the `train` crate, `learning/train`). Networks are burn modules; per-sample work (the twin, advantages) stays in
//! plain Rust arrays. This crate knows nothing of Bevy.
//!
//! - [`env`]: the task, its observation and reward, perturbation, scoring of any controller.
//! - [`nets`], [`normalizer`]: networks and the observation statistics saved with them.
//! - [`ppo`], [`ddpg`]: the learners; [`ppo_pass`], [`ddpg_pass`]: their steps written out
//!   by hand on one set of kernels (`dense`), checked against burn. [`rrt`], [`experts`],
//!   [`optimum`]: the baselines.
//! - [`correction`], [`bc`], [`gail`], [`imitation`]: trajectory correction, behaviour
//!   cloning, GAIL with its discriminator, and the imitation pipeline that trains them.
//! - [`bundle`], [`scoring`]: the model bundle the station loads, and the discriminator as a
//!   plain-Rust scorer of a trainee's motion.
//! - [`segmentation`]: training the camera's segmenter and exporting it to ONNX.
//! - [`checkpoint`]: burnpack weights plus JSON metadata, atomically written.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

pub mod bc;
pub mod bundle;
pub mod checkpoint;
pub mod correction;
pub mod ddpg;
pub mod ddpg_pass;
pub mod debrief;
pub(crate) mod dense;
pub mod env;
pub mod experts;
pub mod gail;
pub mod imitation;
pub mod nets;
pub mod normalizer;
pub mod optimum;
pub mod ppo;
pub mod ppo_pass;
pub mod rrt;
pub mod scoring;
pub mod segmentation;
pub mod skill;

/// The revision of the learners' results, raised by every change that moves a result's bits
/// (a learner's arithmetic, its draws), so that runs of two builds that would disagree are
/// told apart: `train fig6`'s units and the sweeps' stamps (through `train --version`) carry
/// it, and their merges refuse to mix revisions.
/// 2: DDPG's step on `ddpg_pass`, its minibatches by a partial Fisher–Yates (2026-12-24).
pub const RESULTS_REVISION: u32 = 2;

/// `(episode, return)` points of a learning curve.
pub type Curve = Vec<(usize, f64)>;

/// A flag a Ctrl-C handler sets; long loops check it between updates and stop cleanly.
#[derive(Clone, Debug, Default)]
pub struct Interrupt(Arc<AtomicBool>);

impl Interrupt {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn set(&self) {
        self.0.store(true, Ordering::SeqCst);
    }
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Bad arguments or configuration.
    #[error("{0}")]
    Input(String),
    /// A file that cannot be read, parsed or written, with its place.
    #[error(transparent)]
    File(#[from] twin::error::FileError),
    #[error("{0}")]
    Checkpoint(String),
}
