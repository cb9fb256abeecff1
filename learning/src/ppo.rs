//! Proximal policy optimisation, paper §III-D, eq. (1)–(4) and Fig. 2, read top to bottom.
//!
//! One update: roll out `envs` episodes side by side with the current policy, compute the
//! advantages of eq. (4) in plain Rust, then run `epochs` passes of minibatch gradient steps on
//! `L = -L^CLIP + c1·L^VF - c2·E` (eq. 1's objective, negated for a minimiser). The tricks that
//! decide whether PPO works are marked `Trick:` where they happen.

use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use hardware::board::EPISODE_STEPS;
use hardware::noise::NoiseSource;
use serde::{Deserialize, Serialize};

use crate::env::{
    ACT_DIM, EnvConfig, OBS_DIM, Pair, Perturbation, ReachEnv, evaluate, observation_min_std,
};
use crate::nets::{PolicyNet, ValueNet, matrix, to_vec, training_device, vector};
use crate::normalizer::RunningNormalizer;
use crate::{Curve, Interrupt, TrainError};

/// `ln(2π)`.
const LN_2PI: f32 = 1.837_877_1;

/// Hyper-parameters. The defaults are the paper's where it gives them (ε, c1, c2, γ, λ) and
/// otherwise chosen by a small sweep on the twin (learning rate, batch: see the issue notes).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Clip ratio ε of eq. (2).
    pub clip_epsilon: f32,
    /// Weight c1 of the value loss in eq. (1).
    pub value_coef: f32,
    /// Weight c2 of the entropy bonus in eq. (1).
    pub entropy_coef: f32,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ; 1.0 is eq. (4)'s truncated sum of discounted TD errors.
    pub gae_lambda: f64,
    pub learning_rate: f64,
    /// Episodes rolled out side by side per update.
    pub envs: usize,
    pub epochs: usize,
    pub minibatch: usize,
    /// Per-tensor gradient-norm bound (burn's `GradientClipping::Norm`).
    pub max_grad_norm: f32,
    /// Trick: rewards are divided by the running standard deviation of the discounted return
    /// before learning (SB3's VecNormalize / CleanRL's NormalizeReward): far from the target a
    /// step earns about −40 and on it about +1000, and a fixed scale is either too small for
    /// the value net to resolve the approach or too large once the bonus appears. Reported
    /// returns are always the raw ones.
    pub normalize_rewards: bool,
    /// Initial log standard deviation of the policy's Gaussian.
    pub initial_log_std: f32,
    /// Test with the mean action every this many episodes.
    pub test_every: usize,
    pub perturbation: Perturbation,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            clip_epsilon: 0.2,
            value_coef: 0.5,
            entropy_coef: 1e-3,
            gamma: 0.99,
            gae_lambda: 1.0,
            learning_rate: 1e-3,
            envs: 16,
            epochs: 10,
            minibatch: 160,
            max_grad_norm: 0.5,
            normalize_rewards: true,
            test_every: 100,
            initial_log_std: crate::nets::INITIAL_LOG_STD,
            perturbation: Perturbation::TRAINING,
        }
    }
}

/// Policy and value nets, trained together by one optimiser on the combined loss (1).
#[derive(Module, Debug)]
pub struct ActorCritic {
    pub policy: PolicyNet,
    pub value: ValueNet,
}

impl ActorCritic {
    pub fn new(seed: u64, initial_log_std: f32, device: &Device) -> Self {
        let mut rng = NoiseSource::new(seed ^ 0x5EED_0F_A11);
        ActorCritic {
            policy: PolicyNet::with_log_std(OBS_DIM, ACT_DIM, initial_log_std, &mut rng, device),
            value: ValueNet::new(OBS_DIM, &mut rng, device),
        }
    }
}

/// A trained (or training) agent: the networks and the observation statistics they expect.
#[derive(Clone, Debug)]
pub struct PpoAgent {
    pub nets: ActorCritic,
    pub normalizer: RunningNormalizer,
}

