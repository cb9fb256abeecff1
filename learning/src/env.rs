//! The reaching task as an environment: start at home, reach one target in 40 steps of 50 ms,
//! on the hardware twin with a model file (`rig-model.md` §2, learning.md "Environment").
//!
//! An action is the four joint velocities in [-1, 1], scaled to the velocity limits and passed
//! through the same safety limiter the rig applies ([`twin::safety::clamp_command`]). The
//! observation is computed from measured joint positions only ([`observe`]), so the same
//! function turns a rig recording into the states GAIL and the live scores see.

use twin::actuator::{ActuatorModel, Twin, period_steps};
use twin::board::{CONTROL_PERIOD, EPISODE_STEPS, HOME, TargetId, step_reward};
use twin::joints::{JointVector, N_JOINTS, velocity_limits};
use twin::kinematics::{forward, inverse};
use twin::noise::NoiseSource;
use twin::safety::{DEFAULT_LOOKAHEAD, clamp_command};
use twin::trajectory::Trajectory;

/// Observation size: joints (4), joint velocities (4), tip (3), tip→target in metres (3),
/// joint error to the target pose (3: pitch, yaw, insertion), the same error in the near field
/// (3), time remaining (1).
pub const OBS_DIM: usize = 21;
/// Action size: one velocity per joint.
pub const ACT_DIM: usize = N_JOINTS;

/// One (raw observation, action) pair, the unit demonstrations and discriminators work in.
pub type Pair = ([f32; OBS_DIM], [f32; ACT_DIM]);

/// Scale of the near-field features, metres of tip motion. The reward's exponential bonus pays
/// only within a few millimetres; a running normaliser fitted to the whole 10–15 cm approach
/// squeezes that region to a few hundredths, so the joint error is also given through
/// `tanh(error / scale)` with a scale worth 3 mm at the tip.
const NEAR_FIELD_M: f64 = 0.003;

/// Gaussian perturbation of the dynamics (paper §III-C), used in training and off at test.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Perturbation {
    /// Relative standard deviation of each joint's gain `k` and time constant `tau`, drawn once
    /// per episode.
    pub parameter_std: f64,
    /// Standard deviation of noise added to every action (in the [-1, 1] action units).
    pub action_std: f64,
}

impl Perturbation {
    pub const NONE: Perturbation = Perturbation {
        parameter_std: 0.0,
        action_std: 0.0,
    };
    pub const TRAINING: Perturbation = Perturbation {
        parameter_std: 0.05,
        action_std: 0.05,
    };
}

/// Everything that defines a task environment.
#[derive(Clone, Debug)]
pub struct EnvConfig {
    pub model: ActuatorModel,
    pub target: TargetId,
    pub perturbation: Perturbation,
}

impl EnvConfig {
    /// The task on `model`'s dynamics without perturbation: how every controller is tested.
    pub fn nominal(model: ActuatorModel, target: TargetId) -> Self {
        EnvConfig {
            model,
            target,
            perturbation: Perturbation::NONE,
        }
    }
}

/// The observation of the state at step `step` (0..=40), from measured positions now and one
/// control period before.
pub fn observe(
    q: &JointVector,
    q_prev: &JointVector,
    target: TargetId,
    step: usize,
) -> [f32; OBS_DIM] {
    let tip = forward(q);
    let to_target = target.position() - tip;
    // The pose that puts the tip on the target: with the joint error the policy's job is close
    // to a per-joint saturating P-controller, which PPO finds in a few hundred episodes.
    let goal = inverse(&target.position(), q[3]).expect("targets lie below the fulcrum");
    let mut o = [0f32; OBS_DIM];
    for j in 0..N_JOINTS {
        o[j] = q[j] as f32;
        o[4 + j] = ((q[j] - q_prev[j]) / CONTROL_PERIOD) as f32;
    }
    for k in 0..3 {
        o[8 + k] = tip[k] as f32;
        o[11 + k] = to_target[k] as f32;
        let error = goal[k] - q[k];
        // Angles are worth `insertion` metres per radian at the tip.
        let metres = if k < 2 { error * q[2] } else { error };
        o[14 + k] = error as f32;
        o[17 + k] = (metres / NEAR_FIELD_M).tanh() as f32;
    }
    o[20] = time_remaining(step);
    o
}

/// The observation's last feature: the fraction of the episode left at `step` (0 after it).
pub fn time_remaining(step: usize) -> f32 {
    (EPISODE_STEPS.saturating_sub(step)) as f32 / EPISODE_STEPS as f32
}

/// The smallest spread each observation feature is normalised by (see
/// [`crate::normalizer::RunningNormalizer::min_std`]): about what matters at the tip, 1 mm.
pub fn observation_min_std() -> Vec<f64> {
    let mut s = vec![0.0; OBS_DIM];
    s[..4].copy_from_slice(&[0.004, 0.004, 0.001, 0.05]); // joints: rad, rad, m, rad
    s[4..8].copy_from_slice(&[0.08, 0.08, 0.02, 0.5]); // joint rates
    s[8..14].fill(0.001); // tip and tip→target, m
    s[14..17].copy_from_slice(&[0.004, 0.004, 0.001]); // joint error
    s[17..20].fill(0.1); // near field (tanh)
    s[20] = 0.1; // time remaining
    s
}

