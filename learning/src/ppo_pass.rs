//! PPO's arithmetic written out for the Fig. 2 nets, without a tensor library: the forward
//! pass of the policy (21→256 ReLU→4, a state-independent log σ) and the value net
//! (21→256 ReLU→1), the gradient of loss (1) by hand, per-tensor gradient-norm clipping and
//! Adam, each exactly as the tensor form in [`crate::ppo`] asks burn for them.
//! `PpoLearner` runs its rollouts and minibatch steps on these.
//!
//! Why: at these sizes burn spends most of a step outside the arithmetic (a `perf` profile of a whole run:
//! an aligned copy of every fresh tensor, allocation, graph bookkeeping). This file is the same
//! step as plain loops over flat buffers, checked against burn by the tests below (same
//! forward, loss, gradients and Adam step to rounding); `train bench --ppo` times both.
//!
//! The kernels (hidden layer, output layer, backward pass, Adam) are [`crate::dense`]'s, shared
//! with DDPG's learner; how they are fast and why their bits do not depend on the CPU's lane
//! count is said there (AVX2 and SSE2 builds are tested equal below).

use burn::module::Param;

use crate::dense::{self, OutputGradients, TILE, backward_layers};
use crate::env::{ACT_DIM, OBS_DIM};
use crate::nets::{HIDDEN, to_vec, vector};
use crate::ppo::{ActorCritic, LN_2PI};

/// The nine parameter tensors of [`ActorCritic`], flat, in burn's layouts (a linear layer's
/// weight is `[d_in][d_out]`, row-major).
#[derive(Clone, Debug, PartialEq)]
pub struct Weights {
    pub policy_hidden_w: Vec<f32>,
    pub policy_hidden_b: Vec<f32>,
    pub mean_w: Vec<f32>,
    pub mean_b: Vec<f32>,
    pub log_std: Vec<f32>,
    pub value_hidden_w: Vec<f32>,
    pub value_hidden_b: Vec<f32>,
    pub value_w: Vec<f32>,
    pub value_b: Vec<f32>,
}

impl Weights {
    /// Zeros in every tensor's shape (gradients, Adam's moments).
    pub fn zeros() -> Self {
        Weights {
            policy_hidden_w: vec![0.0; OBS_DIM * HIDDEN],
            policy_hidden_b: vec![0.0; HIDDEN],
            mean_w: vec![0.0; HIDDEN * ACT_DIM],
            mean_b: vec![0.0; ACT_DIM],
            log_std: vec![0.0; ACT_DIM],
            value_hidden_w: vec![0.0; OBS_DIM * HIDDEN],
            value_hidden_b: vec![0.0; HIDDEN],
            value_w: vec![0.0; HIDDEN],
            value_b: vec![0.0; 1],
        }
    }

    pub fn of(nets: &ActorCritic) -> Self {
        let bias = |l: &burn::nn::Linear| to_vec(l.bias.as_ref().expect("a bias").val());
        Weights {
            policy_hidden_w: to_vec(nets.policy.hidden.weight.val()),
            policy_hidden_b: bias(&nets.policy.hidden),
            mean_w: to_vec(nets.policy.mean.weight.val()),
            mean_b: bias(&nets.policy.mean),
            log_std: to_vec(nets.policy.log_std.val()),
            value_hidden_w: to_vec(nets.value.hidden.weight.val()),
            value_hidden_b: bias(&nets.value.hidden),
            value_w: to_vec(nets.value.out.weight.val()),
            value_b: bias(&nets.value.out),
        }
    }

