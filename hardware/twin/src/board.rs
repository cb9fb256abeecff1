//! The training board: home pose, targets T0..T11, task sets and the reward (§2).

use nalgebra::Vector3;

use crate::joints::JointVector;

/// Home pose: the tip 1 cm above the target plane.
pub const HOME: JointVector = [0.0, 0.0, 0.28, 0.0];
/// Targets lie in this plane.
pub const TARGET_PLANE_Z: f64 = -0.29;
/// Control period of a task, seconds.
pub const CONTROL_PERIOD: f64 = 0.050;
/// Steps in an episode (2 s).
pub const EPISODE_STEPS: usize = 40;
/// Number of targets on the board.
pub const N_TARGETS: usize = 12;

/// The board's surface lies this far below the target plane (the targets are marks on it,
/// and the tip on a target just clears it).
pub const BOARD_BELOW_TARGETS_M: f64 = 0.001;
/// Half the board's side: it is square, centred under the tool's pivot.
pub const BOARD_HALF_SIDE_M: f64 = 0.21;
/// The tool's tip, taken as a ball of this radius.
pub const TIP_RADIUS_M: f64 = 0.0005;

/// Whether the tip at `tip` touches (or is pressed into) the board: the station's physics
/// collider and the debrief's contact count are both this shape.
pub fn touches_board(tip: &Vector3<f64>) -> bool {
    let surface = TARGET_PLANE_Z - BOARD_BELOW_TARGETS_M;
    tip.x.abs() <= BOARD_HALF_SIDE_M
        && tip.y.abs() <= BOARD_HALF_SIDE_M
        && tip.z - TIP_RADIUS_M <= surface
}

/// Reward constants (paper §III-D): `r = λ - c3·Δ + c4·exp(-Δ)`, Δ in millimetres.
pub const REWARD_LAMBDA: f64 = 10.0;
pub const REWARD_C3: f64 = 0.5;
pub const REWARD_C4: f64 = 1000.0;

/// One of the twelve targets, `T0`..`T11`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TargetId(u8);

impl TargetId {
    pub fn new(index: usize) -> Option<TargetId> {
        (index < N_TARGETS).then_some(TargetId(index as u8))
    }

    pub fn index(self) -> usize {
        self.0 as usize
    }

    pub fn all() -> impl Iterator<Item = TargetId> {
        (0..N_TARGETS as u8).map(TargetId)
    }

    /// Centre of the target on the board.
    pub fn position(self) -> Vector3<f64> {
        let k = self.index();
        let (radius, azimuth_deg) = if k < 8 {
            (0.10, 45.0 * k as f64)
        } else {
            (0.15, 22.5 + 90.0 * (k - 8) as f64)
        };
        let a = (azimuth_deg as f64).to_radians();
        Vector3::new(radius * a.cos(), radius * a.sin(), TARGET_PLANE_Z)
    }

    pub fn set(self) -> TaskSet {
        if self.index() < 8 {
            TaskSet::Learn
        } else {
            TaskSet::Play
        }
    }
}

impl std::fmt::Display for TargetId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "T{}", self.0)
    }
}

impl std::str::FromStr for TargetId {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        s.strip_prefix('T')
            .or_else(|| s.strip_prefix('t'))
            .and_then(|n| n.parse::<usize>().ok())
            .and_then(TargetId::new)
            .ok_or_else(|| format!("unknown task `{s}` (expected T0..T11)"))
    }
}

/// The paper's two task sets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TaskSet {
    /// T0..T7, radius 10 cm.
    Learn,
    /// T8..T11, radius 15 cm.
    Play,
}

impl TaskSet {
    pub fn targets(self) -> Vec<TargetId> {
        TargetId::all().filter(|t| t.set() == self).collect()
    }
}

/// Reward of one step with the tip `distance_m` metres from the target.
pub fn step_reward(distance_m: f64) -> f64 {
    let delta_mm = distance_m * 1000.0;
    REWARD_LAMBDA - REWARD_C3 * delta_mm + REWARD_C4 * (-delta_mm).exp()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::forward;

    #[test]
    fn targets_are_where_the_spec_puts_them() {
        let t2 = TargetId::new(2).unwrap().position();
        assert!((t2 - Vector3::new(0.0, 0.10, -0.29)).norm() < 1e-15);
        let t8 = TargetId::new(8).unwrap().position();
        let a = 22.5f64.to_radians();
        assert!((t8 - Vector3::new(0.15 * a.cos(), 0.15 * a.sin(), -0.29)).norm() < 1e-15);
        assert_eq!(TaskSet::Learn.targets().len(), 8);
        assert_eq!(
            TaskSet::Play
                .targets()
                .iter()
                .map(|t| t.to_string())
                .collect::<Vec<_>>(),
            ["T8", "T9", "T10", "T11"]
        );
        assert_eq!("T11".parse::<TargetId>().unwrap().index(), 11);
        assert!("T12".parse::<TargetId>().is_err());
    }

    #[test]
    fn the_tip_on_a_target_clears_the_board_and_half_a_millimetre_lower_touches_it() {
        for t in TargetId::all() {
            let p = t.position();
            assert!(!touches_board(&p), "{t}");
            assert!(touches_board(&(p - Vector3::z() * 0.0005)), "{t}");
        }
        assert!(!touches_board(&forward(&HOME)));
        // Off the board's edge nothing is touched, however low.
        assert!(!touches_board(&Vector3::new(
            0.22,
            0.0,
            TARGET_PLANE_Z - 0.01
        )));
    }

    #[test]
    fn home_is_one_centimetre_above_the_plane() {
        assert!((forward(&HOME).z - (TARGET_PLANE_Z + 0.01)).abs() < 1e-15);
    }

    #[test]
    fn every_target_is_reachable_inside_the_cone() {
        for t in TargetId::all() {
            let q = crate::kinematics::inverse(&t.position(), 0.0).unwrap();
            assert!(crate::kinematics::in_workspace(&q), "{t} at {q:?}");
        }
    }

    #[test]
    fn reward_by_hand() {
        // Δ = 0: 10 + 1000; Δ = 2 mm: 10 - 1 + 1000·e^-2; Δ = 100 mm: 10 - 50 + ~0.
        assert!((step_reward(0.0) - 1010.0).abs() < 1e-12);
        assert!((step_reward(0.002) - (9.0 + 1000.0 * (-2.0f64).exp())).abs() < 1e-9);
        assert!((step_reward(0.1) + 40.0).abs() < 1e-9);
    }
}
