//! GAIL's discriminator (paper §III-F, Fig. 4, eq. 5). `D_w(s, a)` is the probability that the
//! pair comes from the demonstrations (learning.md).
//!
//! Eq. (5) as printed, `E_generator[log D] + E_demos[log(1 − D)]`, is Ho & Ermon's objective
//! for a D that means "from the generator", and it is *ascended*; minimised as written with our
//! D it is unbounded below (it drives D → 0 everywhere and the loss to −∞, which a test here
//! once showed). With D = P(demonstration) the same objective, labels swapped, is the binary
//! cross-entropy we minimise: `L^D = −E_demos[log D] − E_generator[log(1 − D)]`: D → 1 on
//! demonstrations and → 0 on the generator. Logs are taken from the logits
//! (`log D = log σ(z)`, `log(1 − D) = log σ(−z)`) so a confident discriminator never
//! produces `log 0`.
//!
//! What "action" the discriminator sees: the motion the joints actually made over the control
//! period, `(q_{t+1} − q_t)/Δt` in action units, not the commanded (sampled) velocity. The
//! station scores trainees from measured positions (a trainee's hand has no commanded
//! velocity), recordings and twin episodes then give the same kind of pair, and a discriminator
//! cannot tell the generator apart by its exploration noise alone (which would rate every
//! noise-free trajectory, uncorrected PPO included, as a demonstration). It is still a function
//! of the sampled action, through the dynamics, so it is a valid GAIL reward `r(s_t, s_{t+1})`.
//!
//! Reward form for the generator: the discriminator's logit,
//! `r = log D − log(1 − D)` ([`GailReward::Logit`], the default). On the twin the usual
//! `−log(1 − D)` ([`GailReward::NegLogOneMinusD`], kept as an option) flattens to 0 on
//! everything once D rejects the generator, and the generators drifted off the targets (T1:
//! return 24 000 → −110 in 150 rounds, D of its test trajectory 0.02); the logit keeps telling
//! "less fake" from "more fake" at any D.
//!
//! The loop ([`train_gail`]) trains one generator per task against one discriminator shared by
//! all tasks (the station scores any task with it; the observation carries the target). Each
//! round, every generator rolls out a PPO batch; the discriminator takes a few minibatch steps
//! on those rollouts (and on PPO's uncorrected rollouts, see below) against the
//! demonstrations; then each generator takes one PPO update on the reward of its own samples.
//! The generators are the PPO actor network; the pipeline ([`crate::imitation`]) starts them
//! from behaviour cloning and keeps their observation statistics fixed (each a named trick).

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::{log_sigmoid, sigmoid};
use twin::noise::NoiseSource;

use burn::optim::ModuleOptimizer;
use serde::{Deserialize, Serialize};

use twin::board::{CONTROL_PERIOD, TargetId};
use twin::joints::JointVector;

use crate::env::{
    ACT_DIM, EnvConfig, Episode, OBS_DIM, Pair, evaluate, observation_min_std, observe,
    velocity_to_action,
};
use crate::nets::{DiscriminatorNet, matrix, to_vec, training_device};
use crate::normalizer::RunningNormalizer;
use crate::ppo::{PpoAgent, PpoConfig, PpoLearner};
use crate::{Interrupt, TrainError};

/// Eq. (5) for D = P(demonstration), from logits: `−mean(log D(demos)) − mean(log(1 − D(generator)))`.
pub fn discriminator_loss(generator_logits: Tensor<1>, demo_logits: Tensor<1>) -> Tensor<1> {
    (log_sigmoid(demo_logits).mean() + log_sigmoid(generator_logits.neg()).mean()).neg()
}

/// The discriminator's pairs for a sequence of measured joint positions at the control period:
/// `(observation at t, realised motion from t to t + 1)` for every step that has a successor.
pub fn transitions_of(positions: &[JointVector], target: TargetId) -> Vec<Pair> {
    (0..positions.len().saturating_sub(1))
        .map(|t| {
            let q = &positions[t];
            let o = observe(q, &positions[t.saturating_sub(1)], target, t);
            let u: JointVector =
                std::array::from_fn(|j| (positions[t + 1][j] - q[j]) / CONTROL_PERIOD);
            (o, velocity_to_action(&u).map(|x| x as f32))
        })
        .collect()
}

/// [`transitions_of`] for episodes.
pub fn transitions(episodes: &[&Episode]) -> Vec<Pair> {
    episodes
        .iter()
        .flat_map(|e| transitions_of(&e.positions, e.target))
        .collect()
}

