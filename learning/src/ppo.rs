//! Proximal policy optimisation, paper §III-D, eq. (1)–(4) and Fig. 2, read top to bottom.
//!
//! One update: roll out `envs` episodes side by side with the current policy, compute the
//! advantages of eq. (4) in plain Rust, then run `epochs` passes of minibatch gradient steps on
//! `L = -L^CLIP + c1·L^VF - c2·E` (eq. 1's objective, negated for a minimiser). The tricks that
//! decide whether PPO works are marked `Trick:` where they happen.
//!
//! The loss is written here as tensors (`clipped_surrogate`, `value_loss`,
//! `gaussian_log_prob`, `gaussian_entropy`): that is its definition, which burn's autodiff
//! differentiates in the tests. The learner runs the same forward pass, gradient and Adam
//! step written out by hand in [`crate::ppo_pass`], several times faster at these sizes and
//! tested equal to the tensor form.

use burn::module::Module;
use burn::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;
use twin::board::EPISODE_STEPS;
use twin::noise::NoiseSource;

use crate::env::{
    ACT_DIM, EnvConfig, OBS_DIM, Pair, Perturbation, ReachEnv, evaluate, observation_min_std,
};
use crate::nets::{PolicyNet, ValueNet, matrix, to_vec, training_device, vector};
use crate::normalizer::RunningNormalizer;
use crate::ppo_pass::{self, Adam, LossWeights, Minibatch, Scratch, Weights};
use crate::{Curve, Interrupt, TrainError};

/// `ln(2π)`.
pub(crate) const LN_2PI: f32 = 1.837_877_1;

/// Hyper-parameters. The defaults are the paper's where it gives them (ε, c1, c2, γ, λ) and
/// otherwise chosen by a small sweep on the twin (learning rate, batch; the sweep is
/// `docs/results/ppo-sweep.sh`).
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

/// Episodes of each task rolled out per update of a shared run.
pub const SHARED_ENVS_PER_TASK: usize = 4;

/// Minibatches per epoch of a shared update, whatever the task count (see [`PpoConfig::shared`]).
pub const SHARED_MINIBATCHES: usize = 6;

impl PpoConfig {
    /// The weights of loss (1) these settings give.
    pub fn loss_weights(&self) -> LossWeights {
        LossWeights {
            clip_epsilon: self.clip_epsilon,
            value_coef: self.value_coef,
            entropy_coef: self.entropy_coef,
        }
    }

