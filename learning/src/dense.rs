//! The arithmetic of the one-hidden-layer nets (inputs → 256 ReLU → a few outputs), written
//! out without a tensor library, shared by the hand-written learners: PPO's
//! ([`crate::ppo_pass`]) and DDPG's ([`crate::ddpg_pass`]). A hidden layer's forward pass, an
//! output layer, the backward pass through both, and Adam.
//!
//! How it is fast: the two matrix products that carry most of the work (the hidden layers'
//! forward pass and their weight gradients) keep a tile of six rows × sixteen units of sums in
//! registers while they stream the inputs, and the hidden layers are stored tile by tile so
//! that the backward pass reads contiguous memory. How it stays exact: no tiling changes the
//! order of any sum (each runs over inputs or samples in their order), no multiply–add is
//! fused, so the bits do not depend on the CPU's lane count (AVX2 and SSE2 builds are tested
//! equal by each learner's tests). Every function here is `#[inline(always)]`: each learner
//! compiles it into its own AVX2 and portable entry points.
//!
//! Layouts are burn's: a linear layer's weight is `[d_in][d_out]`, row-major; `IN` is a
//! layer's input width, `OUTS` an output layer's width.

use crate::nets::HIDDEN;

/// Hidden units per tile: two 8-lane vectors. A hidden layer is stored tile by tile
/// (`[HIDDEN / TILE][n][TILE]`), so the backward pass walks one tile's samples through
/// contiguous memory that stays in the L1 cache.
pub(crate) const TILE: usize = 16;
pub(crate) const TILES: usize = HIDDEN / TILE;
pub(crate) const LANES: usize = 8;
/// Samples (forward) or inputs (weight gradient) sharing one load of a tile of weights or
/// gradients: six rows of two vectors of sums, the tile's two vectors and a broadcast fill
/// fifteen of the sixteen AVX registers, so that no operand is reloaded.
const ROWS: usize = 6;
const _: () = assert!(HIDDEN % TILE == 0);

/// Where sample `s`'s part of tile `t` lies in a tile-major hidden layer of `n` samples.
#[inline(always)]
pub(crate) fn tile_at(t: usize, s: usize, n: usize) -> usize {
    (t * n + s) * TILE
}

/// `relu(x·W + b)` for every row of `x` (`[n][IN]`) into `out`, tile-major. Each unit's
/// sum starts from its bias and adds the inputs in input order, whatever the tiling.
#[inline(always)]
pub(crate) fn hidden_layer<const IN: usize>(x: &[f32], w: &[f32], b: &[f32], out: &mut [f32]) {
    let n = x.len() / IN;
    for t in 0..TILES {
        let mut s = 0;
        while s + ROWS <= n {
            hidden_tile::<ROWS, IN>(x, w, b, t, s, n, out);
            s += ROWS;
        }
        while s + ROWS / 2 <= n {
            hidden_tile::<{ ROWS / 2 }, IN>(x, w, b, t, s, n, out);
            s += ROWS / 2;
        }
        while s < n {
            hidden_tile::<1, IN>(x, w, b, t, s, n, out);
            s += 1;
        }
    }
}

