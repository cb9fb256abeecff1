//! DDPG, the paper's off-policy baseline (§IV-B), with the same network sizes (one hidden
//! layer of 256 ReLU units for the actor and the critic), the same γ, Adam and learning rate
//! as PPO, and the same environment and test protocol.
//!
//! How often it learns, named because it decides whether DDPG learns at all here: four
//! gradient steps on minibatches of 64 (the DDPG paper's size) after every step of the 16
//! environments, one step per four transitions. One step per 64 transitions on minibatches of
//! 256 (this module's first setting, ≈ 900 steps in 1500 episodes) left the T0 test return
//! where it started (−1600); one per 16 rose it to −180, one per 4 to +3900.
//!
//! Deviation, named: the target networks are refreshed by a hard copy every
//! `target_every` gradient steps (as in DQN) instead of Polyak averaging; the 40-step task is
//! short enough that the difference does not show.
//!
//! The nets are burn modules (their initialisation and their tensor definition, which the
//! tests of [`crate::ddpg_pass`] hold the hand-written step to); every action and gradient
//! step of a run is taken by [`crate::ddpg_pass`] on their weights.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use burn::tensor::activation::tanh;
use serde::{Deserialize, Serialize};
use twin::board::EPISODE_STEPS;
use twin::noise::NoiseSource;

use crate::ddpg_pass::{self, ActorWeights, Batch, CriticWeights, Learner, StepLosses};
use crate::env::{
    ACT_DIM, EnvConfig, OBS_DIM, Perturbation, ReachEnv, evaluate, observation_min_std,
};
use crate::nets::{PolicyNet, ValueNet, matrix, to_vec, training_device, vector};
use crate::normalizer::RunningNormalizer;
use crate::{Curve, Interrupt, TrainError};

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DdpgConfig {
    pub gamma: f64,
    pub learning_rate: f64,
    pub envs: usize,
    pub batch: usize,
    /// Gradient steps after each step of all envs together (`envs` transitions).
    pub gradient_steps: usize,
    pub target_every: usize,
    /// Gaussian exploration noise on the actor's action.
    pub exploration_std: f64,
    /// Episodes of uniformly random actions before learning starts.
    pub warmup_episodes: usize,
    pub reward_scale: f64,
    pub test_every: usize,
    pub perturbation: Perturbation,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        DdpgConfig {
            gamma: 0.99,
            learning_rate: 1e-3,
            envs: 16,
            batch: 64,
            gradient_steps: 4,
            target_every: 50,
            exploration_std: 0.2,
            warmup_episodes: 32,
            reward_scale: 1e-3,
            test_every: 100,
            perturbation: Perturbation::TRAINING,
        }
    }
}

/// A deterministic actor: the policy net's mean through tanh.
#[derive(Module, Debug)]
pub struct Actor {
    pub net: PolicyNet,
}

impl Actor {
    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        tanh(self.net.forward(obs))
    }
}

/// `Q(s, a)`.
#[derive(Module, Debug)]
pub struct Critic {
    pub net: ValueNet,
}

impl Critic {
    pub fn forward(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        self.net.forward(Tensor::cat(vec![obs, action], 1))
    }
}

pub struct DdpgAgent {
    pub actor: ActorWeights,
    pub normalizer: RunningNormalizer,
}

impl DdpgAgent {
    pub fn action(&self, observation: &[f32; OBS_DIM]) -> [f64; ACT_DIM] {
        let x = self.normalizer.normalize(observation);
        let mut scratch = ddpg_pass::Scratch::default();
        let a = ddpg_pass::actions(&self.actor, &x, &mut scratch);
        std::array::from_fn(|j| a[j] as f64)
    }
}

/// The gradient step through burn's tensors, autodiff and Adam, as [`train`] took it before
/// [`crate::ddpg_pass`]: the definition the hand-written step is tested against, and
/// `train bench --ddpg`'s comparison. Training does not use it.
pub struct TensorStep {
    pub actor: Actor,
    pub critic: Critic,
    actor_target: Actor,
    critic_target: Critic,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
}

impl TensorStep {
    pub fn new(actor: Actor, critic: Critic) -> Self {
        TensorStep {
            actor_target: actor.valid(),
            critic_target: critic.valid(),
            actor,
            critic,
            actor_opt: AdamConfig::new().init(),
            critic_opt: AdamConfig::new().init(),
        }
    }

    pub fn refresh_targets(&mut self) {
        self.actor_target = self.actor.valid();
        self.critic_target = self.critic.valid();
    }