impl PpoAgent {
    pub fn new(seed: u64, initial_log_std: f32) -> Self {
        PpoAgent {
            nets: ActorCritic::new(seed, initial_log_std, &training_device()),
            normalizer: RunningNormalizer::new(observation_min_std()),
        }
    }

    /// Mean actions (the test-time policy) for a batch of raw observations.
    pub fn mean_actions(&self, observations: &[[f32; OBS_DIM]]) -> Vec<[f64; ACT_DIM]> {
        let policy = self.nets.policy.valid();
        let device = policy.log_std.val().device();
        let rows: Vec<Vec<f32>> = observations
            .iter()
            .map(|o| self.normalizer.normalize(o))
            .collect();
        let mean = to_vec(policy.forward(matrix(&rows, OBS_DIM, &device)));
        mean.chunks(ACT_DIM)
            .map(|m| std::array::from_fn(|j| m[j] as f64))
            .collect()
    }

    pub fn mean_action(&self, observation: &[f32; OBS_DIM]) -> [f64; ACT_DIM] {
        self.mean_actions(std::slice::from_ref(observation))[0]
    }
}

// ---- The pieces of the loss, each checked by hand in the tests ----

/// Log-density of `actions` under the diagonal Gaussian `(mean, exp(log_std))`, summed over
/// action dimensions: `[n, a] → [n]`.
pub fn gaussian_log_prob(mean: Tensor<2>, log_std: Tensor<1>, actions: Tensor<2>) -> Tensor<1> {
    let log_std = log_std.unsqueeze::<2>();
    let z = (actions - mean) / log_std.clone().exp();
    let per_dim = z.square().mul_scalar(-0.5) - log_std - LN_2PI * 0.5;
    per_dim.sum_dim(1).squeeze_dim(1)
}

/// Entropy of the diagonal Gaussian, `Σ (½ + ½ ln 2π + log σ)`: `[a] → [1]`.
pub fn gaussian_entropy(log_std: Tensor<1>) -> Tensor<1> {
    log_std.add_scalar(0.5 + 0.5 * LN_2PI).sum()
}

/// `L^CLIP` of eq. (2): the mean over the batch of `min(r·A, clip(r, 1-ε, 1+ε)·A)`.
pub fn clipped_surrogate(ratio: Tensor<1>, advantages: Tensor<1>, epsilon: f32) -> Tensor<1> {
    let unclipped = ratio.clone() * advantages.clone();
    let clipped = ratio.clamp(1.0 - epsilon, 1.0 + epsilon) * advantages;
    unclipped.min_pair(clipped).mean()
}

/// `L^VF` of eq. (3): the mean squared error of the value against its target.
pub fn value_loss(values: Tensor<1>, targets: Tensor<1>) -> Tensor<1> {
    (values - targets).square().mean()
}

/// Advantages of eq. (4) for one episode (GAE; λ = 1 gives the truncated discounted sum of
/// TD errors `δ_t = r_t + γ V(s_{t+1}) − V(s_t)`). `values` has one entry per reward and
/// `bootstrap` is `V(s_T)`: the episode ends on a time limit, which is a truncation, so the
/// value of the state it stopped in still counts (Trick: time-limit bootstrap).
pub fn advantages(
    rewards: &[f64],
    values: &[f64],
    bootstrap: f64,
    gamma: f64,
    lambda: f64,
) -> Vec<f64> {
    assert_eq!(rewards.len(), values.len());
    let mut out = vec![0.0; rewards.len()];
    let mut running = 0.0;
    for t in (0..rewards.len()).rev() {
        let next_value = if t + 1 < values.len() {
            values[t + 1]
        } else {
            bootstrap
        };
        let delta = rewards[t] + gamma * next_value - values[t];
        running = delta + gamma * lambda * running;
        out[t] = running;
    }
    out
}