    /// `nets` with these weights (on the nets' device).
    pub fn write_to(&self, nets: &mut ActorCritic) {
        let device = nets.policy.log_std.val().device();
        let matrix = |v: &[f32], rows: usize| vector(v, &device).reshape([rows, v.len() / rows]);
        let vector = |v: &[f32]| vector(v, &device);
        let set = |l: &mut burn::nn::Linear, w: &[f32], b: &[f32], rows: usize| {
            l.weight = Param::from_tensor(matrix(w, rows));
            l.bias = Some(Param::from_tensor(vector(b)));
        };
        set(
            &mut nets.policy.hidden,
            &self.policy_hidden_w,
            &self.policy_hidden_b,
            OBS_DIM,
        );
        set(&mut nets.policy.mean, &self.mean_w, &self.mean_b, HIDDEN);
        nets.policy.log_std = Param::from_tensor(vector(&self.log_std));
        set(
            &mut nets.value.hidden,
            &self.value_hidden_w,
            &self.value_hidden_b,
            OBS_DIM,
        );
        set(&mut nets.value.out, &self.value_w, &self.value_b, HIDDEN);
    }

    /// Every tensor, in one order, for the loops that treat them alike (clipping, Adam).
    fn tensors_mut(&mut self) -> [&mut Vec<f32>; 9] {
        [
            &mut self.policy_hidden_w,
            &mut self.policy_hidden_b,
            &mut self.mean_w,
            &mut self.mean_b,
            &mut self.log_std,
            &mut self.value_hidden_w,
            &mut self.value_hidden_b,
            &mut self.value_w,
            &mut self.value_b,
        ]
    }

    #[cfg(test)]
    fn tensors(&self) -> [&Vec<f32>; 9] {
        [
            &self.policy_hidden_w,
            &self.policy_hidden_b,
            &self.mean_w,
            &self.mean_b,
            &self.log_std,
            &self.value_hidden_w,
            &self.value_hidden_b,
            &self.value_w,
            &self.value_b,
        ]
    }
}

/// One minibatch: normalised observations and the actions taken (row-major, one row per
/// sample), the rollout's log-probabilities, the (normalised) advantages and value targets.
pub struct Minibatch<'a> {
    pub observations: &'a [f32],
    pub actions: &'a [f32],
    pub old_log_probs: &'a [f32],
    pub advantages: &'a [f32],
    pub targets: &'a [f32],
}

/// The coefficients of loss (1).
#[derive(Clone, Copy, Debug)]
pub struct LossWeights {
    pub clip_epsilon: f32,
    pub value_coef: f32,
    pub entropy_coef: f32,
}

/// Scratch space for one minibatch, kept between steps so a step allocates nothing.
#[derive(Default)]
pub struct Scratch {
    policy_h: Vec<f32>,
    value_h: Vec<f32>,
    d_hidden: Vec<f32>,
    d_mean: Vec<f32>,
    d_value: Vec<f32>,
    means: Vec<f32>,
    values: Vec<f32>,
}

/// The policy's mean action (`[n][ACT_DIM]`) and the value (`[n]`) of every row of the
/// normalised `observations` (`[n][OBS_DIM]`): the forward pass a rollout needs, without the
/// tensors' overhead. Compiled and chosen as [`loss_and_gradient`] is, with the same bits
/// either way.
pub fn policy_and_value<'s>(
    weights: &Weights,
    observations: &[f32],
    scratch: &'s mut Scratch,
) -> (&'s [f32], &'s [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked on the line above.
        unsafe { policy_and_value_avx2(weights, observations, scratch) };
        return (&scratch.means, &scratch.values);
    }
    policy_and_value_in(weights, observations, scratch);
    (&scratch.means, &scratch.values)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn policy_and_value_avx2(weights: &Weights, observations: &[f32], scratch: &mut Scratch) {
    policy_and_value_in(weights, observations, scratch)
}

#[inline(always)]
fn policy_and_value_in(weights: &Weights, observations: &[f32], scratch: &mut Scratch) {
    dense::forward::<OBS_DIM, ACT_DIM>(
        observations,
        (&weights.policy_hidden_w, &weights.policy_hidden_b),
        (&weights.mean_w, &weights.mean_b),
        &mut scratch.policy_h,
        &mut scratch.means,
    );
    dense::forward::<OBS_DIM, 1>(
        observations,
        (&weights.value_hidden_w, &weights.value_hidden_b),
        (&weights.value_w, &weights.value_b),
        &mut scratch.value_h,
        &mut scratch.values,
    );
}

/// The loss (1) of `batch` under `weights`, and its gradient into `grads` (overwritten).
///
/// Compiled twice, for AVX2 and for any x86-64 (SSE2), and chosen at run time. Both give the
/// same bits: no multiply–add is fused and no sum reassociated, so only the lane count differs.
pub fn loss_and_gradient(
    weights: &Weights,
    batch: &Minibatch,
    loss: LossWeights,
    scratch: &mut Scratch,
    grads: &mut Weights,
) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked on the line above.
        return unsafe { loss_and_gradient_avx2(weights, batch, loss, scratch, grads) };
    }
    loss_and_gradient_in(weights, batch, loss, scratch, grads)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn loss_and_gradient_avx2(
    weights: &Weights,
    batch: &Minibatch,
    loss: LossWeights,
    scratch: &mut Scratch,
    grads: &mut Weights,
) -> f32 {
    loss_and_gradient_in(weights, batch, loss, scratch, grads)
}

