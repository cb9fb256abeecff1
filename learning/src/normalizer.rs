//! Running mean and variance of observations (Welford / Chan's parallel update), saved with
//! every checkpoint: a policy is only meaningful together with the statistics it was trained on.

use serde::{Deserialize, Serialize};

/// Normalised values are clipped to ±this many standard deviations (as in SB3's VecNormalize).
pub const CLIP: f64 = 10.0;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningNormalizer {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
    /// Smallest standard deviation each feature is divided by. A feature that barely varies
    /// (the tip height during a planar reach, a quantised joint at rest) would otherwise have
    /// its sensor noise blown up to ±10 and drown the features that matter.
    pub min_std: Vec<f64>,
}

impl RunningNormalizer {
    pub fn new(min_std: Vec<f64>) -> Self {
        let dim = min_std.len();
        RunningNormalizer {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            // A tiny prior count keeps the first update from dividing by zero.
            count: 1e-4,
            min_std,
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Adds a batch of rows.
    pub fn update<R: AsRef<[f32]>>(&mut self, rows: &[R]) {
        if rows.is_empty() {
            return;
        }
        let n = rows.len() as f64;
        for d in 0..self.dim() {
            let batch_mean = rows.iter().map(|r| r.as_ref()[d] as f64).sum::<f64>() / n;
            let batch_var = rows
                .iter()
                .map(|r| (r.as_ref()[d] as f64 - batch_mean).powi(2))
                .sum::<f64>()
                / n;
            let delta = batch_mean - self.mean[d];
            let total = self.count + n;
            let m2 =
                self.var[d] * self.count + batch_var * n + delta * delta * self.count * n / total;
            self.mean[d] += delta * n / total;
            self.var[d] = m2 / total;
        }
        self.count += n;
    }

    pub fn normalize(&self, x: &[f32]) -> Vec<f32> {
        x.iter()
            .enumerate()
            .map(|(d, v)| {
                let z =
                    (*v as f64 - self.mean[d]) / self.var[d].sqrt().max(self.min_std[d]).max(1e-8);
                z.clamp(-CLIP, CLIP) as f32
            })
            .collect()
    }

    pub fn validate(&self, expected_dim: usize) -> Result<(), String> {
        if self.mean.len() != expected_dim
            || self.var.len() != expected_dim
            || self.min_std.len() != expected_dim
        {
            return Err(format!(
                "normaliser has {} means and {} variances, the network expects {expected_dim}",
                self.mean.len(),
                self.var.len()
            ));
        }
        if !(self.count.is_finite() && self.count > 0.0)
            || self
                .mean
                .iter()
                .chain(&self.var)
                .chain(&self.min_std)
                .any(|v| !v.is_finite())
            || self.var.iter().any(|v| *v < 0.0)
        {
            return Err("normaliser statistics are not finite and non-negative".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_updates_equal_the_statistics_of_all_rows() {
        let rows: Vec<[f32; 2]> = (0..100)
            .map(|i| [i as f32, (i * i) as f32 * 0.01])
            .collect();
        let mut n = RunningNormalizer::new(vec![1e-3, 1e-3]);
        n.update(&rows[..37]);
        n.update(&rows[37..]);
        for d in 0..2 {
            let xs: Vec<f64> = rows.iter().map(|r| r[d] as f64).collect();
            let mean = xs.iter().sum::<f64>() / 100.0;
            let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 100.0;
            assert!((n.mean[d] - mean).abs() < 1e-3 * mean.abs().max(1.0));
            assert!((n.var[d] - var).abs() < 1e-3 * var, "{} vs {var}", n.var[d]);
        }
        let z = n.normalize(&[n.mean[0] as f32, 1e9]);
        assert!(z[0].abs() < 1e-4);
        assert_eq!(z[1], CLIP as f32);
        // A constant feature is divided by its floor, not by its zero variance.
        let mut c = RunningNormalizer::new(vec![0.5]);
        c.update(&[[2.0f32], [2.0]]);
        assert!((c.normalize(&[3.0])[0] - 2.0).abs() < 1e-3);
    }
}