/// Tile `t` of samples `s..s + R` of [`hidden_layer`], summed in registers.
#[inline(always)]
fn hidden_tile<const R: usize, const IN: usize>(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    t: usize,
    s: usize,
    n: usize,
    out: &mut [f32],
) {
    let bias: &[f32; TILE] = b[t * TILE..(t + 1) * TILE].try_into().unwrap();
    let mut acc = [*bias; R];
    // The rows sliced once, so that the loop below needs no bounds checks.
    let rows: [&[f32; IN]; R] =
        std::array::from_fn(|r| x[(s + r) * IN..(s + r + 1) * IN].try_into().unwrap());
    for i in 0..IN {
        let w: [f32; TILE] = w[i * HIDDEN + t * TILE..i * HIDDEN + (t + 1) * TILE]
            .try_into()
            .unwrap();
        for (r, acc) in acc.iter_mut().enumerate() {
            let xi = rows[r][i];
            for k in 0..TILE {
                acc[k] += xi * w[k];
            }
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        let h = &mut out[tile_at(t, s + r, n)..tile_at(t, s + r, n) + TILE];
        for k in 0..TILE {
            h[k] = acc[k].max(0.0);
        }
    }
}

/// The output layer `b + h·W` for sample `s` of a tile-major `h` (`w` transposed, one row
/// of `HIDDEN` per output). Each output sums in eight running sums (one vector) combined at
/// the end: a fixed order, so the same bits on every lane count.
#[inline(always)]
pub(crate) fn output_layer<const OUTS: usize>(
    h: &[f32],
    s: usize,
    n: usize,
    w: &[[f32; HIDDEN]; OUTS],
    b: &[f32],
) -> [f32; OUTS] {
    let mut acc = [[0f32; LANES]; OUTS];
    for t in 0..TILES {
        let h: &[f32; TILE] = h[tile_at(t, s, n)..tile_at(t, s, n) + TILE]
            .try_into()
            .unwrap();
        for v in (0..TILE).step_by(LANES) {
            for j in 0..OUTS {
                for k in 0..LANES {
                    acc[j][k] += h[v + k] * w[j][t * TILE + v + k];
                }
            }
        }
    }
    let mut out = [0f32; OUTS];
    for j in 0..OUTS {
        out[j] = b[j] + lane_sum(acc[j]);
    }
    out
}

/// The eight lanes of a running sum, combined in one fixed order.
#[inline(always)]
pub(crate) fn lane_sum(acc: [f32; LANES]) -> f32 {
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// The output layer's `[HIDDEN][OUTS]` weight as `OUTS` rows of `HIDDEN`, so that the loops
/// over the hidden units run along contiguous memory.
#[inline(always)]
pub(crate) fn transposed<const OUTS: usize>(w: &[f32]) -> [[f32; HIDDEN]; OUTS] {
    let mut t = [[0f32; HIDDEN]; OUTS];
    for o in 0..HIDDEN {
        for j in 0..OUTS {
            t[j][o] = w[o * OUTS + j];
        }
    }
    t
}

/// A whole net's forward pass for every row of `x` (`[n][IN]`): its hidden layer into `h`
/// (tile-major, kept for the backward pass) and its outputs into `out` (`[n][OUTS]`).
#[inline(always)]
pub(crate) fn forward<const IN: usize, const OUTS: usize>(
    x: &[f32],
    hidden: (&[f32], &[f32]),
    output: (&[f32], &[f32]),
    h: &mut Vec<f32>,
    out: &mut Vec<f32>,
) {
    let n = x.len() / IN;
    assert_eq!(x.len(), n * IN, "input rows");
    h.resize(n * HIDDEN, 0.0);
    out.resize(n * OUTS, 0.0);
    hidden_layer::<IN>(x, hidden.0, hidden.1, h);
    let w = transposed::<OUTS>(output.0);
    for s in 0..n {
        out[s * OUTS..(s + 1) * OUTS].copy_from_slice(&output_layer(h, s, n, &w, output.1));
    }
}

/// The largest difference between `a` and `b`, relative to `a`'s largest magnitude (for
/// comparing a hand-written pass with burn's).
#[cfg(test)]
pub(crate) fn relative_difference(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter().zip(b).fold(0f32, |m, (a, b)| m.max((a - b).abs())) / scale
}

/// Where [`backward_layers`] writes one net's four gradients.
pub(crate) struct OutputGradients<'a> {
    pub w: &'a mut [f32],
    pub b: &'a mut [f32],
    pub hidden_w: &'a mut [f32],
    pub hidden_b: &'a mut [f32],
}

/// Gradients of a hidden ReLU layer (tile-major `h`) and an output layer of width `OUTS`
/// (weight `[HIDDEN][OUTS]`) from the loss's gradient `d_out` (`[n][OUTS]`) at the output.
/// `d_hidden` holds one tile's gradient at the hidden units (`[n][TILE]`) at a time. Every sum
/// runs over the samples in sample order, so the tiling does not change a bit.
#[inline(always)]
pub(crate) fn backward_layers<const OUTS: usize, const IN: usize>(
    x: &[f32],
    h: &[f32],
    d_out: &[f32],
    out_w: &[f32],
    d_hidden: &mut [f32],
    grads: OutputGradients,
) {
    let n = d_out.len() / OUTS;
    let out_w = transposed::<OUTS>(out_w);
    let mut b = [0f32; OUTS];
    for s in 0..n {
        for j in 0..OUTS {
            b[j] += d_out[s * OUTS + j];
        }
    }
    grads.b.copy_from_slice(&b);
    for t in 0..TILES {
        // The output layer's weight gradient and the gradient at this tile's hidden units,
        // one vector of units at a time so that its sums stay in registers.
        for v in (0..TILE).step_by(LANES) {
            let unit = t * TILE + v;
            let mut w = [[0f32; LANES]; OUTS];
            for j in 0..OUTS {
                w[j].copy_from_slice(&out_w[j][unit..unit + LANES]);
            }
            let mut grad_w = [[0f32; LANES]; OUTS];
            let mut grad_b = [0f32; LANES];
            // Zipped rows, so that the loop carries no bounds checks.
            let rows = d_out
                .chunks_exact(OUTS)
                .zip(h[tile_at(t, 0, n)..tile_at(t, n, n)].chunks_exact(TILE))
                .zip(d_hidden.chunks_exact_mut(TILE));
            for ((d, h), d_hidden) in rows {
                let d: &[f32; OUTS] = d.try_into().unwrap();
                let h: &[f32; LANES] = h[v..v + LANES].try_into().unwrap();
                let mut dh = [0f32; LANES];
                for j in 0..OUTS {
                    for k in 0..LANES {
                        grad_w[j][k] += h[k] * d[j];
                        dh[k] += d[j] * w[j][k];
                    }
                }
                // ReLU: the gradient passes where the unit was active.
                for k in 0..LANES {
                    dh[k] = if h[k] > 0.0 { dh[k] } else { 0.0 };
                    grad_b[k] += dh[k];
                }
                d_hidden[v..v + LANES].copy_from_slice(&dh);
            }
            for k in 0..LANES {
                for j in 0..OUTS {
                    grads.w[(unit + k) * OUTS + j] = grad_w[j][k];
                }
            }
            grads.hidden_b[unit..unit + LANES].copy_from_slice(&grad_b);
        }
        // The hidden layer's weights for this tile: `ROWS` inputs at a time share each load
        // of the tile's gradient.
        let mut i = 0;
        while i + ROWS <= IN {
            hidden_weight_gradient::<ROWS, IN>(x, d_hidden, t, i, n, grads.hidden_w);
            i += ROWS;
        }
        while i + ROWS / 2 <= IN {
            hidden_weight_gradient::<{ ROWS / 2 }, IN>(x, d_hidden, t, i, n, grads.hidden_w);
            i += ROWS / 2;
        }
        while i < IN {
            hidden_weight_gradient::<1, IN>(x, d_hidden, t, i, n, grads.hidden_w);
            i += 1;
        }
    }
}

/// `Σ_s x[s][i..i + R] · d_hidden[s]` for tile `t` of the hidden weight's gradient.
#[inline(always)]
fn hidden_weight_gradient<const R: usize, const IN: usize>(
    x: &[f32],
    d_hidden: &[f32],
    t: usize,
    i: usize,
    n: usize,
    hidden_w: &mut [f32],
) {
    assert!(i + R <= IN && x.len() == n * IN && d_hidden.len() >= n * TILE);
    let mut acc = [[0f32; TILE]; R];
    // Zipped rows, so that the loop carries no bounds checks.
    for (dh, row) in d_hidden.chunks_exact(TILE).zip(x.chunks_exact(IN)) {
        let dh: [f32; TILE] = dh.try_into().unwrap();
        let row: &[f32; IN] = row.try_into().unwrap();
        for (r, acc) in acc.iter_mut().enumerate() {
            let xi = row[i + r];
            for k in 0..TILE {
                acc[k] += xi * dh[k];
            }
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        let row = (i + r) * HIDDEN + t * TILE;
        hidden_w[row..row + TILE].copy_from_slice(acc);
    }
}

/// `Σ g²` in eight running sums combined in a fixed order (one dependent add per element
/// would leave the adder waiting on itself).
#[inline(always)]
fn squared_norm(g: &[f32]) -> f32 {
    let mut acc = [0f32; LANES];
    let mut chunks = g.chunks_exact(LANES);
    for c in &mut chunks {
        for k in 0..LANES {
            acc[k] += c[k] * c[k];
        }
    }
    for (k, g) in chunks.remainder().iter().enumerate() {
        acc[k] += g * g;
    }
    lane_sum(acc)
}

/// Adam (β1 0.9, β2 0.999, ε as given, burn's form of the bias correction) over `N` tensors,
/// after per-tensor gradient-norm clipping where a maximum norm is given: burn's
/// `AdamConfig::new().with_epsilon(ε)`, with `.with_grad_clipping(Some(Norm(max)))` or without.
pub(crate) struct Adam<const N: usize> {
    epsilon: f32,
    max_grad_norm: Option<f32>,
    time: i32,
    moment_1: [Vec<f32>; N],
    moment_2: [Vec<f32>; N],
}

const BETA_1: f32 = 0.9;
const BETA_2: f32 = 0.999;

impl<const N: usize> Adam<N> {
    /// Moments of zero for tensors of `sizes` elements.
    pub(crate) fn new(sizes: [usize; N], epsilon: f32, max_grad_norm: Option<f32>) -> Self {
        Adam {
            epsilon,
            max_grad_norm,
            time: 0,
            moment_1: sizes.map(|n| vec![0.0; n]),
            moment_2: sizes.map(|n| vec![0.0; n]),
        }
    }

    /// One step of `lr` on `weights` along `grads` (clipped in place where clipping is on).
    /// Inlined into the caller's AVX2 or portable entry point, as the kernels above are.
    #[inline(always)]
    pub(crate) fn step(&mut self, lr: f64, weights: [&mut Vec<f32>; N], grads: [&mut Vec<f32>; N]) {
        self.time += 1;
        let bias_correction2_sqrt = (1.0 - BETA_2.powi(self.time)).sqrt();
        let combined = bias_correction2_sqrt / (1.0 - BETA_1.powi(self.time));
        let eps = self.epsilon * bias_correction2_sqrt;
        let lr = lr as f32;
        let tensors = weights
            .into_iter()
            .zip(grads)
            .zip(self.moment_1.iter_mut().zip(self.moment_2.iter_mut()));
        for ((w, g), (m1, m2)) in tensors {
            assert!(w.len() == g.len() && g.len() == m1.len(), "tensor sizes");
            // Trick: gradient clipping, per tensor (PPO's; DDPG has none).
            if let Some(max) = self.max_grad_norm {
                let norm = squared_norm(g).sqrt();
                let coef = (max / (norm + f32::MIN_POSITIVE)).min(1.0);
                for g in g.iter_mut() {
                    *g *= coef;
                }
            }
            for (((w, g), m1), m2) in w
                .iter_mut()
                .zip(g.iter())
                .zip(m1.iter_mut())
                .zip(m2.iter_mut())
            {
                *m1 = *m1 * BETA_1 + *g * (1.0 - BETA_1);
                *m2 = *m2 * BETA_2 + *g * *g * (1.0 - BETA_2);
                *w -= (*m1 * combined) / (m2.sqrt() + eps) * lr;
            }
        }
    }

    /// Steps taken.
    #[cfg(test)]
    pub(crate) fn time(&self) -> i32 {
        self.time
    }
}