/// Where the learning signal comes from: the task reward (PPO) or a learned one (GAIL's
/// discriminator). Called once per rollout with its raw (observation, action) pairs in
/// sample-major order and the task's rewards for them; returns the rewards to learn from.
/// Reported returns and test curves always use the task reward.
pub trait LearningSignal {
    fn rewards(&mut self, pairs: &[Pair], task_rewards: &[f64]) -> Vec<f64>;
}

/// PPO's signal: the task reward itself.
pub struct TaskReward;

impl LearningSignal for TaskReward {
    fn rewards(&mut self, _pairs: &[Pair], task_rewards: &[f64]) -> Vec<f64> {
        task_rewards.to_vec()
    }
}

/// What a training run produced.
pub struct PpoRun {
    pub agent: PpoAgent,
    /// Mean training return (with exploration and perturbation) per update, at the episode count.
    pub train_curve: Curve,
    /// Test return (mean action, no perturbation) every `test_every` episodes.
    pub test_curve: Curve,
    /// Episodes actually run (fewer than asked when interrupted).
    pub episodes: usize,
}

/// Test return: one episode with the mean action on the unperturbed dynamics.
pub fn test_return(agent: &PpoAgent, env_config: &EnvConfig) -> f64 {
    evaluate(env_config, |o, _| agent.mean_action(o)).episode_return()
}

/// Trains a PPO agent for `episodes` episodes. `on_update(episodes_done, agent)` is called
/// after every update (for progress and checkpoints); `interrupt` stops it cleanly between
/// updates.
pub fn train(
    config: &PpoConfig,
    env_config: &EnvConfig,
    episodes: usize,
    seed: u64,
    interrupt: &Interrupt,
    on_update: impl FnMut(usize, &PpoAgent, &Curve),
) -> Result<PpoRun, TrainError> {
    train_with(
        config,
        env_config,
        episodes,
        seed,
        &mut TaskReward,
        interrupt,
        on_update,
    )
}

