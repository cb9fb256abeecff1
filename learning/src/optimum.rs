//! The reference no peer reports: per task, the best return found by trajectory optimisation
//! on the twin itself (direct single shooting over the 40 × 3 velocity commands; the roll
//! cannot change the reward). Any controller, learned or planned, runs on the same dynamics,
//! so a learner's return divided by this says how much of the reachable return it gets.
//!
//! The optimiser is projected gradient ascent with Adam on a forward-difference gradient (the
//! twin is cheap: 121 rollouts per gradient), warm-started from the best of a family of
//! saturating joint-space P-controllers. What it finds is a lower bound on the true optimum;
//! it is the upper reference for the learners.

use twin::board::{EPISODE_STEPS, HOME};
use twin::joints::JointVector;
use twin::kinematics::inverse;

use crate::Interrupt;
use crate::env::{
    ACT_DIM, EnvConfig, Episode, Perturbation, action_to_velocity, evaluate, execute_velocities,
};

/// Joints the optimiser moves (pitch, yaw, insertion).
const MOVED: usize = 3;

#[derive(Clone, Debug)]
pub struct OptimumConfig {
    pub iterations: usize,
    pub step: f64,
    pub difference: f64,
}

impl Default for OptimumConfig {
    fn default() -> Self {
        OptimumConfig {
            iterations: 300,
            step: 0.004,
            difference: 1e-5,
        }
    }
}

pub struct OptimumResult {
    pub episode: Episode,
    /// Return of the warm start, before the gradient ascent.
    pub warm_start_return: f64,
    pub iterations: usize,
}

fn score(config: &EnvConfig, actions: &[[f64; MOVED]]) -> f64 {
    execute(config, actions).episode_return()
}

fn execute(config: &EnvConfig, actions: &[[f64; MOVED]]) -> Episode {
    let commands: Vec<JointVector> = actions
        .iter()
        .map(|a| action_to_velocity(&[a[0], a[1], a[2], 0.0]))
        .collect();
    execute_velocities(config, &commands)
}

/// The warm start: `a = clamp(gain · (q_goal − q) / (v_max · period))` per joint, the best of a
/// few gains, recorded as open-loop actions.
fn warm_start(config: &EnvConfig) -> Vec<[f64; MOVED]> {
    let goal = inverse(&config.target.position(), HOME[3]).expect("targets lie below the fulcrum");
    let limits = twin::joints::velocity_limits();
    let period = twin::board::CONTROL_PERIOD;
    let mut best: Option<(f64, Vec<[f64; MOVED]>)> = None;
    for gain in [0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 1.0] {
        let episode = evaluate(config, |obs, _| {
            let mut a = [0.0; ACT_DIM];
            for j in 0..MOVED {
                a[j] = (gain * (goal[j] - obs[j] as f64) / (limits[j] * period)).clamp(-1.0, 1.0);
            }
            a
        });
        let actions: Vec<[f64; MOVED]> =
            episode.actions.iter().map(|a| [a[0], a[1], a[2]]).collect();
        let r = score(config, &actions);
        if best.as_ref().is_none_or(|(b, _)| r > *b) {
            best = Some((r, actions));
        }
    }
    best.expect("at least one gain").1
}

/// Finds the best open-loop command sequence for the task.
pub fn optimise(
    config: &EnvConfig,
    settings: &OptimumConfig,
    interrupt: &Interrupt,
    mut progress: impl FnMut(usize, f64),
) -> OptimumResult {
    let config = EnvConfig {
        perturbation: Perturbation::NONE,
        ..config.clone()
    };
    let mut x = warm_start(&config);
    let warm_start_return = score(&config, &x);
    let (mut best, mut best_x) = (warm_start_return, x.clone());
    let n = EPISODE_STEPS * MOVED;
    let (mut m, mut v) = (vec![0.0; n], vec![0.0; n]);
    let (beta1, beta2) = (0.9, 0.999);
    let mut done = 0;
    for it in 0..settings.iterations {
        if interrupt.is_set() {
            break;
        }
        let f0 = score(&config, &x);
        let mut grad = vec![0.0; n];
        for (i, g) in grad.iter_mut().enumerate() {
            let (t, j) = (i / MOVED, i % MOVED);
            let mut probe = x.clone();
            // Step inwards at the bounds so the probe stays feasible.
            let h = if probe[t][j] + settings.difference > 1.0 {
                -settings.difference
            } else {
                settings.difference
            };
            probe[t][j] += h;
            *g = (score(&config, &probe) - f0) / h;
        }
        // Adam on the ascent direction, with the step decaying to a tenth over the run.
        let lr = settings.step * (1.0 - 0.9 * it as f64 / settings.iterations as f64);
        for i in 0..n {
            m[i] = beta1 * m[i] + (1.0 - beta1) * grad[i];
            v[i] = beta2 * v[i] + (1.0 - beta2) * grad[i] * grad[i];
            let m_hat = m[i] / (1.0 - beta1.powi(it as i32 + 1));
            let v_hat = v[i] / (1.0 - beta2.powi(it as i32 + 1));
            let (t, j) = (i / MOVED, i % MOVED);
            x[t][j] = (x[t][j] + lr * m_hat / (v_hat.sqrt() + 1e-8)).clamp(-1.0, 1.0);
        }
        let f = score(&config, &x);
        if f > best {
            best = f;
            best_x = x.clone();
        }
        done = it + 1;
        progress(done, best);
    }
    let episode = execute(&config, &best_x);
    debug_assert_eq!(episode.actions.len(), EPISODE_STEPS);
    OptimumResult {
        episode,
        warm_start_return,
        iterations: done,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use twin::board::TargetId;

    #[test]
    fn the_optimiser_improves_on_its_warm_start_and_beats_rrt() {
        let config = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            TargetId::new(1).unwrap(),
        );
        let settings = OptimumConfig {
            iterations: 20,
            ..Default::default()
        };
        let r = optimise(&config, &settings, &Interrupt::new(), |_, _| {});
        assert!(r.episode.episode_return() > r.warm_start_return);
        let rrt = crate::rrt::run(&config, &Default::default(), 0).unwrap().1;
        assert!(r.episode.episode_return() > rrt.episode_return());
    }
}