#[inline(always)]
fn loss_and_gradient_in(
    weights: &Weights,
    batch: &Minibatch,
    loss: LossWeights,
    scratch: &mut Scratch,
    grads: &mut Weights,
) -> f32 {
    let n = batch.old_log_probs.len();
    assert_eq!(batch.observations.len(), n * OBS_DIM, "observation rows");
    assert_eq!(batch.actions.len(), n * ACT_DIM, "action rows");
    let inv_n = 1.0 / n as f32;
    scratch.d_hidden.resize(n * TILE, 0.0);
    scratch.d_mean.resize(n * ACT_DIM, 0.0);
    scratch.d_value.resize(n, 0.0);

    // ---- Forward: both hidden layers, the Gaussian's mean and the value ----
    policy_and_value_in(weights, batch.observations, scratch);
    let mut std = [0f32; ACT_DIM];
    for j in 0..ACT_DIM {
        std[j] = weights.log_std[j].exp();
    }
    let mut d_log_std = [0f32; ACT_DIM];
    let (mut surrogate_sum, mut value_sq_sum) = (0f32, 0f32);
    for s in 0..n {
        let mean = &scratch.means[s * ACT_DIM..(s + 1) * ACT_DIM];
        let value = scratch.values[s];

        // ---- Loss (1) of this sample and its gradient, by hand ----
        let a = &batch.actions[s * ACT_DIM..(s + 1) * ACT_DIM];
        let mut log_prob = 0f32;
        let mut z = [0f32; ACT_DIM];
        for j in 0..ACT_DIM {
            z[j] = (a[j] - mean[j]) / std[j];
            log_prob += -0.5 * z[j] * z[j] - weights.log_std[j] - 0.5 * LN_2PI;
        }
        let ratio = (log_prob - batch.old_log_probs[s]).exp();
        let adv = batch.advantages[s];
        let unclipped = ratio * adv;
        let clipped = ratio.clamp(1.0 - loss.clip_epsilon, 1.0 + loss.clip_epsilon) * adv;
        surrogate_sum += unclipped.min(clipped);
        // The minimum's gradient flows through the term it took; the clipped one has none
        // (where the two differ the ratio is outside the clip range).
        let d_ratio = if unclipped <= clipped {
            -adv * inv_n
        } else {
            0.0
        };
        let d_log_prob = d_ratio * ratio;
        for j in 0..ACT_DIM {
            scratch.d_mean[s * ACT_DIM + j] = d_log_prob * z[j] / std[j];
            d_log_std[j] += d_log_prob * (z[j] * z[j] - 1.0);
        }
        let err = value - batch.targets[s];
        value_sq_sum += err * err;
        scratch.d_value[s] = loss.value_coef * 2.0 * err * inv_n;
    }
    let entropy: f32 = weights.log_std.iter().map(|l| l + 0.5 + 0.5 * LN_2PI).sum();
    for j in 0..ACT_DIM {
        grads.log_std[j] = d_log_std[j] - loss.entropy_coef;
    }

    // ---- Backward through the policy's output layer and hidden layer ----
    backward_layers::<ACT_DIM, OBS_DIM>(
        batch.observations,
        &scratch.policy_h,
        &scratch.d_mean,
        &weights.mean_w,
        &mut scratch.d_hidden,
        OutputGradients {
            w: &mut grads.mean_w,
            b: &mut grads.mean_b,
            hidden_w: &mut grads.policy_hidden_w,
            hidden_b: &mut grads.policy_hidden_b,
        },
    );
    // ---- ... and the value net's ----
    backward_layers::<1, OBS_DIM>(
        batch.observations,
        &scratch.value_h,
        &scratch.d_value,
        &weights.value_w,
        &mut scratch.d_hidden,
        OutputGradients {
            w: &mut grads.value_w,
            b: &mut grads.value_b,
            hidden_w: &mut grads.value_hidden_w,
            hidden_b: &mut grads.value_hidden_b,
        },
    );
    -surrogate_sum * inv_n + loss.value_coef * value_sq_sum * inv_n - loss.entropy_coef * entropy
}