/// A rollout's pairs as the discriminator sees them (the realised motion, from the next
/// observation's joint rates).
pub fn rollout_transitions(rollout: &crate::ppo::Rollout) -> Vec<Pair> {
    (0..rollout.pairs.len())
        .map(|i| {
            let next = rollout.next_observation(i);
            let u: JointVector = std::array::from_fn(|j| next[4 + j] as f64);
            (rollout.pairs[i].0, velocity_to_action(&u).map(|x| x as f32))
        })
        .collect()
}

/// The discriminator with the observation statistics its inputs are normalised by.
#[derive(Clone, Debug)]
pub struct Discriminator {
    pub net: DiscriminatorNet,
    pub normalizer: RunningNormalizer,
}

impl Discriminator {
    pub fn new(seed: u64, normalizer: RunningNormalizer) -> Self {
        let mut rng = NoiseSource::new(seed ^ 0xD15C);
        Discriminator {
            net: DiscriminatorNet::new(OBS_DIM + ACT_DIM, &mut rng, &training_device()),
            normalizer,
        }
    }

    pub(crate) fn inputs(&self, pairs: &[Pair]) -> Vec<Vec<f32>> {
        pairs
            .iter()
            .map(|(o, a)| {
                let mut x = self.normalizer.normalize(o);
                x.extend(a.iter().map(|v| v.clamp(-1.0, 1.0)));
                x
            })
            .collect()
    }

    /// `D_w(s, a)` for each pair.
    pub fn scores(&self, pairs: &[Pair]) -> Vec<f64> {
        if pairs.is_empty() {
            return Vec::new();
        }
        let net = self.net.valid();
        let device = net.out.weight.val().device();
        let x = matrix(&self.inputs(pairs), OBS_DIM + ACT_DIM, &device);
        to_vec(sigmoid(net.logits(x)))
            .into_iter()
            .map(f64::from)
            .collect()
    }

    /// `D_w(τ)`: the mean of D over a trajectory's pairs (the live score's first term, eq. 6).
    pub fn trajectory_score(&self, pairs: &[Pair]) -> f64 {
        let s = self.scores(pairs);
        s.iter().sum::<f64>() / s.len().max(1) as f64
    }

    /// A discriminator whose inputs are normalised by the demonstrations' observation
    /// statistics (fixed, so a score means the same thing during and after training).
    pub fn for_demonstrations(seed: u64, demos: &[Pair]) -> Self {
        let mut normalizer = RunningNormalizer::new(observation_min_std());
        normalizer.update(&demos.iter().map(|p| p.0).collect::<Vec<_>>());
        Self::new(seed, normalizer)
    }

    /// `steps` minibatch steps of eq. (5) with a fresh optimiser.
    pub fn train(
        &mut self,
        generator: &[Pair],
        demos: &[Pair],
        steps: usize,
        batch: usize,
        lr: f64,
        seed: u64,
    ) {
        let mut optimizer = AdamConfig::new().init();
        let mut rng = NoiseSource::new(seed ^ 0x6A11);
        self.train_steps(&mut optimizer, &mut rng, generator, demos, steps, batch, lr);
    }

    /// `steps` minibatch steps of eq. (5), continuing `optimizer`'s moments; returns the mean
    /// loss.
    #[allow(clippy::too_many_arguments)]
    pub fn train_steps(
        &mut self,
        optimizer: &mut ModuleOptimizer,
        rng: &mut NoiseSource,
        generator: &[Pair],
        demos: &[Pair],
        steps: usize,
        batch: usize,
        lr: f64,
    ) -> f64 {
        let device = training_device();
        let pick = |pairs: &[Pair], rng: &mut NoiseSource| -> Vec<Pair> {
            (0..batch)
                .map(|_| pairs[(rng.next_u64() % pairs.len() as u64) as usize])
                .collect()
        };
        let mut total = 0.0;
        for _ in 0..steps {
            let gb = matrix(
                &self.inputs(&pick(generator, rng)),
                OBS_DIM + ACT_DIM,
                &device,
            );
            let eb = matrix(&self.inputs(&pick(demos, rng)), OBS_DIM + ACT_DIM, &device);
            let loss = discriminator_loss(self.net.logits(gb), self.net.logits(eb));
            total += to_vec(loss.clone())[0] as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &self.net);
            self.net = optimizer.step(lr, self.net.clone(), grads);
        }
        total / steps.max(1) as f64
    }
}