/// [`train`] learning from `signal` instead of the task reward.
pub fn train_with(
    config: &PpoConfig,
    env_config: &EnvConfig,
    episodes: usize,
    seed: u64,
    signal: &mut dyn LearningSignal,
    interrupt: &Interrupt,
    mut on_update: impl FnMut(usize, &PpoAgent, &Curve),
) -> Result<PpoRun, TrainError> {
    if episodes == 0 {
        return Err(TrainError::Input("--episodes must be at least 1".into()));
    }
    let device = training_device();
    let mut agent = PpoAgent::new(seed, config.initial_log_std);
    let mut optimizer = AdamConfig::new()
        .with_epsilon(1e-5) // Trick: Adam ε = 1e-5 instead of 1e-8.
        .with_grad_clipping(Some(GradientClippingConfig::Norm(config.max_grad_norm))) // Trick: gradient clipping.
        .init();
    let mut rng = NoiseSource::new(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0xA5);
    let first_seed = seed.wrapping_mul(1000);
    let mut envs = ReachEnv::batch(env_config, config.perturbation, config.envs, first_seed);
    let updates = episodes.div_ceil(config.envs);
    let n_samples = config.envs * EPISODE_STEPS;
    let mut train_curve = Curve::new();
    let mut test_curve = Curve::new();
    let mut done = 0;
    let mut next_test = config.test_every;
    let mut return_stats = RunningNormalizer::new(vec![1e-8]);

    for update in 0..updates {
        if interrupt.is_set() {
            break;
        }
        // Trick: linear learning-rate annealing to zero over the run.
        let lr = config.learning_rate * (1.0 - update as f64 / updates as f64);

        // ---- Rollout: all envs step together so each policy call is one batched forward ----
        let policy = agent.nets.policy.valid();
        let value_net = agent.nets.value.valid();
        let plain = policy.log_std.val().device();
        let log_std: Vec<f32> = to_vec(policy.log_std());
        let std: Vec<f64> = log_std.iter().map(|l| (*l as f64).exp()).collect();
        let mut raw_obs: Vec<[f32; OBS_DIM]> = envs.iter_mut().map(ReachEnv::reset).collect();
        // Sample-major buffers indexed [t * envs + e].
        let mut obs_buf: Vec<Vec<f32>> = Vec::with_capacity(n_samples);
        let mut logp_buf: Vec<f32> = Vec::with_capacity(n_samples);
        let mut rew_buf: Vec<f64> = Vec::with_capacity(n_samples);
        let mut pair_buf: Vec<Pair> = Vec::with_capacity(n_samples);
        let mut val_buf: Vec<f64> = Vec::with_capacity(n_samples);
        let mut returns = vec![0.0; config.envs];
        for _t in 0..EPISODE_STEPS {
            agent.normalizer.update(&raw_obs);
            let normed: Vec<Vec<f32>> = raw_obs
                .iter()
                .map(|o| agent.normalizer.normalize(o))
                .collect();
            let x = matrix(&normed, OBS_DIM, &plain);
            let mean = to_vec(policy.forward(x.clone()));
            let values = to_vec(value_net.forward(x));
            for e in 0..config.envs {
                let mut a = [0f32; ACT_DIM];
                let mut logp = 0.0;
                for j in 0..ACT_DIM {
                    let noise = rng.gaussian();
                    a[j] = (mean[e * ACT_DIM + j] as f64 + std[j] * noise) as f32;
                    logp += -0.5 * noise * noise - log_std[j] as f64 - 0.5 * LN_2PI as f64;
                }
                // Trick: the env clips the action; the log-prob is of the unclipped sample.
                let action: [f64; ACT_DIM] = std::array::from_fn(|j| a[j] as f64);
                let step = envs[e].step(&action);
                returns[e] += step.reward;
                pair_buf.push((raw_obs[e], a));
                obs_buf.push(normed[e].clone());
                logp_buf.push(logp as f32);
                rew_buf.push(step.reward);
                val_buf.push(values[e] as f64);
                raw_obs[e] = step.observation;
            }
        }
        let mut rew_buf = signal.rewards(&pair_buf, &rew_buf);
        if config.normalize_rewards {
            let mut discounted = vec![0.0f64; config.envs];
            for t in 0..EPISODE_STEPS {
                for e in 0..config.envs {
                    discounted[e] = discounted[e] * config.gamma + rew_buf[t * config.envs + e];
                }
                let g: Vec<[f32; 1]> = discounted.iter().map(|g| [*g as f32]).collect();
                return_stats.update(&g);
            }
            let scale = 1.0 / return_stats.var[0].sqrt().max(1e-8);
            for r in &mut rew_buf {
                *r = (*r * scale).clamp(-10.0, 10.0);
            }
        }
        // Every episode was truncated at 40 steps: bootstrap from the value of its last state.
        let last: Vec<Vec<f32>> = raw_obs
            .iter()
            .map(|o| agent.normalizer.normalize(o))
            .collect();
        let bootstrap = to_vec(value_net.forward(matrix(&last, OBS_DIM, &plain)));

        // ---- Advantages, eq. (4), per episode in plain Rust ----
        let mut adv_buf = vec![0.0f32; n_samples];
        let mut ret_buf = vec![0.0f32; n_samples];
        for e in 0..config.envs {
            let idx: Vec<usize> = (0..EPISODE_STEPS).map(|t| t * config.envs + e).collect();
            let r: Vec<f64> = idx.iter().map(|&i| rew_buf[i]).collect();
            let v: Vec<f64> = idx.iter().map(|&i| val_buf[i]).collect();
            let a = advantages(&r, &v, bootstrap[e] as f64, config.gamma, config.gae_lambda);
            for (k, &i) in idx.iter().enumerate() {
                adv_buf[i] = a[k] as f32;
                ret_buf[i] = (a[k] + v[k]) as f32;
            }
        }

        // ---- Optimise the combined loss over minibatches ----
        let mut order: Vec<usize> = (0..n_samples).collect();
        for _epoch in 0..config.epochs {
            shuffle(&mut order, &mut rng);
            for chunk in order.chunks(config.minibatch) {
                let obs: Vec<&[f32]> = chunk.iter().map(|&i| obs_buf[i].as_slice()).collect();
                let acts: Vec<&[f32]> = chunk.iter().map(|&i| pair_buf[i].1.as_slice()).collect();
                let old_logp: Vec<f32> = chunk.iter().map(|&i| logp_buf[i]).collect();
                let mut adv: Vec<f32> = chunk.iter().map(|&i| adv_buf[i]).collect();
                // Trick: advantages normalised per minibatch.
                normalize_in_place(&mut adv);
                let targets: Vec<f32> = chunk.iter().map(|&i| ret_buf[i]).collect();

                let x = matrix(&obs, OBS_DIM, &device);
                let mean = agent.nets.policy.forward(x.clone());
                let log_std = agent.nets.policy.log_std();
                let logp =
                    gaussian_log_prob(mean, log_std.clone(), matrix(&acts, ACT_DIM, &device));
                let ratio = (logp - vector(&old_logp, &device)).exp();
                let l_clip = clipped_surrogate(ratio, vector(&adv, &device), config.clip_epsilon);
                let l_vf = value_loss(agent.nets.value.forward(x), vector(&targets, &device));
                let entropy = gaussian_entropy(log_std);
                let loss = l_clip.neg() + l_vf.mul_scalar(config.value_coef)
                    - entropy.mul_scalar(config.entropy_coef);
                let grads = GradientsParams::from_grads(loss.backward(), &agent.nets);
                agent.nets = optimizer.step(lr, agent.nets, grads);
            }
        }

        done = (done + config.envs).min(episodes);
        let mean_return = returns.iter().sum::<f64>() / returns.len() as f64;
        train_curve.push((done, mean_return));
        // Every update adds episodes, so a test is never taken twice at one count.
        if done >= next_test || update + 1 == updates {
            test_curve.push((done, test_return(&agent, env_config)));
            while next_test <= done {
                next_test += config.test_every;
            }
        }
        on_update(done, &agent, &test_curve);
    }
    Ok(PpoRun {
        agent,
        train_curve,
        test_curve,
        episodes: done,
    })
}