    pub fn step(&mut self, batch: &Batch, gamma: f32, learning_rate: f64) -> StepLosses {
        let rows = |flat: &[f32], width: usize, device: &Device| {
            matrix(&flat.chunks(width).collect::<Vec<_>>(), width, device)
        };
        let plain = self.actor_target.net.log_std.val().device();
        let next_q = {
            let s2 = rows(batch.next_observations, OBS_DIM, &plain);
            to_vec(
                self.critic_target
                    .forward(s2.clone(), self.actor_target.forward(s2)),
            )
        };
        let y: Vec<f32> = batch
            .rewards
            .iter()
            .zip(&next_q)
            .map(|(r, q)| r + gamma * q)
            .collect();
        let device = self.actor.net.log_std.val().device();
        let s = rows(batch.observations, OBS_DIM, &device);
        let q = self
            .critic
            .forward(s.clone(), rows(batch.actions, ACT_DIM, &device));
        let critic_loss = (q - vector(&y, &device)).square().mean();
        let critic_value = to_vec(critic_loss.clone())[0];
        let grads = GradientsParams::from_grads(critic_loss.backward(), &self.critic);
        self.critic = self
            .critic_opt
            .step(learning_rate, self.critic.clone(), grads);
        let actor_loss = self
            .critic
            .forward(s.clone(), self.actor.forward(s))
            .mean()
            .neg();
        let actor_value = to_vec(actor_loss.clone())[0];
        let grads = GradientsParams::from_grads(actor_loss.backward(), &self.actor);
        self.actor = self
            .actor_opt
            .step(learning_rate, self.actor.clone(), grads);
        StepLosses {
            critic: critic_value,
            actor: actor_value,
        }
    }
}

pub struct DdpgRun {
    pub agent: DdpgAgent,
    pub train_curve: Curve,
    pub test_curve: Curve,
    pub episodes: usize,
    /// Gradient steps taken (after the warm-up, `gradient_steps` per step of all envs).
    pub gradient_steps: usize,
}

struct Transition {
    obs: [f32; OBS_DIM],
    action: [f32; ACT_DIM],
    reward: f32,
    next_obs: [f32; OBS_DIM],
}

pub fn test_return(agent: &DdpgAgent, env_config: &EnvConfig) -> f64 {
    evaluate(env_config, |o, _| agent.action(o)).episode_return()
}

pub fn train(
    config: &DdpgConfig,
    env_config: &EnvConfig,
    episodes: usize,
    seed: u64,
    interrupt: &Interrupt,
    mut on_update: impl FnMut(usize, &Curve),
) -> Result<DdpgRun, TrainError> {
    if episodes == 0 {
        return Err(TrainError::Input("--episodes must be at least 1".into()));
    }
    let device = training_device();
    let mut rng = NoiseSource::new(seed ^ 0xDD_96);
    let actor = Actor {
        net: PolicyNet::new(OBS_DIM, ACT_DIM, &mut rng, &device),
    };
    let critic = Critic {
        net: ValueNet::new(OBS_DIM + ACT_DIM, &mut rng, &device),
    };
    // The targets start as copies (inside the learner); Adam without clipping, ε 1e-5.
    let mut learner = Learner::new(ActorWeights::of(&actor), CriticWeights::of(&critic));
    let mut normalizer = RunningNormalizer::new(observation_min_std());
    // Seeds apart from PPO's (`seed·1000 + i`), so the two learners draw different episodes.
    let first_seed = seed.wrapping_mul(1000).wrapping_add(500);
    let mut envs = ReachEnv::batch(env_config, config.perturbation, config.envs, first_seed);
    let mut buffer: Vec<Transition> =
        Vec::with_capacity(episodes * EPISODE_STEPS + config.envs * EPISODE_STEPS);
    let (mut train_curve, mut test_curve) = (Curve::new(), Curve::new());
    let (mut done, mut next_test, mut grad_steps) = (0usize, config.test_every, 0usize);
    let rounds = episodes.div_ceil(config.envs);
    let mut order: Vec<usize> = Vec::new();
    // One minibatch's rows, flat, reused from step to step.
    let (mut s, mut a, mut r, mut s2) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut rows = Vec::new();
    let test_now = |actor: &ActorWeights, normalizer: &RunningNormalizer| {
        let agent = DdpgAgent {
            actor: actor.clone(),
            normalizer: normalizer.clone(),
        };
        test_return(&agent, env_config)
    };
    // Where it starts: the untrained actor's test return, so a curve shows what it learned.
    test_curve.push((0, test_now(&learner.actor, &normalizer)));

    for _round in 0..rounds {
        if interrupt.is_set() {
            break;
        }
        let mut obs: Vec<[f32; OBS_DIM]> = envs.iter_mut().map(ReachEnv::reset).collect();
        let mut returns = vec![0.0; config.envs];
        for _t in 0..EPISODE_STEPS {
            normalizer.update(&obs);
            let random = done < config.warmup_episodes;
            let mean = if random {
                vec![0.0; config.envs * ACT_DIM]
            } else {
                rows.clear();
                for o in &obs {
                    rows.extend(normalizer.normalize(o));
                }
                learner.act(&rows).to_vec()
            };
            for e in 0..config.envs {
                let action: [f64; ACT_DIM] = std::array::from_fn(|j| {
                    if random {
                        2.0 * rng.uniform() - 1.0
                    } else {
                        (mean[e * ACT_DIM + j] as f64 + config.exploration_std * rng.gaussian())
                            .clamp(-1.0, 1.0)
                    }
                });
                let step = envs[e].step(&action);
                returns[e] += step.reward;
                buffer.push(Transition {
                    obs: obs[e],
                    action: action.map(|x| x as f32),
                    reward: (step.reward * config.reward_scale) as f32,
                    next_obs: step.observation,
                });
                obs[e] = step.observation;
            }
            if random || buffer.len() < config.batch {
                continue;
            }
            for _ in 0..config.gradient_steps {
                // ---- One gradient step on a random minibatch (raw observations, normalised now) ----
                // The minibatch: `batch` transitions drawn uniformly without replacement, by
                // the first `batch` swaps of a Fisher–Yates shuffle (a whole shuffle of the
                // buffer per step, as this loop did first, draws from the same distribution at
                // one random number per stored transition, up to 60 000 a step).
                order.extend(order.len()..buffer.len());
                draw_without_replacement(&mut order, config.batch, &mut rng);
                (s.clear(), a.clear(), r.clear(), s2.clear());
                for &i in &order[..config.batch] {
                    let b = &buffer[i];
                    s.extend(normalizer.normalize(&b.obs));
                    a.extend_from_slice(&b.action);
                    r.push(b.reward);
                    s2.extend(normalizer.normalize(&b.next_obs));
                }
                let batch = Batch {
                    observations: &s,
                    actions: &a,
                    rewards: &r,
                    next_observations: &s2,
                };
                learner.step(&batch, config.gamma as f32, config.learning_rate);
                grad_steps += 1;
                if grad_steps % config.target_every == 0 {
                    learner.refresh_targets();
                }
            }
        }
        done = (done + config.envs).min(episodes);
        train_curve.push((done, returns.iter().sum::<f64>() / returns.len() as f64));
        if done >= next_test || done == episodes {
            test_curve.push((done, test_now(&learner.actor, &normalizer)));
            while next_test <= done {
                next_test += config.test_every;
            }
        }
        on_update(done, &test_curve);
    }
    Ok(DdpgRun {
        agent: DdpgAgent {
            actor: learner.actor,
            normalizer,
        },
        train_curve,
        test_curve,
        episodes: done,
        gradient_steps: grad_steps,
    })
}