/// Joint velocity command for an action in [-1, 1] (clipped) before the safety limiter.
pub fn action_to_velocity(action: &[f64; ACT_DIM]) -> JointVector {
    let limits = velocity_limits();
    std::array::from_fn(|j| action[j].clamp(-1.0, 1.0) * limits[j])
}

/// The inverse of [`action_to_velocity`] (for demonstrations given as velocities).
pub fn velocity_to_action(u: &JointVector) -> [f64; ACT_DIM] {
    let limits = velocity_limits();
    std::array::from_fn(|j| (u[j] / limits[j]).clamp(-1.0, 1.0))
}

/// What one step returns.
#[derive(Clone, Copy, Debug)]
pub struct Step {
    pub observation: [f32; OBS_DIM],
    pub reward: f64,
    /// Tip–target distance after the step, metres.
    pub distance: f64,
}

/// One reaching environment.
pub struct ReachEnv {
    config: EnvConfig,
    rng: NoiseSource,
    twin: Twin,
    q: JointVector,
    q_prev: JointVector,
    step: usize,
    ms_per_step: usize,
}

impl ReachEnv {
    pub fn new(config: EnvConfig, seed: u64) -> Self {
        let twin = Twin::new(&config.model, HOME);
        let ms_per_step = period_steps(CONTROL_PERIOD).expect("50 ms is a whole number of ms");
        ReachEnv {
            config,
            rng: NoiseSource::new(seed),
            twin,
            q: HOME,
            q_prev: HOME,
            step: 0,
            ms_per_step,
        }
    }

    /// `count` copies of the task with `perturbation`, seeded `first_seed + i`.
    pub fn batch(
        config: &EnvConfig,
        perturbation: Perturbation,
        count: usize,
        first_seed: u64,
    ) -> Vec<ReachEnv> {
        (0..count)
            .map(|i| {
                let config = EnvConfig {
                    perturbation,
                    ..config.clone()
                };
                ReachEnv::new(config, first_seed.wrapping_add(i as u64))
            })
            .collect()
    }

    pub fn target(&self) -> TargetId {
        self.config.target
    }

    /// Starts an episode at home, with freshly perturbed dynamics when training.
    pub fn reset(&mut self) -> [f32; OBS_DIM] {
        let p = self.config.perturbation.parameter_std;
        let mut model = self.config.model.clone();
        if p > 0.0 {
            for joint in &mut model.joints {
                // Multiplicative and clamped, so a draw never makes a gain or time constant
                // non-positive.
                joint.k *= (1.0 + p * self.rng.gaussian()).clamp(0.5, 1.5);
                joint.tau *= (1.0 + p * self.rng.gaussian()).clamp(0.5, 1.5);
            }
        }
        self.twin = Twin::new(&model, HOME);
        self.q = self.twin.measure();
        self.q_prev = self.q;
        self.step = 0;
        self.observation()
    }

    pub fn observation(&self) -> [f32; OBS_DIM] {
        observe(&self.q, &self.q_prev, self.config.target, self.step)
    }

    /// Measured joints now.
    pub fn joints(&self) -> JointVector {
        self.q
    }

    /// Applies `action` for one control period.
    pub fn step(&mut self, action: &[f64; ACT_DIM]) -> Step {
        let mut a = *action;
        let s = self.config.perturbation.action_std;
        if s > 0.0 {
            for x in &mut a {
                *x += s * self.rng.gaussian();
            }
        }
        let (u, _) = clamp_command(&self.q, &action_to_velocity(&a), DEFAULT_LOOKAHEAD);
        self.twin.advance(&u, self.ms_per_step);
        self.q_prev = self.q;
        self.q = self.twin.measure();
        self.step += 1;
        let distance = (forward(&self.twin.output()) - self.config.target.position()).norm();
        Step {
            observation: self.observation(),
            reward: step_reward(distance),
            distance,
        }
    }
}

/// A finished episode: what was measured, what was commanded and what it earned.
#[derive(Clone, Debug)]
pub struct Episode {
    pub target: TargetId,
    /// Measured joints at steps 0..=40.
    pub positions: Vec<JointVector>,
    /// Actions in [-1, 1] at steps 0..40.
    pub actions: Vec<[f64; ACT_DIM]>,
    pub rewards: Vec<f64>,
    pub final_distance: f64,
}

impl Episode {
    pub fn episode_return(&self) -> f64 {
        self.rewards.iter().sum()
    }

    /// The episode as a trajectory for the rig (positions and the velocity commands).
    pub fn to_trajectory(&self) -> Trajectory {
        let mut t = Trajectory::new(CONTROL_PERIOD, self.positions.clone());
        t.commands = self.actions.iter().map(action_to_velocity).collect();
        t.commands.push([0.0; N_JOINTS]);
        t
    }
}