/// GAIL's hyper-parameters (the paper fixes only the discriminator's shape).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GailConfig {
    /// Generator updates (one PPO update per task per round).
    pub rounds: usize,
    /// Discriminator minibatch steps per round, per task (the discriminator is shared, and
    /// with a fixed number of steps for twelve tasks it stays too weak to notice a generator
    /// drifting off its target: T0 returned −450 while D still rated it 0.63).
    pub discriminator_steps_per_task: usize,
    pub discriminator_batch: usize,
    pub discriminator_lr: f64,
    /// The generators' PPO; fine-tuning a trained actor wants a smaller step than PPO's own.
    pub ppo: PpoConfig,
    /// Test every generator (mean action, nominal dynamics) every this many rounds.
    pub test_every: usize,
    /// The generators' exploration log-std at the start of GAIL (all joints). PPO leaves the
    /// roll's spread wide (the task reward never narrows it), and a generator whose handle
    /// jitters is told apart at once: D → 0 on everything it does and the reward carries no
    /// signal. Starting as steady as a hand fixes that.
    pub generator_log_std: f32,
    pub reward: GailReward,
    /// Extra discriminator steps before the generators' first update. An untrained D gives
    /// rewards that are pure noise, and PPO (advantages normalised per minibatch) takes a
    /// full-size step on noise as readily as on signal: without this the first rounds undo
    /// much of the starting policy.
    pub discriminator_warmup_steps: usize,
}

/// The reward the generators learn from, per pair, from D = P(demonstration).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum GailReward {
    /// `−log(1 − D)`: positive, the usual GAIL form.
    NegLogOneMinusD,
    /// `log D − log(1 − D)`, the discriminator's logit: does not flatten to 0 when D is small.
    Logit,
}

impl GailReward {
    /// The generator's reward for a discriminator output `d = D(s, s')`.
    pub fn of(self, d: f64) -> f64 {
        match self {
            GailReward::NegLogOneMinusD => -(1.0 - d).max(1e-12).ln(),
            GailReward::Logit => {
                let d = d.clamp(1e-12, 1.0 - 1e-12);
                d.ln() - (1.0 - d).ln()
            }
        }
    }
}

impl Default for GailConfig {
    fn default() -> Self {
        GailConfig {
            rounds: 150,
            discriminator_steps_per_task: 4,
            discriminator_batch: 256,
            discriminator_lr: 3e-4,
            ppo: PpoConfig {
                learning_rate: 3e-4,
                ..PpoConfig::default()
            },
            test_every: 10,
            generator_log_std: -2.0,
            reward: GailReward::Logit,
            discriminator_warmup_steps: 200,
        }
    }
}

/// One test of a generator: its task return and the discriminator's score of it, both on the
/// nominal dynamics with the mean action.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct GailPoint {
    /// Generator episodes so far (for this task).
    pub episodes: usize,
    pub task_return: f64,
    /// `D_w` of the test trajectory under the discriminator of that moment.
    pub d_score: f64,
}

/// What [`train_gail`] produced.
pub struct GailRun {
    pub discriminator: Discriminator,
    /// One generator per task, in the order given.
    pub generators: Vec<PpoAgent>,
    /// Per task, the test points (the first is the starting actor, before any round).
    pub curves: Vec<Vec<GailPoint>>,
    /// Mean discriminator loss per round.
    pub discriminator_loss: Vec<f64>,
    pub rounds: usize,
}

fn test_point(agent: &PpoAgent, env: &EnvConfig, d: &Discriminator, episodes: usize) -> GailPoint {
    let episode = evaluate(env, |o, _| agent.mean_action(o));
    GailPoint {
        episodes,
        task_return: episode.episode_return(),
        d_score: d.trajectory_score(&transitions(&[&episode])),
    }
}

/// Runs `threads` workers over `items` (each `&mut`, in place).
fn for_each_parallel<T: Send>(items: &mut [T], threads: usize, f: impl Fn(&mut T) + Sync) {
    let chunk = items.len().div_ceil(threads.max(1)).max(1);
    std::thread::scope(|scope| {
        for part in items.chunks_mut(chunk) {
            let f = &f;
            scope.spawn(move || part.iter_mut().for_each(f));
        }
    });
}