/// Adam after per-tensor gradient-norm clipping, as
/// `AdamConfig::new().with_epsilon(ε).with_grad_clipping(Some(Norm(max)))` steps in burn
/// ([`dense::Adam`] over the nine tensors).
pub struct Adam(dense::Adam<9>);

impl Adam {
    pub fn new(epsilon: f32, max_grad_norm: f32) -> Self {
        let sizes = Weights::zeros().tensors_mut().map(|t| t.len());
        Adam(dense::Adam::new(sizes, epsilon, Some(max_grad_norm)))
    }

    /// One step of `lr` on `weights` along `grads` (clipped in place); compiled and chosen
    /// as [`loss_and_gradient`] is, with the same bits either way.
    pub fn step(&mut self, lr: f64, weights: &mut Weights, grads: &mut Weights) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked on the line above.
            return unsafe { self.step_avx2(lr, weights, grads) };
        }
        self.step_in(lr, weights, grads)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn step_avx2(&mut self, lr: f64, weights: &mut Weights, grads: &mut Weights) {
        self.step_in(lr, weights, grads)
    }

    #[inline(always)]
    fn step_in(&mut self, lr: f64, weights: &mut Weights, grads: &mut Weights) {
        self.0.step(lr, weights.tensors_mut(), grads.tensors_mut())
    }

    /// Steps taken.
    #[cfg(test)]
    fn time(&self) -> i32 {
        self.0.time()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dense::relative_difference;
    use crate::nets::{matrix, training_device};
    use crate::ppo::gaussian_log_prob;
    use burn::grad_clipping::GradientClippingConfig;
    use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
    use burn::prelude::*;
    use twin::noise::NoiseSource;

    impl Weights {
        /// The largest difference from `other` in any tensor, relative to that tensor's largest
        /// magnitude (for comparing two implementations of the same step).
        fn max_relative_difference(&self, other: &Weights) -> f32 {
            self.tensors()
                .into_iter()
                .zip(other.tensors())
                .map(|(a, b)| relative_difference(a, b))
                .fold(0.0, f32::max)
        }
    }

    const LOSS: LossWeights = LossWeights {
        clip_epsilon: 0.2,
        value_coef: 0.5,
        entropy_coef: 1e-3,
    };

    struct Batch {
        obs: Vec<f32>,
        acts: Vec<f32>,
        old: Vec<f32>,
        adv: Vec<f32>,
        targets: Vec<f32>,
    }

    /// A minibatch of 160 whose old log-probabilities are the current ones ±0.5, so that the
    /// ratio falls inside the clip range for some samples and outside it for others.
    fn batch(nets: &ActorCritic, seed: u64) -> Batch {
        let device = training_device();
        let mut rng = NoiseSource::new(seed);
        let n = 160;
        let obs: Vec<f32> = (0..n * OBS_DIM).map(|_| rng.gaussian() as f32).collect();
        let x = matrix(&obs.chunks(OBS_DIM).collect::<Vec<_>>(), OBS_DIM, &device);
        let mean = nets.policy.forward(x);
        let acts: Vec<f32> = to_vec(mean.clone())
            .iter()
            .map(|m| m + 0.3 * rng.gaussian() as f32)
            .collect();
        let a = matrix(&acts.chunks(ACT_DIM).collect::<Vec<_>>(), ACT_DIM, &device);
        let logp = to_vec(gaussian_log_prob(mean, nets.policy.log_std(), a));
        let old: Vec<f32> = logp
            .iter()
            .map(|l| l + (rng.uniform() as f32 - 0.5))
            .collect();
        let clipped = |l: &f32, o: &f32| ((l - o).exp() - 1.0).abs() > LOSS.clip_epsilon;
        let outside = logp.iter().zip(&old).filter(|(l, o)| clipped(l, o)).count();
        assert!(outside > 10 && outside < n - 10, "{outside} of {n} clipped");
        let adv: Vec<f32> = (0..n).map(|_| rng.gaussian() as f32).collect();
        let targets: Vec<f32> = (0..n).map(|_| 2.0 * rng.gaussian() as f32).collect();
        Batch {
            obs,
            acts,
            old,
            adv,
            targets,
        }
    }

    /// Burn's loss (1) on the same batch: the tensor definition.
    fn burn_loss(nets: &ActorCritic, b: &Batch) -> Tensor<1> {
        crate::ppo::tensor_loss(nets, &b.minibatch(), LOSS)
    }

    impl Batch {
        fn minibatch(&self) -> Minibatch<'_> {
            Minibatch {
                observations: &self.obs,
                actions: &self.acts,
                old_log_probs: &self.old,
                advantages: &self.adv,
                targets: &self.targets,
            }
        }
    }

    fn ours(weights: &Weights, b: &Batch, grads: &mut Weights) -> f32 {
        loss_and_gradient(
            weights,
            &b.minibatch(),
            LOSS,
            &mut Scratch::default(),
            grads,
        )
    }

    #[test]
    fn the_weights_go_out_and_back_unchanged() {
        let nets = ActorCritic::new(3, -1.0, &training_device());
        let weights = Weights::of(&nets);
        let mut copy = ActorCritic::new(4, -0.5, &training_device());
        weights.write_to(&mut copy);
        assert_eq!(Weights::of(&copy), weights);
    }

    /// The rollout's forward pass gives burn's mean actions and values, on a row count that
    /// takes every remainder path of the tiling (17 = 2·6 + 3 + 2·1).
    #[test]
    fn the_forward_pass_is_burns() {
        let device = training_device();
        let nets = ActorCritic::new(2, -1.0, &device);
        let mut rng = NoiseSource::new(4);
        let n = 17;
        let obs: Vec<f32> = (0..n * OBS_DIM).map(|_| rng.gaussian() as f32).collect();
        let x = matrix(&obs.chunks(OBS_DIM).collect::<Vec<_>>(), OBS_DIM, &device);
        let burn_means = to_vec(nets.policy.forward(x.clone()));
        let burn_values = to_vec(nets.value.forward(x));
        let mut scratch = Scratch::default();
        let (means, values) = policy_and_value(&Weights::of(&nets), &obs, &mut scratch);
        assert_eq!((means.len(), values.len()), (n * ACT_DIM, n));
        assert!(
            relative_difference(&burn_means, means) < 1e-5,
            "{means:?} vs {burn_means:?}"
        );
        assert!(
            relative_difference(&burn_values, values) < 1e-5,
            "{values:?} vs {burn_values:?}"
        );
    }

    /// The loss and all nine gradients equal burn's autodiff on the same minibatch.
    #[test]
    fn the_loss_and_gradient_are_burns() {
        let nets = ActorCritic::new(7, -1.0, &training_device());
        let b = batch(&nets, 11);
        let loss = burn_loss(&nets, &b);
        let burn_value = to_vec(loss.clone())[0];
        let grads = loss.backward();
        let g = |t: &Tensor<2>| to_vec(t.grad(&grads).expect("a gradient"));
        let g1 = |t: &Tensor<1>| to_vec(t.grad(&grads).expect("a gradient"));
        let bias = |l: &burn::nn::Linear| g1(&l.bias.as_ref().unwrap().val());
        let theirs = Weights {
            policy_hidden_w: g(&nets.policy.hidden.weight.val()),
            policy_hidden_b: bias(&nets.policy.hidden),
            mean_w: g(&nets.policy.mean.weight.val()),
            mean_b: bias(&nets.policy.mean),
            log_std: g1(&nets.policy.log_std.val()),
            value_hidden_w: g(&nets.value.hidden.weight.val()),
            value_hidden_b: bias(&nets.value.hidden),
            value_w: g(&nets.value.out.weight.val()),
            value_b: bias(&nets.value.out),
        };
        let mut mine = Weights::zeros();
        let our_value = ours(&Weights::of(&nets), &b, &mut mine);
        assert!(
            (our_value - burn_value).abs() <= 1e-5 * burn_value.abs().max(1.0),
            "{our_value} vs {burn_value}"
        );
        let difference = mine.max_relative_difference(&theirs);
        assert!(difference < 1e-4, "gradients differ by {difference}");
    }

    /// The AVX2 build of the step and the portable one give the same bits.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn both_builds_give_the_same_bits() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("skipped: this CPU has no AVX2, so only the portable build runs");
            return;
        }
        let nets = ActorCritic::new(5, -1.0, &training_device());
        let b = batch(&nets, 13);
        let minibatch = b.minibatch();
        let weights = Weights::of(&nets);
        let (mut portable, mut wide) = (Weights::zeros(), Weights::zeros());
        let l1 = loss_and_gradient_in(
            &weights,
            &minibatch,
            LOSS,
            &mut Scratch::default(),
            &mut portable,
        );
        // SAFETY: AVX2 is there (checked above).
        let l2 = unsafe {
            loss_and_gradient_avx2(
                &weights,
                &minibatch,
                LOSS,
                &mut Scratch::default(),
                &mut wide,
            )
        };
        assert_eq!(l1.to_bits(), l2.to_bits());
        assert_eq!(portable, wide);
        let (mut w1, mut w2) = (weights.clone(), weights);
        let (mut a1, mut a2) = (Adam::new(1e-5, 0.5), Adam::new(1e-5, 0.5));
        a1.step_in(1e-3, &mut w1, &mut portable);
        // SAFETY: as above.
        unsafe { a2.step_avx2(1e-3, &mut w2, &mut wide) };
        assert_eq!(w1, w2);
    }

    /// Five Adam steps with clipping from the same start land where burn's do.
    #[test]
    fn adam_with_clipping_steps_as_burns() {
        let device = training_device();
        let mut nets = ActorCritic::new(9, -1.0, &device);
        let mut weights = Weights::of(&nets);
        let mut optimizer: ModuleOptimizer = AdamConfig::new()
            .with_epsilon(1e-5)
            .with_grad_clipping(Some(GradientClippingConfig::Norm(0.5)))
            .init();
        let mut adam = Adam::new(1e-5, 0.5);
        let mut grads = Weights::zeros();
        for step in 0..5 {
            let b = batch(&nets, 20 + step);
            let lr = 1e-3 * (1.0 - step as f64 / 5.0);
            let loss = burn_loss(&nets, &b);
            let g = GradientsParams::from_grads(loss.backward(), &nets);
            nets = optimizer.step(lr, nets, g);
            ours(&weights, &b, &mut grads);
            adam.step(lr, &mut weights, &mut grads);
            let difference = weights.max_relative_difference(&Weights::of(&nets));
            assert!(
                difference < 1e-4,
                "step {step}: weights differ by {difference}"
            );
        }
        assert_eq!(adam.time(), 5);
    }
}
