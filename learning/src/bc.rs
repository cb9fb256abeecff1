//! Behaviour cloning (paper §IV-C's comparison): the PPO policy network fitted by mean squared
//! error from observation to the demonstrated action. The observation statistics come from the
//! demonstrations, so a cloned policy is a [`PpoAgent`] like any other (same checkpoint, same
//! `mean_action`).

use burn::optim::{AdamConfig, GradientsParams};
use twin::noise::NoiseSource;

use crate::env::{ACT_DIM, Episode, OBS_DIM, Pair, observe};
use crate::nets::{matrix, training_device};
use crate::ppo::{PpoAgent, shuffle};

#[derive(Clone, Debug)]
pub struct BcConfig {
    pub epochs: usize,
    pub minibatch: usize,
    pub learning_rate: f64,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            epochs: 200,
            minibatch: 64,
            learning_rate: 1e-3,
        }
    }
}

/// The (observation, action) pairs of demonstrations, observations computed from their
/// measured positions exactly as the environment does.
pub fn pairs(demos: &[&Episode]) -> Vec<Pair> {
    let mut out = Vec::new();
    for d in demos {
        for (t, a) in d.actions.iter().enumerate() {
            let prev = d.positions[t.saturating_sub(1)];
            let o = observe(&d.positions[t], &prev, d.target, t);
            out.push((o, a.map(|x| x.clamp(-1.0, 1.0) as f32)));
        }
    }
    out
}

/// Mean squared error of the agent's mean action on the pairs.
pub fn mse(agent: &PpoAgent, pairs: &[Pair]) -> f64 {
    let obs: Vec<[f32; OBS_DIM]> = pairs.iter().map(|p| p.0).collect();
    let actions = agent.mean_actions(&obs);
    let total: f64 = actions
        .iter()
        .zip(pairs)
        .flat_map(|(a, p)| (0..ACT_DIM).map(move |j| (a[j] - p.1[j] as f64).powi(2)))
        .sum();
    total / (pairs.len() * ACT_DIM) as f64
}

/// Fits a fresh policy to the demonstrations.
pub fn clone_policy(demos: &[&Episode], config: &BcConfig, seed: u64) -> PpoAgent {
    let device = training_device();
    let data = pairs(demos);
    let mut agent = PpoAgent::new(seed, crate::nets::INITIAL_LOG_STD);
    let obs: Vec<[f32; OBS_DIM]> = data.iter().map(|p| p.0).collect();
    agent.normalizer.update(&obs);
    let normed: Vec<Vec<f32>> = obs.iter().map(|o| agent.normalizer.normalize(o)).collect();
    let mut optimizer = AdamConfig::new().init();
    let mut rng = NoiseSource::new(seed ^ 0xBC);
    let mut order: Vec<usize> = (0..data.len()).collect();
    for _ in 0..config.epochs {
        shuffle(&mut order, &mut rng);
        for chunk in order.chunks(config.minibatch) {
            let x: Vec<&[f32]> = chunk.iter().map(|&i| normed[i].as_slice()).collect();
            let y: Vec<&[f32]> = chunk.iter().map(|&i| data[i].1.as_slice()).collect();
            let prediction = agent.nets.policy.forward(matrix(&x, OBS_DIM, &device));
            let loss = (prediction - matrix(&y, ACT_DIM, &device)).square().mean();
            let grads = GradientsParams::from_grads(loss.backward(), &agent.nets.policy);
            agent.nets.policy = optimizer.step(config.learning_rate, agent.nets.policy, grads);
        }
    }
    agent
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, evaluate};
    use crate::experts::demonstrations;
    use twin::board::TargetId;

    #[test]
    fn cloning_fits_the_demonstrated_actions_and_reaches_like_the_experts() {
        let config = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            TargetId::new(6).unwrap(),
        );
        let demos = demonstrations(&config);
        let episodes: Vec<&Episode> = demos.iter().map(|d| &d.episode).collect();
        let data = pairs(&episodes);
        assert_eq!(data.len(), 10 * 40);
        let untrained = PpoAgent::new(1, crate::nets::INITIAL_LOG_STD);
        let cloned = clone_policy(&episodes, &BcConfig::default(), 1);
        let (before, after) = (mse(&untrained, &data), mse(&cloned, &data));
        assert!(after < before / 10.0, "MSE {before} → {after}");
        // Run closed loop, the clone gets near the target as the demonstrations do.
        let episode = evaluate(&config, |o, _| cloned.mean_action(o));
        assert!(
            episode.final_distance < 0.01,
            "{} mm",
            episode.final_distance * 1e3
        );
    }
}