/// Trains one generator per `(task, starting actor)` against one discriminator on `demos`
/// (all tasks' demonstration pairs), with `reference_negatives` (may be empty) always among
/// the discriminator's non-demonstrations. `initial` continues from a trained discriminator
/// (with `discriminator_steps_per_task = 0` it stays fixed and only the generators learn).
/// `on_round(round, discriminator_loss)` after every round; `interrupt` stops it between
/// rounds with everything learnt so far.
pub fn train_gail(
    config: &GailConfig,
    tasks: &[(EnvConfig, PpoAgent)],
    demos: &[Pair],
    reference_negatives: &[Pair],
    initial: Option<Discriminator>,
    seed: u64,
    threads: usize,
    interrupt: &Interrupt,
    mut on_round: impl FnMut(usize, f64),
) -> Result<GailRun, TrainError> {
    if tasks.is_empty() || demos.is_empty() {
        return Err(TrainError::Input(
            "GAIL needs tasks and demonstrations".into(),
        ));
    }
    if config.rounds == 0 || config.discriminator_batch == 0 {
        return Err(TrainError::Input(
            "GAIL rounds and discriminator batch must be at least 1".into(),
        ));
    }
    let mut discriminator =
        initial.unwrap_or_else(|| Discriminator::for_demonstrations(seed, demos));
    let mut d_optimizer = AdamConfig::new().init();
    let mut rng = NoiseSource::new(seed ^ 0x6A11_0000);
    struct Slot {
        env: EnvConfig,
        learner: PpoLearner,
        rollout: Option<crate::ppo::Rollout>,
        transitions: Vec<Pair>,
        rewards: Vec<f64>,
    }
    let mut slots: Vec<Slot> = tasks
        .iter()
        .enumerate()
        .map(|(i, (env, start))| Slot {
            env: env.clone(),
            learner: PpoLearner::new(
                &config.ppo,
                env,
                seed.wrapping_add(1 + i as u64),
                start.with_log_std(config.generator_log_std),
                config.rounds,
            )
            .freeze_normalizer(),
            rollout: None,
            transitions: Vec::new(),
            rewards: Vec::new(),
        })
        .collect();
    let mut curves: Vec<Vec<GailPoint>> = slots
        .iter()
        .map(|s| vec![test_point(&s.learner.agent, &s.env, &discriminator, 0)])
        .collect();
    let mut losses = Vec::new();
    let mut rounds = 0;
    for round in 0..config.rounds {
        if interrupt.is_set() {
            break;
        }
        for_each_parallel(&mut slots, threads, |s| {
            s.rollout = Some(s.learner.collect());
        });
        for s in &mut slots {
            s.transitions = rollout_transitions(s.rollout.as_ref().expect("collected"));
        }
        let mut generated: Vec<Pair> = slots
            .iter()
            .flat_map(|s| s.transitions.iter().copied())
            .collect();
        // Trick (reference negatives): the generators start from behaviour cloning and never
        // show the discriminator the reward-blind handle motion the correction removes, so
        // PPO's own uncorrected rollouts (and an idle hand, see the pipeline) stay among its
        // negatives, as many as one round of generator samples. (The paper's generator starts
        // as the PPO actor, so its discriminator saw PPO's rollouts too.)
        if !reference_negatives.is_empty() {
            let n = generated.len();
            generated.extend((0..n).map(|_| {
                reference_negatives[(rng.next_u64() % reference_negatives.len() as u64) as usize]
            }));
        }
        let loss = discriminator.train_steps(
            &mut d_optimizer,
            &mut rng,
            &generated,
            demos,
            config.discriminator_steps_per_task * slots.len()
                + if round == 0 {
                    config.discriminator_warmup_steps
                } else {
                    0
                },
            config.discriminator_batch,
            config.discriminator_lr,
        );
        losses.push(loss);
        // The reward each generator learns from: r = −log(1 − D(s, a)) under the updated D.
        for s in &mut slots {
            s.rewards = discriminator
                .scores(&s.transitions)
                .into_iter()
                .map(|d| config.reward.of(d))
                .collect();
        }
        for_each_parallel(&mut slots, threads, |s| {
            let rollout = s.rollout.take().expect("collected");
            s.learner.learn(&rollout, std::mem::take(&mut s.rewards));
        });
        rounds = round + 1;
        if rounds % config.test_every.max(1) == 0 || rounds == config.rounds {
            for (s, curve) in slots.iter().zip(&mut curves) {
                let episodes = rounds * config.ppo.envs;
                curve.push(test_point(
                    &s.learner.agent,
                    &s.env,
                    &discriminator,
                    episodes,
                ));
            }
        }
        on_round(rounds, loss);
    }
    Ok(GailRun {
        discriminator,
        generators: slots.into_iter().map(|s| s.learner.agent).collect(),
        curves,
        discriminator_loss: losses,
        rounds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::experts::demonstrations;
    use crate::nets::{default_device, vector};

    #[test]
    fn discriminator_loss_of_eq_5_by_hand() {
        let d = default_device();
        // Generator logits (0, ln 3): D = 1/2, 3/4, so 1 − D = 1/2, 1/4. Demo logit ln(1/3):
        // D = 1/4. L = −ln ¼ − (ln ½ + ln ¼)/2.
        let l = discriminator_loss(
            vector(&[0.0, 3f32.ln()], &d),
            vector(&[(1.0f32 / 3.0).ln()], &d),
        );
        let expected = -(0.25f64.ln()) - (0.5f64.ln() + 0.25f64.ln()) / 2.0;
        assert!((to_vec(l)[0] as f64 - expected).abs() < 1e-5);
        assert!((GailReward::NegLogOneMinusD.of(0.75) - 4f64.ln()).abs() < 1e-12);
    }

    #[test]
    fn the_discriminator_learns_to_tell_demonstrations_from_a_roll_blind_controller() {
        let config = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            TargetId::new(1).unwrap(),
        );
        let demos = demonstrations(&config);
        let demo_eps: Vec<&Episode> = demos.iter().map(|d| &d.episode).collect();
        // A controller that reaches but spins the handle, as reward-blind PPO may.
        let other: Vec<Episode> = (0..5)
            .map(|k| {
                evaluate(&config, |_, t| {
                    [0.9, -0.9, 0.3, ((t + k) as f64 * 0.5).sin()]
                })
            })
            .collect();
        let other_eps: Vec<&Episode> = other.iter().collect();
        let (e, g) = (transitions(&demo_eps), transitions(&other_eps));
        let mut normalizer = RunningNormalizer::new(observation_min_std());
        normalizer.update(&e.iter().map(|p| p.0).collect::<Vec<_>>());
        let mut d = Discriminator::new(3, normalizer);
        d.train(&g, &e, 300, 64, 1e-3, 3);
        let (on_demos, on_other) = (d.trajectory_score(&e), d.trajectory_score(&g));
        assert!(
            on_demos > 0.8 && on_other < 0.2,
            "demos {on_demos}, other {on_other}"
        );
    }

    #[test]
    fn a_short_seeded_gail_run_raises_the_discriminator_score_of_the_generator() {
        let config = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            TargetId::new(1).unwrap(),
        );
        let demos = demonstrations(&config);
        let demo_eps: Vec<&Episode> = demos.iter().map(|d| &d.episode).collect();
        let demo_pairs = transitions(&demo_eps);
        // The start reaches like the experts but spins the handle (what reward-blind PPO
        // does): a clone of the demonstrations with the roll driven at a constant rate.
        let spinning: Vec<Episode> = demos
            .iter()
            .map(|d| {
                evaluate(&config, |_, t| {
                    let a = d.episode.actions[t];
                    [a[0], a[1], a[2], 0.4]
                })
            })
            .collect();
        let spinning_refs: Vec<&Episode> = spinning.iter().collect();
        let bc = crate::bc::BcConfig {
            epochs: 60,
            ..Default::default()
        };
        let start = crate::bc::clone_policy(&spinning_refs, &bc, 7);
        // The generator's half of GAIL: against a discriminator that has learnt to tell the
        // demonstrations from the start (and is then held fixed), PPO on its reward makes the
        // generator's trajectories score higher.
        let start_episodes: Vec<Episode> = (0..5)
            .map(|k| {
                crate::imitation::rollout(
                    &config,
                    &start,
                    crate::imitation::evaluation_condition(k),
                )
            })
            .collect();
        let start_refs: Vec<&Episode> = start_episodes.iter().collect();
        let mut judge = Discriminator::for_demonstrations(5, &demo_pairs);
        judge.train(&transitions(&start_refs), &demo_pairs, 150, 64, 1e-3, 5);
        let gail_config = GailConfig {
            rounds: 40,
            test_every: 10,
            discriminator_steps_per_task: 0,
            discriminator_warmup_steps: 0,
            ..GailConfig::default()
        };
        let run = train_gail(
            &gail_config,
            &[(config.clone(), start.clone())],
            &demo_pairs,
            &[],
            Some(judge.clone()),
            3,
            1,
            &Interrupt::new(),
            |_, _| {},
        )
        .unwrap();
        assert_eq!(run.rounds, 40);
        assert_eq!(run.curves[0].len(), 5, "the start and every 10 rounds");
        let d = &run.discriminator;
        let score = |agent: &PpoAgent| {
            let e = evaluate(&config, |o, _| agent.mean_action(o));
            d.trajectory_score(&transitions(&[&e]))
        };
        let (before, after) = (score(&start), score(&run.generators[0]));
        assert!(
            after > before + 0.1,
            "D before {before:.3}, after {after:.3}"
        );
    }
}