/// Fisher–Yates with our generator.
pub(crate) fn shuffle(order: &mut [usize], rng: &mut NoiseSource) {
    for i in (1..order.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
}

fn normalize_in_place(x: &mut [f32]) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / (n - 1.0).max(1.0);
    let std = var.sqrt() + 1e-8;
    for v in x {
        *v = (*v - mean) / std;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::default_device;

    fn close(a: f32, b: f64, tol: f64) {
        assert!((a as f64 - b).abs() < tol, "{a} vs {b}");
    }

    #[test]
    fn clipped_surrogate_by_hand() {
        let d = default_device();
        // r = 1.5 with A = 2 is clipped to 1.2·2; r = 0.5 with A = -1: min(-0.5, -0.8) = -0.8;
        // r = 1.1 with A = 3 is inside the clip range: 3.3. Mean = (2.4 - 0.8 + 3.3) / 3.
        let l = clipped_surrogate(
            vector(&[1.5, 0.5, 1.1], &d),
            vector(&[2.0, -1.0, 3.0], &d),
            0.2,
        );
        close(to_vec(l)[0], (2.4 - 0.8 + 3.3) / 3.0, 1e-6);
    }

    #[test]
    fn value_loss_by_hand() {
        let d = default_device();
        let l = value_loss(vector(&[1.0, 2.0], &d), vector(&[0.0, 4.0], &d));
        close(to_vec(l)[0], (1.0 + 4.0) / 2.0, 1e-6);
    }

    #[test]
    fn gaussian_log_prob_and_entropy_by_hand() {
        let d = default_device();
        let ln2pi = (2.0 * std::f64::consts::PI).ln();
        // One sample, two dims: mean (0, 1), σ = (1, e^-1), action (1, 1).
        // dim 0: -½·1 - 0 - ½ln2π; dim 1: -0 + 1 - ½ln2π.
        let lp = gaussian_log_prob(
            matrix(&[[0.0f32, 1.0]], 2, &d),
            vector(&[0.0, -1.0], &d),
            matrix(&[[1.0f32, 1.0]], 2, &d),
        );
        close(to_vec(lp)[0], -0.5 + 1.0 - ln2pi, 1e-5);
        let h = gaussian_entropy(vector(&[0.0, -1.0], &d));
        close(to_vec(h)[0], 2.0 * (0.5 + 0.5 * ln2pi) - 1.0, 1e-5);
    }

    #[test]
    fn a_short_seeded_run_raises_the_test_return_clearly() {
        let config = EnvConfig {
            model: hardware::device::default_true_model(),
            target: hardware::board::TargetId::new(7).unwrap(),
            perturbation: Perturbation::NONE,
        };
        let run = |episodes| {
            train(
                &PpoConfig::default(),
                &config,
                episodes,
                0,
                &Interrupt::new(),
                |_, _, _| {},
            )
            .unwrap()
            .test_curve
        };
        let curve = run(480);
        let (first, last) = (curve.first().unwrap().1, curve.last().unwrap().1);
        // Standing still at home earns about -1550 on T7; the start is near that.
        assert!(last - first > 1500.0, "{curve:?}");
        // Deterministic from the seed.
        assert_eq!(run(32), run(32));
    }

    #[test]
    fn a_learning_signal_replaces_the_task_reward() {
        // A signal that pays for turning the handle, which the task reward cannot see: PPO
        // learns to turn it, and the test curve is still the task's return.
        struct RollReward;
        impl LearningSignal for RollReward {
            fn rewards(&mut self, pairs: &[Pair], _task: &[f64]) -> Vec<f64> {
                pairs
                    .iter()
                    .map(|(_, a)| a[3].clamp(-1.0, 1.0) as f64)
                    .collect()
            }
        }
        let config = EnvConfig {
            model: hardware::device::default_true_model(),
            target: hardware::board::TargetId::new(0).unwrap(),
            perturbation: Perturbation::NONE,
        };
        let mean_roll = |signal: &mut dyn LearningSignal| {
            let run = train_with(
                &PpoConfig::default(),
                &config,
                320,
                4,
                signal,
                &Interrupt::new(),
                |_, _, _| {},
            )
            .unwrap();
            let episode = evaluate(&config, |o, _| run.agent.mean_action(o));
            assert_eq!(run.test_curve.last().unwrap().1, episode.episode_return());
            episode.actions.iter().map(|a| a[3]).sum::<f64>() / episode.actions.len() as f64
        };
        let (paid, blind) = (mean_roll(&mut RollReward), mean_roll(&mut TaskReward));
        assert!(
            paid > blind + 0.3,
            "mean roll action {paid} paid for, {blind} under the task reward"
        );
    }

    #[test]
    fn advantages_of_eq_4_on_a_three_step_toy() {
        // r = (1, 2, 3), V = (0.5, 1, 1.5), V(s_3) = 2, γ = 0.9.
        // δ0 = 1 + 0.9·1 - 0.5 = 1.4; δ1 = 2 + 0.9·1.5 - 1 = 2.35; δ2 = 3 + 0.9·2 - 1.5 = 3.3.
        // A2 = 3.3; A1 = 2.35 + 0.9·3.3 = 5.32; A0 = 1.4 + 0.9·5.32 = 6.188.
        let a = advantages(&[1.0, 2.0, 3.0], &[0.5, 1.0, 1.5], 2.0, 0.9, 1.0);
        for (x, e) in a.iter().zip([6.188, 5.32, 3.3]) {
            assert!((x - e).abs() < 1e-12, "{a:?}");
        }
        // λ = 0 leaves the one-step TD errors.
        let td = advantages(&[1.0, 2.0, 3.0], &[0.5, 1.0, 1.5], 2.0, 0.9, 0.0);
        for (x, e) in td.iter().zip([1.4, 2.35, 3.3]) {
            assert!((x - e).abs() < 1e-12);
        }
    }
}