    /// The shared (target-conditioned) protocol's settings for `tasks` tasks: four envs of
    /// each task per update, and a fixed count of gradient steps on each update's data.
    pub fn shared(tasks: usize) -> Self {
        let envs = SHARED_ENVS_PER_TASK * tasks.max(1);
        PpoConfig {
            envs,
            // Trick: a bounded step per update. Twelve tasks' update holds 1920 samples; the
            // per-task defaults (10 epochs of 160) would take 120 Adam steps on it, where a
            // per-task update takes 40, and move the policy several times as far from the one
            // that collected the data (`mean_policy_shift`), ending lower. Too few steps are
            // as bad (10 per update on four tasks' 640 samples). So: 5 epochs of 6
            // minibatches, 30 steps, for any task count (docs/results/ppo-shared).
            epochs: 5,
            minibatch: (envs * EPISODE_STEPS).div_ceil(SHARED_MINIBATCHES),
            ..PpoConfig::default()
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

    /// The same agent with its exploration log-std set to `log_std` on every joint.
    pub fn with_log_std(&self, log_std: f32) -> Self {
        let mut agent = self.clone();
        let device = agent.nets.policy.log_std.val().device();
        agent.nets.policy.log_std =
            burn::module::Param::from_tensor(Tensor::full([ACT_DIM], log_std, &device));
        agent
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

/// [`gaussian_log_prob`] of the sample `mean + σ·z`, from its standardised noise `z`, in plain
/// Rust: what the rollout stores per step without building a tensor (tested against it).
pub fn gaussian_log_prob_of_noise(z: &[f64], log_std: &[f32]) -> f64 {
    let mut logp = 0.0;
    for (z, log_std) in z.iter().zip(log_std) {
        logp += -0.5 * z * z - *log_std as f64 - 0.5 * LN_2PI as f64;
    }
    logp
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

/// Loss (1) of a minibatch as tensors, `-L^CLIP + c1·L^VF - c2·E`, on `nets`' device: the
/// definition. The learner runs its hand-written form ([`crate::ppo_pass`]), which is tested
/// against burn's autodiff of this; `train bench --ppo` times burn on it.
pub fn tensor_loss(nets: &ActorCritic, batch: &Minibatch, loss: LossWeights) -> Tensor<1> {
    let device = nets.policy.log_std.val().device();
    let x = matrix(
        &batch.observations.chunks(OBS_DIM).collect::<Vec<_>>(),
        OBS_DIM,
        &device,
    );
    let actions = matrix(
        &batch.actions.chunks(ACT_DIM).collect::<Vec<_>>(),
        ACT_DIM,
        &device,
    );
    let log_std = nets.policy.log_std();
    let logp = gaussian_log_prob(nets.policy.forward(x.clone()), log_std.clone(), actions);
    let ratio = (logp - vector(batch.old_log_probs, &device)).exp();
    let l_clip = clipped_surrogate(ratio, vector(batch.advantages, &device), loss.clip_epsilon);
    let l_vf = value_loss(nets.value.forward(x), vector(batch.targets, &device));
    l_clip.neg() + l_vf.mul_scalar(loss.value_coef)
        - gaussian_entropy(log_std).mul_scalar(loss.entropy_coef)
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

/// What a training run produced.
pub struct PpoRun {
    pub agent: PpoAgent,
    /// Mean training return (with exploration and perturbation) per update, at the episode count.
    pub train_curve: Curve,
    /// Test return (mean action, no perturbation) every `test_every` episodes.
    pub test_curve: Curve,
    /// The last of those test episodes (where it ended, what it earned).
    pub final_test: crate::env::Episode,
    /// Episodes actually run (fewer than asked when interrupted).
    pub episodes: usize,
    /// Where the run's time went (`train bench --ppo` prints it).
    pub timings: PpoTimings,
    /// How far an update moves the policy: the mean of [`PpoLearner::policy_shift`] over the
    /// updates that were followed by a test.
    pub mean_policy_shift: f64,
}

/// Wall time per phase of a run, and the gradient steps the learning phase took.
#[derive(Clone, Debug, Default)]
pub struct PpoTimings {
    /// Rollouts: the environments and the policy's batched forward passes.
    pub collect_s: f64,
    /// Advantages and the minibatch gradient steps.
    pub learn_s: f64,
    /// The mean-action tests.
    pub test_s: f64,
    pub minibatches: usize,
}

/// Test return: one episode with the mean action on the unperturbed dynamics.
pub fn test_return(agent: &PpoAgent, env_config: &EnvConfig) -> f64 {
    test_episode(agent, env_config).episode_return()
}

/// The test episode itself (where it ended, what it earned).
pub fn test_episode(agent: &PpoAgent, env_config: &EnvConfig) -> crate::env::Episode {
    evaluate(env_config, |o, _| agent.mean_action(o))
}

/// Trains a PPO agent for `episodes` episodes on one task (the paper's protocol).
/// `on_update(episodes_done, agent, test_curve)` is called after every update (for progress
/// and checkpoints); `interrupt` stops it cleanly between updates.
pub fn train(
    config: &PpoConfig,
    env_config: &EnvConfig,
    episodes: usize,
    seed: u64,
    interrupt: &Interrupt,
    mut on_update: impl FnMut(usize, &PpoAgent, &Curve),
) -> Result<PpoRun, TrainError> {
    let run = train_shared(
        config,
        std::slice::from_ref(env_config),
        episodes,
        seed,
        interrupt,
        |done, agent, tests| on_update(done, agent, &tests[0]),
    )?;
    let SharedPpoRun {
        agent,
        train_curve,
        mut test_curves,
        mut final_tests,
        episodes_per_task,
        timings,
        mean_policy_shift,
    } = run;
    Ok(PpoRun {
        agent,
        train_curve,
        test_curve: test_curves.remove(0),
        final_test: final_tests.remove(0),
        episodes: episodes_per_task,
        timings,
        mean_policy_shift,
    })
}

/// What a shared (target-conditioned) run produced: one agent, a test curve per task.
pub struct SharedPpoRun {
    pub agent: PpoAgent,
    /// Mean training return over every env per update, at the per-task episode count.
    pub train_curve: Curve,
    /// Per task (in the order given), the test return every `test_every` episodes of that task.
    pub test_curves: Vec<Curve>,
    /// Per task, the last test episode: the final agent's, unless the run was interrupted
    /// (then the last point of `test_curves`, or the final agent's when none was taken).
    pub final_tests: Vec<crate::env::Episode>,
    /// Episodes per task actually run.
    pub episodes_per_task: usize,
    pub timings: PpoTimings,
    /// As [`PpoRun::mean_policy_shift`].
    pub mean_policy_shift: f64,
}

/// Trains one policy on every task of `env_configs` at once, `episodes_per_task` episodes of
/// each (so the per-task budget is the per-task protocol's; one task is [`train`]).
/// `config.envs` must be a multiple of the task count so each update sees every task equally
/// often. `on_update(episodes_done, agent, test_curves)` is called after every update.
pub fn train_shared(
    config: &PpoConfig,
    env_configs: &[EnvConfig],
    episodes_per_task: usize,
    seed: u64,
    interrupt: &Interrupt,
    mut on_update: impl FnMut(usize, &PpoAgent, &[Curve]),
) -> Result<SharedPpoRun, TrainError> {
    let n = env_configs.len();
    if n == 0 {
        return Err(TrainError::Input("a run needs at least one task".into()));
    }
    if episodes_per_task == 0 {
        return Err(TrainError::Input("--episodes must be at least 1".into()));
    }
    if config.envs % n != 0 {
        return Err(TrainError::Input(format!(
            "envs = {} is not a multiple of the {n} tasks: each update must see every task equally",
            config.envs
        )));
    }
    let per_update = config.envs / n;
    let updates = episodes_per_task.div_ceil(per_update);
    let agent = PpoAgent::new(seed, config.initial_log_std);
    let mut learner = PpoLearner::new_shared(config, env_configs, seed, agent, updates);
    let mut train_curve = Curve::new();
    let mut test_curves = vec![Curve::new(); n];
    let mut final_tests = Vec::new();
    let mut done = 0;
    let mut next_test = config.test_every;
    let mut timings = PpoTimings::default();
    let mut shifts = Vec::new();
    for update in 0..updates {
        if interrupt.is_set() {
            break;
        }
        let started = Instant::now();
        let rollout = learner.collect();
        timings.collect_s += started.elapsed().as_secs_f64();
        let rewards = rollout.task_rewards.clone();
        let started = Instant::now();
        learner.learn(&rollout, rewards);
        timings.learn_s += started.elapsed().as_secs_f64();
        timings.minibatches += config.epochs * rollout.pairs.len().div_ceil(config.minibatch);
        done = (done + per_update).min(episodes_per_task);
        train_curve.push((done, rollout.mean_task_return()));
        // Every update adds episodes, so a test is never taken twice at one count.
        if done >= next_test || update + 1 == updates {
            // Measured only here: a pass over the whole rollout costs several minibatch steps.
            shifts.push(learner.policy_shift(&rollout));
            let started = Instant::now();
            final_tests = env_configs
                .iter()
                .map(|c| test_episode(&learner.agent, c))
                .collect();
            for (curve, test) in test_curves.iter_mut().zip(&final_tests) {
                curve.push((done, test.episode_return()));
            }
            timings.test_s += started.elapsed().as_secs_f64();
            while next_test <= done {
                next_test += config.test_every;
            }
        }
        on_update(done, &learner.agent, &test_curves);
    }
    if final_tests.is_empty() {
        // Interrupted before the first test.
        final_tests = env_configs
            .iter()
            .map(|c| test_episode(&learner.agent, c))
            .collect();
    }
    Ok(SharedPpoRun {
        agent: learner.agent,
        train_curve,
        test_curves,
        final_tests,
        episodes_per_task: done,
        timings,
        mean_policy_shift: shifts.iter().sum::<f64>() / shifts.len().max(1) as f64,
    })
}

/// One rollout of `envs` whole episodes, sample-major (`[t * envs + e]`).
pub struct Rollout {
    envs: usize,
    /// Normalised observations, as the nets saw them.
    observations: Vec<Vec<f32>>,
    log_probs: Vec<f32>,
    values: Vec<f64>,
    /// `V(s_40)` per env, for the time-limit bootstrap.
    bootstrap: Vec<f64>,
    /// Raw (observation, sampled action) pairs.
    pub pairs: Vec<Pair>,
    /// The task reward of every sample.
    pub task_rewards: Vec<f64>,
    /// The observation each env ended in (after step 40).
    pub final_observations: Vec<[f32; OBS_DIM]>,
}

impl Rollout {
    /// The mean over the episodes of their task return.
    pub fn mean_task_return(&self) -> f64 {
        self.task_rewards.iter().sum::<f64>() / self.envs as f64
    }

    /// The observation after each sample (sample-major like the rest).
    pub fn next_observation(&self, i: usize) -> &[f32; OBS_DIM] {
        match self.pairs.get(i + self.envs) {
            Some((o, _)) => o,
            None => &self.final_observations[i % self.envs],
        }
    }
}

/// PPO one update at a time, so a caller (GAIL) can step several learners in lock-step and
/// put its own rewards between the rollout and the optimisation.
pub struct PpoLearner {
    pub agent: PpoAgent,
    config: PpoConfig,
    /// Adam's moments, kept between updates; the weights themselves live in `agent.nets`.
    optimizer: Adam,
    /// Buffers of the hand-written passes, reused so an update allocates little.
    scratch: Scratch,
    gradients: Weights,
    rng: NoiseSource,
    envs: Vec<ReachEnv>,
    /// Statistics of the discounted return, for reward scaling.
    return_stats: RunningNormalizer,
    update: usize,
    total_updates: usize,
    /// Whether rollouts update the observation statistics (see [`PpoLearner::freeze_normalizer`]).
    normalizer_frozen: bool,
}

impl PpoLearner {
    /// A learner on one task that starts from `agent` (fresh, or a trained one to fine-tune)
    /// and anneals its learning rate to zero over `total_updates`.
    pub fn new(
        config: &PpoConfig,
        env_config: &EnvConfig,
        seed: u64,
        agent: PpoAgent,
        total_updates: usize,
    ) -> Self {
        Self::new_shared(
            config,
            std::slice::from_ref(env_config),
            seed,
            agent,
            total_updates,
        )
    }

    /// [`PpoLearner::new`] with envs that take the tasks of `env_configs` in turn (env `i`
    /// runs task `i mod n`): one target-conditioned policy for all of them. The observation
    /// holds the tip→target vector and the joint error to the target's pose, so one controller
    /// serves every target and each update learns from all of them.
    pub fn new_shared(
        config: &PpoConfig,
        env_configs: &[EnvConfig],
        seed: u64,
        agent: PpoAgent,
        total_updates: usize,
    ) -> Self {
        PpoLearner {
            agent,
            config: config.clone(),
            // Trick: Adam ε = 1e-5 instead of 1e-8, and per-tensor gradient clipping.
            optimizer: Adam::new(1e-5, config.max_grad_norm),
            scratch: Scratch::default(),
            gradients: Weights::zeros(),
            rng: NoiseSource::new(seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0xA5),
            envs: shared_envs(config, env_configs, seed),
            return_stats: RunningNormalizer::new(vec![1e-8]),
            update: 0,
            total_updates: total_updates.max(1),
            normalizer_frozen: false,
        }
    }

    /// Trick (fine-tuning): keep the starting agent's observation statistics. The policy's
    /// weights mean something only with the statistics they were trained with; updating them
    /// with a new run's states moves every input, and a policy that lands within a millimetre
    /// stops doing so before a single gradient step.
    pub fn freeze_normalizer(mut self) -> Self {
        self.normalizer_frozen = true;
        self
    }

    /// Rolls out one episode per env with the current policy (all envs step together so each
    /// policy call is one batched forward).
    pub fn collect(&mut self) -> Rollout {
        let envs = self.config.envs;
        let n_samples = envs * EPISODE_STEPS;
        let agent = &mut self.agent;
        // The forward passes run on the nets' weights by hand (`ppo_pass`): at 16 rows a
        // tensor call costs more in bookkeeping than in arithmetic.
        let weights = Weights::of(&agent.nets);
        let log_std = weights.log_std.clone();
        let std: Vec<f64> = log_std.iter().map(|l| (*l as f64).exp()).collect();
        let mut raw_obs: Vec<[f32; OBS_DIM]> = self.envs.iter_mut().map(ReachEnv::reset).collect();
        let mut rollout = Rollout {
            envs,
            observations: Vec::with_capacity(n_samples),
            log_probs: Vec::with_capacity(n_samples),
            values: Vec::with_capacity(n_samples),
            bootstrap: Vec::new(),
            pairs: Vec::with_capacity(n_samples),
            task_rewards: Vec::with_capacity(n_samples),
            final_observations: Vec::new(),
        };
        for _t in 0..EPISODE_STEPS {
            if !self.normalizer_frozen {
                agent.normalizer.update(&raw_obs);
            }
            let normed: Vec<Vec<f32>> = raw_obs
                .iter()
                .map(|o| agent.normalizer.normalize(o))
                .collect();
            let (mean, values) =
                ppo_pass::policy_and_value(&weights, &normed.concat(), &mut self.scratch);
            for (e, normed) in normed.into_iter().enumerate() {
                let mut a = [0f32; ACT_DIM];
                let mut noise = [0f64; ACT_DIM];
                for j in 0..ACT_DIM {
                    noise[j] = self.rng.gaussian();
                    a[j] = (mean[e * ACT_DIM + j] as f64 + std[j] * noise[j]) as f32;
                }
                let logp = gaussian_log_prob_of_noise(&noise, &log_std);
                // Trick: the env clips the action; the log-prob is of the unclipped sample.
                let action: [f64; ACT_DIM] = std::array::from_fn(|j| a[j] as f64);
                let step = self.envs[e].step(&action);
                rollout.pairs.push((raw_obs[e], a));
                rollout.observations.push(normed);
                rollout.log_probs.push(logp as f32);
                rollout.task_rewards.push(step.reward);
                rollout.values.push(values[e] as f64);
                raw_obs[e] = step.observation;
            }
        }
        // Every episode was truncated at 40 steps: bootstrap from the value of its last state.
        let last: Vec<Vec<f32>> = raw_obs
            .iter()
            .map(|o| agent.normalizer.normalize(o))
            .collect();
        rollout.final_observations = raw_obs;
        let (_, values) = ppo_pass::policy_and_value(&weights, &last.concat(), &mut self.scratch);
        rollout.bootstrap = values.iter().map(|v| f64::from(*v)).collect();
        rollout
    }

    /// One PPO update on `rollout` with `rewards` (one per sample) as the learning signal.
    pub fn learn(&mut self, rollout: &Rollout, mut rewards: Vec<f64>) {
        let config = &self.config;
        let envs = rollout.envs;
        let n_samples = rollout.pairs.len();
        assert_eq!(rewards.len(), n_samples, "one reward per sample");
        // Trick: linear learning-rate annealing to zero over the run.
        let lr = config.learning_rate * (1.0 - self.update as f64 / self.total_updates as f64);
        self.update += 1;

        if config.normalize_rewards {
            let mut discounted = vec![0.0f64; envs];
            for t in 0..EPISODE_STEPS {
                for e in 0..envs {
                    discounted[e] = discounted[e] * config.gamma + rewards[t * envs + e];
                }
                let g: Vec<[f32; 1]> = discounted.iter().map(|g| [*g as f32]).collect();
                self.return_stats.update(&g);
            }
            let scale = 1.0 / self.return_stats.var[0].sqrt().max(1e-8);
            for r in &mut rewards {
                *r = (*r * scale).clamp(-10.0, 10.0);
            }
        }

        // ---- Advantages, eq. (4), per episode in plain Rust ----
        let mut adv_buf = vec![0.0f32; n_samples];
        let mut ret_buf = vec![0.0f32; n_samples];
        for e in 0..envs {
            let idx: Vec<usize> = (0..EPISODE_STEPS).map(|t| t * envs + e).collect();
            let r: Vec<f64> = idx.iter().map(|&i| rewards[i]).collect();
            let v: Vec<f64> = idx.iter().map(|&i| rollout.values[i]).collect();
            let a = advantages(
                &r,
                &v,
                rollout.bootstrap[e],
                config.gamma,
                config.gae_lambda,
            );
            for (k, &i) in idx.iter().enumerate() {
                adv_buf[i] = a[k] as f32;
                ret_buf[i] = (a[k] + v[k]) as f32;
            }
        }

        // ---- Optimise the combined loss over minibatches ----
        // The minibatch step is written out by hand in `ppo_pass` (forward, the gradient of
        // loss (1), per-tensor clipping, Adam), tested there against burn's autodiff of the
        // tensor loss built from the functions above.
        let loss = config.loss_weights();
        let mut weights = Weights::of(&self.agent.nets);
        let mut order: Vec<usize> = (0..n_samples).collect();
        let (mut obs, mut acts) = (Vec::new(), Vec::new());
        for _epoch in 0..config.epochs {
            shuffle(&mut order, &mut self.rng);
            for chunk in order.chunks(config.minibatch) {
                obs.clear();
                acts.clear();
                for &i in chunk {
                    obs.extend_from_slice(&rollout.observations[i]);
                    acts.extend_from_slice(&rollout.pairs[i].1);
                }
                let old_log_probs: Vec<f32> = chunk.iter().map(|&i| rollout.log_probs[i]).collect();
                let mut advantages: Vec<f32> = chunk.iter().map(|&i| adv_buf[i]).collect();
                // Trick: advantages normalised per minibatch.
                normalize_in_place(&mut advantages);
                let targets: Vec<f32> = chunk.iter().map(|&i| ret_buf[i]).collect();
                let batch = Minibatch {
                    observations: &obs,
                    actions: &acts,
                    old_log_probs: &old_log_probs,
                    advantages: &advantages,
                    targets: &targets,
                };
                ppo_pass::loss_and_gradient(
                    &weights,
                    &batch,
                    loss,
                    &mut self.scratch,
                    &mut self.gradients,
                );
                self.optimizer.step(lr, &mut weights, &mut self.gradients);
            }
        }
        weights.write_to(&mut self.agent.nets);
    }

    /// How far the agent's policy now is from the one that collected `rollout`: the mean over
    /// its samples of `(ρ − 1) − ln ρ`, ρ the ratio of the two policies' probabilities of the
    /// sampled action (an unbiased, never negative estimate of KL(old ‖ new), as CleanRL's
    /// `approx_kl`). The observations are taken as the rollout normalised them.
    pub fn policy_shift(&mut self, rollout: &Rollout) -> f64 {
        let weights = Weights::of(&self.agent.nets);
        let observations = rollout.observations.concat();
        let (means, _) = ppo_pass::policy_and_value(&weights, &observations, &mut self.scratch);
        let sigma: [f64; ACT_DIM] = std::array::from_fn(|j| f64::from(weights.log_std[j]).exp());
        let mut sum = 0.0;
        for (i, (_, action)) in rollout.pairs.iter().enumerate() {
            let z: [f64; ACT_DIM] = std::array::from_fn(|j| {
                (f64::from(action[j]) - f64::from(means[i * ACT_DIM + j])) / sigma[j]
            });
            let log_ratio =
                gaussian_log_prob_of_noise(&z, &weights.log_std) - f64::from(rollout.log_probs[i]);
            sum += log_ratio.exp_m1() - log_ratio;
        }
        sum / rollout.pairs.len().max(1) as f64
    }
}

/// `config.envs` environments, env `i` on task `i mod n`, seeded `seed·1000 + i`.
fn shared_envs(config: &PpoConfig, env_configs: &[EnvConfig], seed: u64) -> Vec<ReachEnv> {
    assert!(!env_configs.is_empty(), "at least one task");
    (0..config.envs)
        .map(|i| {
            let task = EnvConfig {
                perturbation: config.perturbation,
                ..env_configs[i % env_configs.len()].clone()
            };
            ReachEnv::new(task, seed.wrapping_mul(1000).wrapping_add(i as u64))
        })
        .collect()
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

    /// Episodes of each play-set task in the short shared run.
    const SHORT_SHARED_EPISODES: usize = 400;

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
    fn the_rollout_log_prob_is_the_tensor_one() {
        let d = default_device();
        let mean = [0.3f32, -0.2, 0.05, 0.9];
        let log_std = [-0.5f32, 0.0, -1.5, 0.4];
        let z = [0.7f64, -1.3, 2.1, 0.0];
        let action: Vec<f32> = (0..4)
            .map(|j| (mean[j] as f64 + (log_std[j] as f64).exp() * z[j]) as f32)
            .collect();
        let tensor = gaussian_log_prob(
            matrix(&[mean], 4, &d),
            vector(&log_std, &d),
            matrix(&[[action[0], action[1], action[2], action[3]]], 4, &d),
        );
        close(
            to_vec(tensor)[0],
            gaussian_log_prob_of_noise(&z, &log_std),
            1e-4,
        );
    }

    #[test]
    fn a_short_seeded_run_raises_the_test_return_clearly() {
        let config = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            twin::board::TargetId::new(7).unwrap(),
        );
        let run = |episodes, seed| {
            train(
                &PpoConfig::default(),
                &config,
                episodes,
                seed,
                &Interrupt::new(),
                |_, _, _| {},
            )
            .unwrap()
            .test_curve
        };
        // Per-task PPO at this budget is seed-dependent (some seeds find the bonus,
        // others park off it), so the rise is judged over three seeds against each seed's
        // untrained agent, which stands still at home for about -1550 on T7.
        let rises: Vec<f64> = (0..3)
            .map(|seed| {
                let untrained = PpoAgent::new(seed, PpoConfig::default().initial_log_std);
                let start = test_return(&untrained, &config);
                run(480, seed).last().unwrap().1 - start
            })
            .collect();
        let mean = rises.iter().sum::<f64>() / rises.len() as f64;
        assert!(
            mean > 800.0 && rises.iter().all(|r| *r > 300.0),
            "rises {rises:?}"
        );
        // Deterministic from the seed.
        assert_eq!(run(32, 0), run(32, 0));
    }

    #[test]
    fn a_short_shared_run_reaches_every_outer_ring_target() {
        // The play set's targets (15 cm out) are where one policy per task mostly parks
        // millimetres off at 1500 episodes; one policy learning all four reaches each of them
        // with a fraction of that budget.
        let model = twin::true_model::default_true_model();
        let tasks: Vec<EnvConfig> = twin::board::TaskSet::Play
            .targets()
            .into_iter()
            .map(|t| EnvConfig::nominal(model.clone(), t))
            .collect();
        let config = PpoConfig::shared(tasks.len());
        let run = train_shared(
            &config,
            &tasks,
            SHORT_SHARED_EPISODES,
            0,
            &Interrupt::new(),
            |_, _, _| {},
        )
        .unwrap();
        assert_eq!(run.episodes_per_task, SHORT_SHARED_EPISODES);
        for (task, test) in tasks.iter().zip(&run.final_tests) {
            assert!(
                test.final_distance <= 3e-3,
                "{}: ends {:.2} mm off, test curve {:?}",
                task.target,
                test.final_distance * 1e3,
                run.test_curves
            );
        }
    }

    #[test]
    fn a_shared_update_takes_thirty_steps_whatever_the_task_count() {
        for tasks in [1, 4, 8, 12] {
            let config = PpoConfig::shared(tasks);
            let samples = config.envs * EPISODE_STEPS;
            let steps = config.epochs * samples.div_ceil(config.minibatch);
            assert_eq!(steps, 30, "{tasks} tasks: minibatch {}", config.minibatch);
        }
        assert_eq!(PpoConfig::shared(12).minibatch, 320);
    }

    #[test]
    fn the_policy_shift_is_zero_before_an_update_and_the_kl_of_a_known_change() {
        let env = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            twin::board::TargetId::new(3).unwrap(),
        );
        // 64 episodes, 2560 samples: the estimate's own spread is then 5 % of this KL.
        let config = PpoConfig {
            envs: 64,
            ..PpoConfig::default()
        };
        let mut learner = PpoLearner::new(&config, &env, 5, PpoAgent::new(5, -0.5), 10);
        let rollout = learner.collect();
        let unchanged = learner.policy_shift(&rollout);
        assert!(
            unchanged.abs() < 1e-9,
            "the collecting policy itself: {unchanged}"
        );
        // Widen every action dimension's σ by e^0.1, means unchanged: KL(old ‖ new) is
        // Σ_j [0.1 + e^-0.2 / 2 − 1/2] exactly, which the estimate's mean is.
        let mut weights = Weights::of(&learner.agent.nets);
        for l in &mut weights.log_std {
            *l += 0.1;
        }
        weights.write_to(&mut learner.agent.nets);
        let shift = learner.policy_shift(&rollout);
        let kl = ACT_DIM as f64 * (0.1 + (-0.2f64).exp() / 2.0 - 0.5);
        assert!(
            (shift - kl).abs() < 0.15 * kl,
            "estimate {shift} against KL {kl}"
        );
    }

    #[test]
    fn a_shared_run_refuses_envs_that_favour_a_task() {
        let tasks: Vec<EnvConfig> = (0..3)
            .map(|i| {
                EnvConfig::nominal(
                    twin::true_model::default_true_model(),
                    twin::board::TargetId::new(i).unwrap(),
                )
            })
            .collect();
        let ppo = PpoConfig {
            envs: 16,
            ..PpoConfig::default()
        };
        let Err(TrainError::Input(message)) =
            train_shared(&ppo, &tasks, 10, 0, &Interrupt::new(), |_, _, _| {})
        else {
            panic!("16 envs over 3 tasks accepted");
        };
        assert!(
            message.contains("envs = 16") && message.contains("3 tasks"),
            "{message}"
        );
    }

    #[test]
    fn a_learner_learns_from_the_rewards_it_is_given() {
        // Rewards that pay for turning the handle, which the task reward cannot see (GAIL
        // passes the discriminator's the same way): PPO learns to turn it.
        let config = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            twin::board::TargetId::new(0).unwrap(),
        );
        let mean_roll = |pay_for_roll: bool| {
            let ppo = PpoConfig::default();
            let agent = PpoAgent::new(4, ppo.initial_log_std);
            let mut learner = PpoLearner::new(&ppo, &config, 4, agent, 20);
            for _ in 0..20 {
                let rollout = learner.collect();
                let rewards = if pay_for_roll {
                    rollout
                        .pairs
                        .iter()
                        .map(|(_, a)| a[3].clamp(-1.0, 1.0) as f64)
                        .collect()
                } else {
                    rollout.task_rewards.clone()
                };
                learner.learn(&rollout, rewards);
            }
            let episode = evaluate(&config, |o, _| learner.agent.mean_action(o));
            episode.actions.iter().map(|a| a[3]).sum::<f64>() / episode.actions.len() as f64
        };
        let (paid, blind) = (mean_roll(true), mean_roll(false));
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
