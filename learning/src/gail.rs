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
//! Reward form for the generator (stated, as the issue asks): `r = −log(1 − D)`. It is positive,
//! grows without bound as the generator becomes indistinguishable from the demonstrations, and
//! does not vanish early when D is small (unlike `log D`, which saturates at −∞ there).
//!
//! The generator loop (PPO on this reward through [`crate::ppo::train_with`] and a
//! [`crate::ppo::LearningSignal`]), `train gail` and the figures are issue 5's remaining work.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::activation::{log_sigmoid, sigmoid};
use hardware::noise::NoiseSource;

use crate::env::{ACT_DIM, OBS_DIM, Pair};
use crate::nets::{DiscriminatorNet, matrix, to_vec, training_device};
use crate::normalizer::RunningNormalizer;

/// Eq. (5) for D = P(demonstration), from logits: `−mean(log D(demos)) − mean(log(1 − D(generator)))`.
pub fn discriminator_loss(generator_logits: Tensor<1>, demo_logits: Tensor<1>) -> Tensor<1> {
    (log_sigmoid(demo_logits).mean() + log_sigmoid(generator_logits.neg()).mean()).neg()
}

/// The generator's reward for a discriminator output `d`.
pub fn generator_reward(d: f64) -> f64 {
    -(1.0 - d).max(1e-12).ln()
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

    fn inputs(&self, pairs: &[Pair]) -> Vec<Vec<f32>> {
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

    /// `steps` minibatch steps of eq. (5) on generator and demonstration pairs.
    pub fn train(
        &mut self,
        generator: &[Pair],
        demos: &[Pair],
        steps: usize,
        batch: usize,
        lr: f64,
        seed: u64,
    ) {
        let device = training_device();
        let mut rng = NoiseSource::new(seed ^ 0x6A11);
        let mut optimizer = AdamConfig::new().init();
        let (g, e) = (self.inputs(generator), self.inputs(demos));
        let pick = |rows: &Vec<Vec<f32>>, rng: &mut NoiseSource| -> Vec<Vec<f32>> {
            (0..batch)
                .map(|_| rows[(rng.next_u64() % rows.len() as u64) as usize].clone())
                .collect()
        };
        for _ in 0..steps {
            let gb = matrix(&pick(&g, &mut rng), OBS_DIM + ACT_DIM, &device);
            let eb = matrix(&pick(&e, &mut rng), OBS_DIM + ACT_DIM, &device);
            let loss = discriminator_loss(self.net.logits(gb), self.net.logits(eb));
            let grads = GradientsParams::from_grads(loss.backward(), &self.net);
            self.net = optimizer.step(lr, self.net.clone(), grads);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bc::pairs;
    use crate::env::{EnvConfig, Episode, Perturbation, evaluate, observation_min_std};
    use crate::experts::demonstrations;
    use crate::nets::{default_device, vector};
    use hardware::board::TargetId;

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
        assert!((generator_reward(0.75) - 4f64.ln()).abs() < 1e-12);
    }

    #[test]
    fn the_discriminator_learns_to_tell_demonstrations_from_a_roll_blind_controller() {
        let config = EnvConfig {
            model: hardware::device::default_true_model(),
            target: TargetId::new(1).unwrap(),
            perturbation: Perturbation::NONE,
        };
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
        let (e, g) = (pairs(&demo_eps), pairs(&other_eps));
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
}
