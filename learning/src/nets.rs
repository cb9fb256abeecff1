//! The networks (burn modules) and the few tensor helpers they share.
//!
//! Weights are initialised here from our own seeded generator rather than burn's global one:
//! several trainings run side by side in threads, and each must be reproducible from its seed.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::prelude::*;
use burn::tensor::TensorData;
use burn::tensor::activation::{leaky_relu, relu};
use nalgebra::DMatrix;
use twin::noise::NoiseSource;

/// Hidden width of every policy, value and Q network (paper, Fig. 2).
pub const HIDDEN: usize = 256;
/// Initial log standard deviation of the policy (std ≈ 0.37 of the half action range).
pub const INITIAL_LOG_STD: f32 = -1.0;

/// The CPU device training uses unless a `cuda` build asks for the GPU.
pub fn default_device() -> Device {
    #[cfg(feature = "cuda")]
    {
        Device::cuda(0)
    }
    #[cfg(not(feature = "cuda"))]
    {
        Device::flex()
    }
}

/// `device` with gradients recorded.
pub fn training_device() -> Device {
    default_device().autodiff()
}

/// A `[rows.len(), width]` tensor from rows.
pub fn matrix<R: AsRef<[f32]>>(rows: &[R], width: usize, device: &Device) -> Tensor<2> {
    let mut flat = Vec::with_capacity(rows.len() * width);
    for r in rows {
        let r = r.as_ref();
        assert_eq!(r.len(), width, "row width");
        flat.extend_from_slice(r);
    }
    Tensor::from_data(TensorData::new(flat, [rows.len(), width]), device)
}

pub fn vector(values: &[f32], device: &Device) -> Tensor<1> {
    Tensor::from_data(TensorData::new(values.to_vec(), [values.len()]), device)
}

pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .try_into_vec::<f32>()
        .expect("networks compute in f32")
}

/// Orthogonal initialisation (Saxe et al.; the PPO implementations' choice): a `[d_in, d_out]`
/// matrix with orthonormal columns or rows, times `gain`, and a zero bias.
pub fn orthogonal_linear(
    d_in: usize,
    d_out: usize,
    gain: f64,
    rng: &mut NoiseSource,
    device: &Device,
) -> Linear {
    let (tall, short) = (d_in.max(d_out), d_in.min(d_out));
    let a = DMatrix::from_fn(tall, short, |_, _| rng.gaussian());
    let qr = a.qr();
    let (mut q, r) = (qr.q(), qr.r());
    // Fix the signs so the distribution is uniform over orthogonal matrices.
    for c in 0..short {
        if r[(c, c)] < 0.0 {
            q.column_mut(c).neg_mut();
        }
    }
    let w = if d_in >= d_out { q } else { q.transpose() };
    let mut flat = Vec::with_capacity(d_in * d_out);
    for i in 0..d_in {
        for o in 0..d_out {
            flat.push((gain * w[(i, o)]) as f32);
        }
    }
    let weight = Tensor::from_data(TensorData::new(flat, [d_in, d_out]), device);
    Linear {
        weight: Param::from_tensor(weight),
        bias: Some(Param::from_tensor(Tensor::zeros([d_out], device))),
    }
}

/// The policy: one hidden layer of 256 ReLU units giving the mean of a diagonal Gaussian, with
/// a state-independent log standard deviation.
#[derive(Module, Debug)]
pub struct PolicyNet {
    pub hidden: Linear,
    pub mean: Linear,
    pub log_std: Param<Tensor<1>>,
}

impl PolicyNet {
    pub fn new(obs_dim: usize, act_dim: usize, rng: &mut NoiseSource, device: &Device) -> Self {
        Self::with_log_std(obs_dim, act_dim, INITIAL_LOG_STD, rng, device)
    }

    pub fn with_log_std(
        obs_dim: usize,
        act_dim: usize,
        log_std: f32,
        rng: &mut NoiseSource,
        device: &Device,
    ) -> Self {
        PolicyNet {
            hidden: orthogonal_linear(obs_dim, HIDDEN, 2f64.sqrt(), rng, device),
            // A small output gain starts every action near zero (CleanRL's 0.01).
            mean: orthogonal_linear(HIDDEN, act_dim, 0.01, rng, device),
            log_std: Param::from_tensor(Tensor::full([act_dim], log_std, device)),
        }
    }

    pub fn forward(&self, obs: Tensor<2>) -> Tensor<2> {
        self.mean.forward(relu(self.hidden.forward(obs)))
    }

    pub fn log_std(&self) -> Tensor<1> {
        self.log_std.val()
    }
}

/// A value or Q network: one hidden layer of 256 ReLU units, one output.
#[derive(Module, Debug)]
pub struct ValueNet {
    pub hidden: Linear,
    pub out: Linear,
}

impl ValueNet {
    pub fn new(input_dim: usize, rng: &mut NoiseSource, device: &Device) -> Self {
        ValueNet {
            hidden: orthogonal_linear(input_dim, HIDDEN, 2f64.sqrt(), rng, device),
            out: orthogonal_linear(HIDDEN, 1, 1.0, rng, device),
        }
    }

    /// `[n, input_dim] → [n]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<1> {
        self.out
            .forward(relu(self.hidden.forward(x)))
            .squeeze_dim(1)
    }
}

/// The GAIL discriminator (paper Fig. 4): 256 leaky-ReLU → 128 leaky-ReLU → sigmoid.
#[derive(Module, Debug)]
pub struct DiscriminatorNet {
    pub first: Linear,
    pub second: Linear,
    pub out: Linear,
}

/// Negative slope of the discriminator's leaky ReLUs.
pub const LEAKY_SLOPE: f64 = 0.2;

impl DiscriminatorNet {
    pub fn new(input_dim: usize, rng: &mut NoiseSource, device: &Device) -> Self {
        DiscriminatorNet {
            first: orthogonal_linear(input_dim, 256, 2f64.sqrt(), rng, device),
            second: orthogonal_linear(256, 128, 2f64.sqrt(), rng, device),
            out: orthogonal_linear(128, 1, 1.0, rng, device),
        }
    }

    /// Logits `[n]`; D = sigmoid(logit).
    pub fn logits(&self, x: Tensor<2>) -> Tensor<1> {
        let h = leaky_relu(self.first.forward(x), LEAKY_SLOPE);
        let h = leaky_relu(self.second.forward(h), LEAKY_SLOPE);
        self.out.forward(h).squeeze_dim(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orthogonal_init_has_orthonormal_columns_and_is_seeded() {
        let device = default_device();
        let mut rng = NoiseSource::new(5);
        let l = orthogonal_linear(6, 3, 2.0, &mut rng, &device);
        let w = to_vec(l.weight.val());
        for a in 0..3 {
            for b in 0..3 {
                let dot: f32 = (0..6).map(|i| w[i * 3 + a] * w[i * 3 + b]).sum();
                let expected = if a == b { 4.0 } else { 0.0 };
                assert!((dot - expected).abs() < 1e-5, "({a},{b}) {dot}");
            }
        }
        let again = orthogonal_linear(6, 3, 2.0, &mut NoiseSource::new(5), &device);
        assert_eq!(w, to_vec(again.weight.val()));
    }
}
