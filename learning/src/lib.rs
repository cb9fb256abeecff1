//! Learning on the rig's twin: the reaching environment, PPO, GAIL, behaviour cloning, the
//! DDPG/RRT/expert baselines and segmentation (`shared/design/learning.md`).
//!
//! Nothing is here yet: the environment and PPO come with issue 4. The crate exists so that
//! the workspace has its final shape and the invariant "learning knows `hardware`, never
//! Bevy" holds from the start.

pub use hardware;
