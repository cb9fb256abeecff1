//! The RRT baseline (paper §IV-B): a rapidly-exploring random tree in tip space with a 2 mm
//! step and at most 2000 vertices, from home to the target; the path is then executed through
//! the servo model by a path follower and scored with the task reward.
//!
//! The goal counts as reached when a vertex lies within one step of the target, as in the
//! textbook planner, so the executed path ends up to 2 mm off; that, the tree's detours and
//! the follower's lag are what separate RRT from a learned controller.

use nalgebra::Vector3;
use twin::board::{CONTROL_PERIOD, HOME, TargetId};
use twin::joints::{JointVector, N_JOINTS, velocity_limits};
use twin::kinematics::{forward, in_workspace, inverse};
use twin::noise::NoiseSource;

use crate::env::{EnvConfig, Episode, evaluate, velocity_to_action};

#[derive(Clone, Debug)]
pub struct RrtConfig {
    /// Extension step, metres.
    pub step: f64,
    pub max_vertices: usize,
    /// Probability of sampling the target instead of a random point.
    pub goal_bias: f64,
    /// Margin of the sampling box around home and target, metres.
    pub margin: f64,
}

impl Default for RrtConfig {
    fn default() -> Self {
        RrtConfig {
            step: 0.002,
            max_vertices: 2000,
            goal_bias: 0.1,
            margin: 0.03,
        }
    }
}

/// A planned path in tip space, home first.
#[derive(Clone, Debug)]
pub struct RrtPlan {
    pub path: Vec<Vector3<f64>>,
    pub vertices: usize,
}

#[derive(Debug, thiserror::Error)]
#[error("RRT found no path to {target} within {vertices} vertices")]
pub struct RrtFailure {
    pub target: TargetId,
    pub vertices: usize,
}

/// Grows the tree until a vertex is within one step of the target.
pub fn plan(target: TargetId, config: &RrtConfig, seed: u64) -> Result<RrtPlan, RrtFailure> {
    let mut rng = NoiseSource::new(seed ^ 0x0072_7274);
    let start = forward(&HOME);
    let goal = target.position();
    let lo = start.inf(&goal).add_scalar(-config.margin);
    let hi = start.sup(&goal).add_scalar(config.margin);
    let mut nodes = vec![start];
    let mut parent = vec![usize::MAX];
    while nodes.len() < config.max_vertices {
        let sample = if rng.uniform() < config.goal_bias {
            goal
        } else {
            Vector3::from_fn(|i, _| lo[i] + (hi[i] - lo[i]) * rng.uniform())
        };
        let (nearest, _) = nodes
            .iter()
            .enumerate()
            .map(|(i, n)| (i, (n - sample).norm_squared()))
            .fold(
                (0, f64::INFINITY),
                |best, c| if c.1 < best.1 { c } else { best },
            );
        let from = nodes[nearest];
        let d = sample - from;
        if d.norm() < 1e-12 {
            continue;
        }
        let new = from + d * (config.step / d.norm()).min(1.0);
        let reachable = inverse(&new, 0.0)
            .map(|q| in_workspace(&q))
            .unwrap_or(false);
        if !reachable {
            continue;
        }
        nodes.push(new);
        parent.push(nearest);
        if (new - goal).norm() <= config.step {
            let mut path = vec![];
            let mut i = nodes.len() - 1;
            while i != usize::MAX {
                path.push(nodes[i]);
                i = parent[i];
            }
            path.reverse();
            return Ok(RrtPlan {
                path,
                vertices: nodes.len(),
            });
        }
    }
    Err(RrtFailure {
        target,
        vertices: nodes.len(),
    })
}

/// Follows a tip path at the velocity limits: every control period, aim at the furthest
/// waypoint that can be reached in one period (all joints scaled together so the direction is
/// kept), and hold the last one at the end.
pub fn follow(config: &EnvConfig, path: &[Vector3<f64>]) -> Episode {
    let joint_path: Vec<JointVector> = path
        .iter()
        .map(|p| inverse(p, 0.0).expect("RRT vertices are below the fulcrum"))
        .collect();
    let limits = velocity_limits();
    let mut index = 0;
    // The observation carries the measured joints in its first four entries.
    evaluate(config, |obs, _| {
        let q: JointVector = std::array::from_fn(|j| obs[j] as f64);
        let scale_for = |wp: &JointVector| {
            (0..N_JOINTS)
                .map(|j| ((wp[j] - q[j]) / CONTROL_PERIOD).abs() / limits[j])
                .fold(0.0, f64::max)
        };
        while index + 1 < joint_path.len() && scale_for(&joint_path[index + 1]) <= 1.0 {
            index += 1;
        }
        let aim = joint_path[(index + 1).min(joint_path.len() - 1)];
        let mut u: JointVector = std::array::from_fn(|j| (aim[j] - q[j]) / CONTROL_PERIOD);
        let s = scale_for(&aim);
        if s > 1.0 {
            u.iter_mut().for_each(|x| *x /= s);
        }
        velocity_to_action(&u)
    })
}

/// Plans and executes one RRT run.
pub fn run(
    config: &EnvConfig,
    rrt: &RrtConfig,
    seed: u64,
) -> Result<(RrtPlan, Episode), RrtFailure> {
    let plan = plan(config.target, rrt, seed)?;
    let episode = follow(config, &plan.path);
    Ok((plan, episode))
}

#[cfg(test)]
mod tests {
    use super::*;

    use twin::actuator::ActuatorModel;

    #[test]
    fn rrt_reaches_every_target_within_2000_vertices_in_2_mm_steps() {
        for target in TargetId::all() {
            for seed in 0..10 {
                let plan = plan(target, &RrtConfig::default(), seed).unwrap();
                assert!(plan.vertices <= 2000);
                assert!((plan.path.last().unwrap() - target.position()).norm() <= 0.002 + 1e-12);
                for w in plan.path.windows(2) {
                    assert!((w[1] - w[0]).norm() <= 0.002 + 1e-12);
                }
            }
        }
    }

    #[test]
    fn the_executed_path_ends_near_the_target_and_earns_the_bonus() {
        let config = EnvConfig::nominal(ActuatorModel::nominal(), TargetId::new(9).unwrap());
        let (_, episode) = run(&config, &RrtConfig::default(), 3).unwrap();
        assert!(episode.final_distance < 0.003, "{}", episode.final_distance);
        assert!(
            episode.episode_return() > 1000.0,
            "{}",
            episode.episode_return()
        );
    }
}