/// Puts `k` indices drawn uniformly without replacement from `order` into `order[..k]`: the
/// first `k` steps of a Fisher–Yates shuffle, whatever order `order` is in.
fn draw_without_replacement(order: &mut [usize], k: usize, rng: &mut NoiseSource) {
    let n = order.len();
    for i in 0..k.min(n) {
        let j = i + (rng.next_u64() % (n - i) as u64) as usize;
        order.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every index is drawn equally often, and never twice in one draw.
    #[test]
    fn minibatches_are_drawn_uniformly_without_replacement() {
        let (n, k, draws) = (40, 8, 20_000);
        let mut order: Vec<usize> = (0..n).collect();
        let mut rng = NoiseSource::new(3);
        let mut counts = vec![0usize; n];
        for _ in 0..draws {
            draw_without_replacement(&mut order, k, &mut rng);
            let mut drawn = order[..k].to_vec();
            drawn.sort_unstable();
            drawn.dedup();
            assert_eq!(drawn.len(), k, "an index drawn twice");
            for &i in &drawn {
                counts[i] += 1;
            }
        }
        // Each index expects draws·k/n = 4000 (sd ≈ 57): all within 5 sd.
        let expected = (draws * k / n) as f64;
        for (i, &c) in counts.iter().enumerate() {
            assert!(
                (c as f64 - expected).abs() < 300.0,
                "index {i}: {c} of {expected}"
            );
        }
    }

    /// Short seeded runs on T0 (four seeds, 800 episodes, side by side) each end above where
    /// they started (the untrained actor), and on average by more than 1000. One seed alone
    /// is luck at this length: at 400 episodes, eight seeds of this build and of the one
    /// before it ended anywhere from 1400 below their start to 1600 above it.
    #[test]
    fn short_seeded_runs_rise_above_their_start() {
        let env = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            twin::board::TargetId::new(0).unwrap(),
        );
        let runs: Vec<DdpgRun> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..4)
                .map(|seed| {
                    let env = &env;
                    scope.spawn(move || {
                        train(
                            &DdpgConfig::default(),
                            env,
                            800,
                            seed,
                            &Interrupt::new(),
                            |_, _| {},
                        )
                        .unwrap()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let mut rise = 0.0;
        for run in &runs {
            let (start, end) = (run.test_curve[0], *run.test_curve.last().unwrap());
            assert_eq!((start.0, end.0), (0, 800));
            assert!(
                end.1 > start.1,
                "a run ended below its start: {:?}",
                run.test_curve
            );
            rise += (end.1 - start.1) / runs.len() as f64;
        }
        assert!(rise > 1000.0, "DDPG rose by {rise:.0} on average");
    }
}
