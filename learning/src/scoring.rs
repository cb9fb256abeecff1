//! The scoring API the station uses (paper §IV-D, eq. 6): `D_w(τ)`, the mean of the
//! discriminator over a (partial) trajectory's pairs, and the live score
//! `Score = c5·D_w(τ) − c6·Time` with the instructor's weights.
//!
//! Pairs are built exactly as in training ([`crate::gail::transitions_of`]): measured joints
//! at the 50 ms control period, the action being the motion over the next period. A recording
//! at another period (any multiple of 1 ms, rig-model.md §4) is resampled onto that grid.
//!
//! The forward pass is plain Rust on weights copied out of the burn module once: scoring one
//! sample is a 25→256→128→1 product, a few tens of microseconds, without tensor overhead, and
//! the station does not need a burn device at all for it.

use serde::{Deserialize, Serialize};
use twin::board::{CONTROL_PERIOD, TargetId};
use twin::joints::JointVector;
use twin::measurement::Measurement;
use twin::trajectory::Trajectory;

use crate::env::{ACT_DIM, OBS_DIM, Pair};
use crate::gail::{Discriminator, transitions_of};
use crate::nets::{LEAKY_SLOPE, to_vec};
use crate::normalizer::RunningNormalizer;

const INPUT: usize = OBS_DIM + ACT_DIM;

/// One dense layer in burn's `[in][out]` layout: the forward pass adds `x_i · row_i` into the
/// outputs for each input, a loop over independent outputs that the compiler vectorises.
#[derive(Clone, Debug)]
struct Dense {
    outputs: usize,
    weights: Vec<f32>,
    bias: Vec<f32>,
}

impl Dense {
    fn from_linear(l: &burn::nn::Linear) -> Self {
        let weights = to_vec(l.weight.val()); // [in, out], row-major
        let bias = l.bias.as_ref().map(|b| to_vec(b.val())).unwrap_or_default();
        Dense {
            outputs: bias.len(),
            weights,
            bias,
        }
    }

    fn forward(&self, x: &[f32], out: &mut Vec<f32>) {
        out.clear();
        out.extend_from_slice(&self.bias);
        for (xi, row) in x.iter().zip(self.weights.chunks_exact(self.outputs)) {
            for (o, w) in out.iter_mut().zip(row) {
                *o += xi * w;
            }
        }
    }
}

fn leaky(x: &mut [f32]) {
    for v in x {
        if *v < 0.0 {
            *v *= LEAKY_SLOPE as f32;
        }
    }
}

/// A recorded trajectory's score inputs.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrajectoryScore {
    /// `D_w(τ)`, in [0, 1].
    pub d_w: f64,
    /// The trajectory's duration.
    pub time_s: f64,
    /// Pairs scored (control periods with a successor).
    pub pairs: usize,
}

impl TrajectoryScore {
    /// Eq. (6): `c5·D_w(τ) − c6·Time`.
    pub fn live_score(&self, c5: f64, c6: f64) -> f64 {
        live_score(self.d_w, self.time_s, c5, c6)
    }
}