/// Runs one whole episode with `policy` choosing actions from observations.
pub fn run_episode(
    env: &mut ReachEnv,
    mut policy: impl FnMut(&[f32; OBS_DIM], usize) -> [f64; ACT_DIM],
) -> Episode {
    let mut obs = env.reset();
    let mut episode = Episode {
        target: env.target(),
        positions: vec![env.joints()],
        actions: Vec::with_capacity(EPISODE_STEPS),
        rewards: Vec::with_capacity(EPISODE_STEPS),
        final_distance: f64::NAN,
    };
    for t in 0..EPISODE_STEPS {
        let action = policy(&obs, t);
        let step = env.step(&action);
        episode.positions.push(env.joints());
        episode.actions.push(action);
        episode.rewards.push(step.reward);
        episode.final_distance = step.distance;
        obs = step.observation;
    }
    episode
}

/// One episode on the unperturbed dynamics: how every controller is tested and scored. The
/// twin is deterministic then, so one episode is the exact expected return.
pub fn evaluate(
    config: &EnvConfig,
    policy: impl FnMut(&[f32; OBS_DIM], usize) -> [f64; ACT_DIM],
) -> Episode {
    let mut env = ReachEnv::new(
        EnvConfig {
            perturbation: Perturbation::NONE,
            ..config.clone()
        },
        0,
    );
    run_episode(&mut env, policy)
}

/// Replays joint velocity commands (one per control period, at most 40) from home through the
/// servo model and scores them with the task reward. RRT paths, experts and the optimiser all
/// end up here, so every controller is scored the same way.
pub fn execute_velocities(config: &EnvConfig, commands: &[JointVector]) -> Episode {
    let mut i = 0;
    evaluate(config, |_, _| {
        let u = commands.get(i).copied().unwrap_or([0.0; N_JOINTS]);
        i += 1;
        velocity_to_action(&u)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(target: usize) -> EnvConfig {
        EnvConfig::nominal(ActuatorModel::nominal(), TargetId::new(target).unwrap())
    }

    #[test]
    fn standing_still_earns_the_reward_at_ten_centimetres_forty_times() {
        let mut env = ReachEnv::new(config(0), 1);
        let e = run_episode(&mut env, |_, _| [0.0; ACT_DIM]);
        // Home is 10 cm sideways and 1 cm above T0: Δ = √(100² + 10²) mm.
        let delta_mm = (100f64.powi(2) + 10f64.powi(2)).sqrt();
        let per_step = 10.0 - 0.5 * delta_mm + 1000.0 * (-delta_mm).exp();
        assert!((e.episode_return() - 40.0 * per_step).abs() < 1e-6);
        assert_eq!(e.positions.len(), 41);
    }

    #[test]
    fn the_same_seed_gives_the_same_perturbed_episode() {
        let mut c = config(3);
        c.perturbation = Perturbation::TRAINING;
        let run = |seed| {
            let mut env = ReachEnv::new(c.clone(), seed);
            run_episode(&mut env, |_, t| [0.5, -0.3, 0.1, (t as f64 * 0.1).sin()])
        };
        let (a, b, other) = (run(7), run(7), run(8));
        assert_eq!(a.rewards, b.rewards);
        assert_ne!(a.rewards, other.rewards);
    }

    #[test]
    fn observation_by_hand() {
        let t0 = TargetId::new(0).unwrap();
        let q = HOME;
        let mut q_prev = HOME;
        q_prev[0] -= 0.01;
        let o = observe(&q, &q_prev, t0, 10);
        assert!((o[4] - 0.2).abs() < 1e-6, "pitch rate 0.01 rad / 50 ms");
        assert!((o[10] + 0.28).abs() < 1e-6, "tip z");
        assert!((o[11] - 0.10).abs() < 1e-6 && (o[13] + 0.01).abs() < 1e-6);
        let goal = inverse(&t0.position(), 0.0).unwrap();
        assert!((o[15] as f64 - goal[1]).abs() < 1e-6, "yaw error");
        assert!((o[19] as f64 - ((goal[2] - 0.28) / 0.003).tanh()).abs() < 1e-6);
        assert!((o[20] - 0.75).abs() < 1e-6);
    }

    #[test]
    fn actions_pass_the_rig_limiter() {
        // Full insertion speed from near the top of the range must stop at the range.
        let mut env = ReachEnv::new(config(0), 1);
        env.reset();
        for _ in 0..40 {
            env.step(&[0.0, 0.0, 1.0, 0.0]);
        }
        let (_, hi) = twin::Joint::Insertion.range();
        // The limiter looks 50 ms ahead; the servo's lag carries the joint a little past.
        assert!(env.joints()[2] <= hi + 3e-3, "{:?}", env.joints());
        let mut free = ReachEnv::new(config(0), 1);
        free.reset();
        let before = free.joints()[2];
        free.step(&[0.0, 0.0, 1.0, 0.0]);
        assert!(
            free.joints()[2] > before + 0.002,
            "full speed inside the range is not limited"
        );
    }
}
