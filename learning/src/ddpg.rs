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
//! `target_every` gradient steps (as in DQN) instead of Polyak averaging; with burn a copy is
//! one `valid()` call and the 40-step task is short enough that the difference does not show.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::tanh;
use serde::{Deserialize, Serialize};
use twin::board::EPISODE_STEPS;
use twin::noise::NoiseSource;

use crate::env::{
    ACT_DIM, EnvConfig, OBS_DIM, Perturbation, ReachEnv, evaluate, observation_min_std,
};
use crate::nets::{PolicyNet, ValueNet, matrix, to_vec, training_device, vector};
use crate::normalizer::RunningNormalizer;
use crate::ppo::shuffle;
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
    pub actor: Actor,
    pub normalizer: RunningNormalizer,
}

impl DdpgAgent {
    pub fn action(&self, observation: &[f32; OBS_DIM]) -> [f64; ACT_DIM] {
        let actor = self.actor.valid();
        let device = actor.net.log_std.val().device();
        let x = matrix(&[self.normalizer.normalize(observation)], OBS_DIM, &device);
        let a = to_vec(actor.forward(x));
        std::array::from_fn(|j| a[j] as f64)
    }
}

pub struct DdpgRun {
    pub agent: DdpgAgent,
    pub train_curve: Curve,
    pub test_curve: Curve,
    pub episodes: usize,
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
    let mut actor = Actor {
        net: PolicyNet::new(OBS_DIM, ACT_DIM, &mut rng, &device),
    };
    let mut critic = Critic {
        net: ValueNet::new(OBS_DIM + ACT_DIM, &mut rng, &device),
    };
    let (mut actor_target, mut critic_target) = (actor.valid(), critic.valid());
    let mut actor_opt = AdamConfig::new().init();
    let mut critic_opt = AdamConfig::new().init();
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
    let test_now = |actor: &Actor, normalizer: &RunningNormalizer| {
        let agent = DdpgAgent {
            actor: actor.clone(),
            normalizer: normalizer.clone(),
        };
        test_return(&agent, env_config)
    };
    // Where it starts: the untrained actor's test return, so a curve shows what it learned.
    test_curve.push((0, test_now(&actor, &normalizer)));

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
                let a = actor.valid();
                let rows: Vec<Vec<f32>> = obs.iter().map(|o| normalizer.normalize(o)).collect();
                to_vec(a.forward(matrix(&rows, OBS_DIM, &a.net.log_std.val().device())))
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
                if order.len() != buffer.len() {
                    order = (0..buffer.len()).collect();
                }
                shuffle(&mut order, &mut rng);
                let batch: Vec<&Transition> =
                    order[..config.batch].iter().map(|&i| &buffer[i]).collect();
                let s: Vec<Vec<f32>> = batch.iter().map(|b| normalizer.normalize(&b.obs)).collect();
                let s2: Vec<Vec<f32>> = batch
                    .iter()
                    .map(|b| normalizer.normalize(&b.next_obs))
                    .collect();
                let a: Vec<&[f32]> = batch.iter().map(|b| b.action.as_slice()).collect();
                let plain = actor_target.net.log_std.val().device();
                let next_q = {
                    let s2 = matrix(&s2, OBS_DIM, &plain);
                    to_vec(critic_target.forward(s2.clone(), actor_target.forward(s2)))
                };
                // Every transition bootstraps: the 2 s limit is a truncation.
                let y: Vec<f32> = batch
                    .iter()
                    .zip(&next_q)
                    .map(|(b, q)| b.reward + config.gamma as f32 * q)
                    .collect();
                let s = matrix(&s, OBS_DIM, &device);
                let q = critic.forward(s.clone(), matrix(&a, ACT_DIM, &device));
                let critic_loss = (q - vector(&y, &device)).square().mean();
                let grads = GradientsParams::from_grads(critic_loss.backward(), &critic);
                critic = critic_opt.step(config.learning_rate, critic, grads);
                let actor_loss = critic.forward(s.clone(), actor.forward(s)).mean().neg();
                let grads = GradientsParams::from_grads(actor_loss.backward(), &actor);
                actor = actor_opt.step(config.learning_rate, actor, grads);
                grad_steps += 1;
                if grad_steps % config.target_every == 0 {
                    actor_target = actor.valid();
                    critic_target = critic.valid();
                }
            }
        }
        done = (done + config.envs).min(episodes);
        train_curve.push((done, returns.iter().sum::<f64>() / returns.len() as f64));
        if done >= next_test || done == episodes {
            test_curve.push((done, test_now(&actor, &normalizer)));
            while next_test <= done {
                next_test += config.test_every;
            }
        }
        on_update(done, &test_curve);
    }
    Ok(DdpgRun {
        agent: DdpgAgent { actor, normalizer },
        train_curve,
        test_curve,
        episodes: done,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded short run on T0 rises well above where it started (its untrained actor).
    #[test]
    fn a_seeded_short_run_rises_above_its_start() {
        let env = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            twin::board::TargetId::new(0).unwrap(),
        );
        let run = train(
            &DdpgConfig::default(),
            &env,
            400,
            0,
            &Interrupt::new(),
            |_, _| {},
        )
        .unwrap();
        let (start, end) = (run.test_curve[0], *run.test_curve.last().unwrap());
        assert_eq!(start.0, 0);
        assert_eq!(end.0, 400);
        assert!(
            end.1 > start.1 + 1000.0,
            "DDPG did not learn: {:?}",
            run.test_curve
        );
    }
}