/// Eq. (6): `c5·D_w − c6·Time`.
pub fn live_score(d_w: f64, time_s: f64, c5: f64, c6: f64) -> f64 {
    c5 * d_w - c6 * time_s
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScoreError {
    #[error("the recording is shorter than two control periods ({0:.3} s); nothing to score")]
    TooShort(f64),
}

/// The discriminator as a plain-Rust scorer.
#[derive(Clone, Debug)]
pub struct Scorer {
    normalizer: RunningNormalizer,
    layers: [Dense; 3],
}

impl Scorer {
    pub fn new(d: &Discriminator) -> Self {
        Scorer {
            normalizer: d.normalizer.clone(),
            layers: [
                Dense::from_linear(&d.net.first),
                Dense::from_linear(&d.net.second),
                Dense::from_linear(&d.net.out),
            ],
        }
    }

    /// `D_w(s, a)` for one pair.
    pub fn score(&self, pair: &Pair) -> f64 {
        let mut x = self.normalizer.normalize(&pair.0);
        x.extend(pair.1.iter().map(|v| v.clamp(-1.0, 1.0)));
        debug_assert_eq!(x.len(), INPUT);
        let (mut h1, mut h2, mut out) = (Vec::new(), Vec::new(), Vec::new());
        self.layers[0].forward(&x, &mut h1);
        leaky(&mut h1);
        self.layers[1].forward(&h1, &mut h2);
        leaky(&mut h2);
        self.layers[2].forward(&h2, &mut out);
        1.0 / (1.0 + (-(out[0] as f64)).exp())
    }

    /// `D_w(τ)` of joint positions sampled at the control period: the mean of
    /// [`Scorer::step_scores`], summed in step order (the same number whichever way it is
    /// asked for).
    pub fn d_w(&self, positions: &[JointVector], target: TargetId) -> Option<f64> {
        mean_in_order(&self.step_scores(positions, target))
    }

    /// The discriminator's score of each control step, step `i` being the motion from
    /// `positions[i]` to `positions[i + 1]` (what [`Scorer::d_w`] averages).
    pub fn step_scores(&self, positions: &[JointVector], target: TargetId) -> Vec<f64> {
        transitions_of(positions, target)
            .iter()
            .map(|p| self.score(p))
            .collect()
    }

    /// Scores a recording in the measurement format (any uniform period).
    pub fn score_measurement(
        &self,
        m: &Measurement,
        target: TargetId,
    ) -> Result<TrajectoryScore, ScoreError> {
        let positions = resample_to_control_period(&Trajectory::from_measurement(m));
        let time_s = (m.len().saturating_sub(1)) as f64 * m.period;
        let pairs = positions.len().saturating_sub(1);
        match self.d_w(&positions, target) {
            Some(d_w) => Ok(TrajectoryScore { d_w, time_s, pairs }),
            None => Err(ScoreError::TooShort(time_s)),
        }
    }
}

/// The mean of `scores`, summed first to last (None when empty).
pub fn mean_in_order(scores: &[f64]) -> Option<f64> {
    (!scores.is_empty()).then(|| scores.iter().sum::<f64>() / scores.len() as f64)
}

/// Joint positions at `t = 0, 50 ms, 100 ms, …` within the trajectory.
pub fn resample_to_control_period(t: &Trajectory) -> Vec<JointVector> {
    if t.is_empty() {
        return Vec::new();
    }
    let n = (t.duration() / CONTROL_PERIOD + 1e-9).floor() as usize + 1;
    (0..n)
        .map(|i| t.sample(i as f64 * CONTROL_PERIOD))
        .collect()
}

/// `D_w` of an attempt in progress: push the measured joints at every control tick; each push
/// scores one new pair (the previous tick's state and the motion since), so the cost per tick
/// is one forward pass whatever the attempt's length. It holds no reference to the scorer, so
/// it can live in the station's state beside it.
#[derive(Clone, Debug)]
pub struct LiveScore {
    target: TargetId,
    positions: Vec<JointVector>,
    sum: f64,
    /// Each step's score, in order (the debrief shows where the score was lost).
    steps: Vec<f64>,
}

impl LiveScore {
    pub fn new(target: TargetId) -> Self {
        LiveScore {
            target,
            positions: Vec::new(),
            sum: 0.0,
            steps: Vec::new(),
        }
    }

    pub fn target(&self) -> TargetId {
        self.target
    }

    /// Adds the joints measured at the next control tick; returns `D_w` so far.
    pub fn push(&mut self, scorer: &Scorer, q: JointVector) -> Option<f64> {
        self.positions.push(q);
        let n = self.positions.len();
        if n >= 2 {
            // The pair for step n − 2 needs positions n − 3 (for the rate), n − 2 and n − 1.
            let window = &self.positions[n.saturating_sub(3)..];
            let pairs = transitions_of(window, self.target);
            let mut pair = *pairs.last().expect("two positions give a pair");
            // `transitions_of` numbers steps from the window start; the time feature must
            // count from the attempt's start.
            pair.0[OBS_DIM - 1] = crate::env::time_remaining(n - 2);
            let step = scorer.score(&pair);
            self.sum += step;
            self.steps.push(step);
        }
        self.d_w()
    }

    /// The mean so far (None before the first pair).
    pub fn d_w(&self) -> Option<f64> {
        let pairs = self.positions.len().saturating_sub(1);
        (pairs > 0).then(|| self.sum / pairs as f64)
    }

    /// Each step's score so far (their mean, summed in order, is [`LiveScore::d_w`]).
    pub fn step_scores(&self) -> &[f64] {
        &self.steps
    }

    /// The joints pushed so far, one per control tick.
    pub fn positions(&self) -> &[JointVector] {
        &self.positions
    }

    pub fn elapsed_s(&self) -> f64 {
        self.positions.len().saturating_sub(1) as f64 * CONTROL_PERIOD
    }

    /// Eq. (6) for the attempt so far.
    pub fn live_score(&self, c5: f64, c6: f64) -> Option<f64> {
        self.d_w().map(|d| live_score(d, self.elapsed_s(), c5, c6))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, evaluate};
    use crate::experts::{ExpertStyle, demonstrate};
    use crate::gail::transitions;

    fn setup() -> (Discriminator, crate::env::Episode) {
        let config = EnvConfig::nominal(
            twin::true_model::default_true_model(),
            TargetId::new(6).unwrap(),
        );
        let demo = demonstrate(&config, ExpertStyle::Brisk, 1).episode;
        let other = evaluate(&config, |_, t| [0.7, 0.2, -0.1, (t as f64 * 0.3).sin()]);
        let e = transitions(&[&demo]);
        let g = transitions(&[&other]);
        let mut d = Discriminator::for_demonstrations(2, &e);
        d.train(&g, &e, 40, 32, 1e-3, 2);
        (d, demo)
    }

    #[test]
    fn the_plain_rust_scorer_agrees_with_the_burn_discriminator() {
        let (d, demo) = setup();
        let pairs = transitions(&[&demo]);
        let scorer = Scorer::new(&d);
        for (p, burn) in pairs.iter().zip(d.scores(&pairs)) {
            assert!(
                (scorer.score(p) - burn).abs() < 1e-5,
                "{} vs {burn}",
                scorer.score(p)
            );
        }
        let whole = scorer.d_w(&demo.positions, demo.target).unwrap();
        assert!((whole - d.trajectory_score(&pairs)).abs() < 1e-5);
    }

    #[test]
    fn live_scoring_tick_by_tick_equals_scoring_the_whole_attempt() {
        let (d, demo) = setup();
        let scorer = Scorer::new(&d);
        let mut live = LiveScore::new(demo.target);
        assert_eq!(live.push(&scorer, demo.positions[0]), None);
        let mut last = None;
        for q in &demo.positions[1..] {
            last = live.push(&scorer, *q);
        }
        let whole = scorer.d_w(&demo.positions, demo.target).unwrap();
        assert!((last.unwrap() - whole).abs() < 1e-9);
        assert!((live.elapsed_s() - 2.0).abs() < 1e-9);
        // The steps the debrief shows average to the very D_w shown, to the bit.
        assert_eq!(mean_in_order(live.step_scores()), last);
        let steps = scorer.step_scores(&demo.positions, demo.target);
        assert_eq!(steps.len(), live.step_scores().len());
        for (a, b) in steps.iter().zip(live.step_scores()) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
        assert_eq!(mean_in_order(&steps), Some(whole));
        let s = live.live_score(10.0, 0.5).unwrap();
        assert!((s - (10.0 * whole - 0.5 * 2.0)).abs() < 1e-9);
    }

    #[test]
    fn a_recording_at_10_ms_scores_like_the_same_motion_at_50_ms() {
        let (d, demo) = setup();
        let scorer = Scorer::new(&d);
        // Linear interpolation of the 50 ms samples onto a 10 ms grid: the 50 ms points are
        // kept exactly, so resampling must give back the same pairs.
        let coarse = demo.to_trajectory();
        let n = (coarse.duration() / 0.01).round() as usize + 1;
        let fine: Vec<JointVector> = (0..n).map(|i| coarse.sample(i as f64 * 0.01)).collect();
        let m = Measurement::new(0.01, vec![[0.0; 4]; n], fine);
        let s = scorer.score_measurement(&m, demo.target).unwrap();
        let direct = scorer.d_w(&demo.positions, demo.target).unwrap();
        assert!((s.d_w - direct).abs() < 1e-6, "{} vs {direct}", s.d_w);
        assert!((s.time_s - 2.0).abs() < 1e-9);
        assert_eq!(s.pairs, 40);
        let short = Measurement::new(0.01, vec![[0.0; 4]; 3], vec![[0.0, 0.0, 0.28, 0.0]; 3]);
        assert_eq!(
            scorer.score_measurement(&short, demo.target),
            Err(ScoreError::TooShort(0.02))
        );
    }
}
