//! Whether a model explains a joint, judged against the measurement itself: the error a
//! perfect model would still have (the noise floor), and whether what is left is white.
//! And whether a fitted candidate is physically plausible: a candidate the data cannot pin
//! down, or one that explains the data with an absurd parameter, is never significant.

use crate::candidate::Candidate;
use crate::compare::{ON_GRID_SPREAD, spread_about_grid};
use crate::fit::{FittedParameter, JointData, JointFit, estimate_resolution, grid_coherence};
use crate::force::ForceDiagnostics;
use twin::actuator::EffectKind;
use twin::joints::Joint;

/// A joint is explained when its validation error is at most this many noise floors...
pub const EXPLAINED_FLOOR_FACTOR: f64 = 2.0;
/// ...and at most this many of the residual's first [`WHITENESS_LAGS`] autocorrelations lie
/// outside the 99 % band of white noise (one in a hundred would by chance).
pub const WHITENESS_LAGS_ALLOWED: usize = 1;
pub const WHITENESS_LAGS: usize = 20;
/// A fitted parameter whose standard error exceeds this fraction of its value is not
/// identified by the data.
pub const MAX_RELATIVE_STD_ERROR: f64 = 1.0;
/// A candidate removing more than this share of a joint's error is named by an
/// *unexplained* verdict, with what kept it from being significant.
pub const BLOCKED_CANDIDATE_SHARE: f64 = 0.5;
/// An acceleration parameter larger than this many times the joint's largest measured
/// acceleration is absurd for it.
const ABSURD_ACCELERATION_FACTOR: f64 = 100.0;

/// The measurement noise a perfect model would leave on one joint, joint units (an RMSE).
/// Positions on an encoder's grid (every change a multiple of the step `r` read off the data)
/// carry its rounding, `r/√12`. Otherwise the high-frequency part of the positions is the
/// noise (and at least that rounding, where the data shows a step): the fourth difference `x[i-2] − 4x[i-1] + 6x[i] − 4x[i+1] + x[i+2]` cancels any
/// motion up to a cubic in time (so the motion's own curvature stays out) and has variance
/// 70σ² for white noise of σ; its median absolute value (robust to the kinks at command
/// reversals) gives σ.
/// The changes' coherence with a step (see `grid_coherence`) above which the step is real.
const GRID_CREDIBLE: f64 = 0.3;

pub fn noise_floor(measured: &[f64]) -> f64 {
    // The first 2000 samples show the step as well as all of them (and cost a third).
    let r = estimate_resolution(&measured[..measured.len().min(2000)]);
    let changes: Vec<f64> = measured.windows(2).map(|w| w[1] - w[0]).collect();
    // On the grid, and moving across it: changes far below the step are multiples of any
    // step (zero), so a joint that only jitters would otherwise seem to sit on a coarse grid.
    let on_grid = r > 1e-9
        && !changes.is_empty()
        && changes
            .iter()
            .filter(|d| ((*d / r) - (*d / r).round()).abs() < 0.01)
            .count()
            >= changes.len() * 95 / 100
        && changes.iter().filter(|d| d.abs() >= 0.5 * r).count() >= changes.len() / 10
        // ...and the positions themselves on it: changes that are nearly constant (a joint
        // at a steady speed) are near multiples of many steps; the positions they add up to
        // drift off any grid but the true one.
        && {
            let head = &measured[..measured.len().min(2000)];
            head.iter()
                .filter(|q| {
                    let k = (*q - head[0]) / r;
                    (k - k.round()).abs() < 0.05
                })
                .count()
                >= head.len() * 9 / 10
        };
    if on_grid {
        return r / 12f64.sqrt();
    }
    let mut d4: Vec<f64> = measured
        .windows(5)
        .map(|w| (w[0] - 4.0 * w[1] + 6.0 * w[2] - 4.0 * w[3] + w[4]).abs())
        .collect();
    if d4.is_empty() {
        return r / 12f64.sqrt();
    }
    d4.sort_by(f64::total_cmp);
    // For a Gaussian, σ = 1.4826·MAD. Resampled encoder data (a log interpolated onto a
    // uniform grid) is smoothed by the interpolation but still carries the rounding of the
    // step the data shows.
    // The step counts only where the changes do line up with it: on smooth data the search
    // returns a step that means nothing.
    let sigma = 1.4826 * d4[d4.len() / 2] / 70f64.sqrt();
    if grid_coherence(&changes, r) >= GRID_CREDIBLE {
        // Positions on the grid plus noise (rounded, then disturbed): a model that knows the
        // grid leaves only the noise, their spread about the nearest grid point, however
        // much rounding a model without it leaves (the fourth difference counts that as
        // noise where the joint crosses steps quickly). Positions spread across the grid (a
        // log interpolated between its steps) carry the rounding, r/√12.
        let rounding = r / 12f64.sqrt();
        let about = spread_about_grid(measured, r, grid_phase(measured, r));
        if about < ON_GRID_SPREAD * rounding {
            about
        } else {
            sigma.max(rounding)
        }
    } else {
        sigma
    }
}

/// The phase of the grid of step `r` the positions sit on: their circular mean in cells.
fn grid_phase(measured: &[f64], r: f64) -> f64 {
    let (mut c, mut s) = (0.0, 0.0);
    for &q in measured {
        let (sin, cos) = (std::f64::consts::TAU * q / r).sin_cos();
        c += cos;
        s += sin;
    }
    s.atan2(c) / std::f64::consts::TAU
}

/// The residual's autocorrelation at lags 1..=[`WHITENESS_LAGS`] against the 99 % band of
/// white noise, ±2.576/√N (MATLAB's `resid` draws the same band).
#[derive(Clone, Debug, PartialEq)]
pub struct Whiteness {
    /// `(lag in samples, autocorrelation)`.
    pub autocorrelation: Vec<(usize, f64)>,
    pub band: f64,
    pub lags_outside: usize,
}

impl Whiteness {
    pub fn of(residual: &[f64]) -> Self {
        let n = residual.len();
        let mean = residual.iter().sum::<f64>() / n.max(1) as f64;
        let centred: Vec<f64> = residual.iter().map(|r| r - mean).collect();
        let variance = centred.iter().map(|r| r * r).sum::<f64>();
        let autocorrelation: Vec<(usize, f64)> = (1..=WHITENESS_LAGS.min(n.saturating_sub(1)))
            .map(|lag| {
                let c: f64 = centred[lag..]
                    .iter()
                    .zip(&centred)
                    .map(|(a, b)| a * b)
                    .sum();
                (lag, if variance > 0.0 { c / variance } else { 0.0 })
            })
            .collect();
        let band = 2.576 / (n.max(1) as f64).sqrt();
        let lags_outside = autocorrelation
            .iter()
            .filter(|(_, r)| r.abs() > band)
            .count();
        Whiteness {
            autocorrelation,
            band,
            lags_outside,
        }
    }

    pub fn is_white(&self) -> bool {
        self.lags_outside <= WHITENESS_LAGS_ALLOWED
    }
}

/// A joint commanded by goal positions that ran away from its goal while the goal held: the
/// drive gave way. A position servo that is still pushing closes a gap to a goal that stands
/// still; one that cuts its torque (overload or thermal protection) or slips (a clutch, a
/// gear) opens it instead, and no term of §3 does that while the command holds.
#[derive(Clone, Debug, PartialEq)]
pub struct GaveWay {
    /// When the run-away began, s from the start of the recording.
    pub start: f64,
    /// How long it took to reach its largest gap, s.
    pub duration: f64,
    /// How far the joint moved meanwhile, and the goal (joint units, signed).
    pub moved: f64,
    pub goal_moved: f64,
    /// The mean gap to the goal from then on, and over how long (until the joint comes back
    /// within half of it, or the recording ends).
    pub gap_after: f64,
    pub held_for: f64,
    pub until_the_end: bool,
}

/// How far the values spread, largest minus smallest (0 for none).
fn span(xs: &[f64]) -> f64 {
    let (lo, hi) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    (hi - lo).max(0.0)
}

/// The window over which a run-away is judged, s.
const GAVE_WAY_WINDOW: f64 = 0.3;
/// How far the joint must move away from its goal within the window, as a fraction of the
/// range its goals span.
const GAVE_WAY_FRACTION: f64 = 0.15;

/// The first place where `positions` ran away from `goals` (sampled every `period` s): within
/// [`GAVE_WAY_WINDOW`] the joint moves away from its goal by [`GAVE_WAY_FRACTION`] of the
/// goals' range, the goal meanwhile moving at most a quarter as far, and the gap does not
/// close again within the next window.
pub fn gave_way(positions: &[f64], goals: &[f64], period: f64) -> Option<GaveWay> {
    let n = (GAVE_WAY_WINDOW / period).round().max(1.0) as usize;
    let len = positions.len().min(goals.len());
    if len <= n {
        return None;
    }
    let threshold = GAVE_WAY_FRACTION * span(&goals[..len]);
    if !(threshold > 0.0) {
        return None;
    }
    let gap = |k: usize| goals[k] - positions[k];
    let start = (0..len - n).find(|&i| {
        let j = i + n;
        let moved = positions[j] - positions[i];
        let widened = gap(j).abs() - gap(i).abs();
        // The mean gap over the next window, only where the cheaper tests pass.
        let mean_gap_after = || {
            let after = j..len.min(j + n);
            after.clone().map(|k| gap(k).abs()).sum::<f64>() / after.len() as f64
        };
        moved.abs() >= threshold
            && widened >= threshold
            && (goals[j] - goals[i]).abs() <= moved.abs() / 4.0
            // Away from the goal, not towards it.
            && moved * gap(j) < 0.0
            && mean_gap_after() >= 0.75 * gap(j).abs()
    })?;
    // The largest gap within three windows of the start.
    let widest = (start..len.min(start + 3 * n))
        .max_by(|&a, &b| gap(a).abs().total_cmp(&gap(b).abs()))
        .expect("a window");
    let held = (widest..len)
        .position(|k| gap(k).abs() < 0.5 * gap(widest).abs())
        .unwrap_or(len - widest);
    let gap_after = (widest..widest + held).map(|k| gap(k).abs()).sum::<f64>() / held as f64;
    Some(GaveWay {
        start: start as f64 * period,
        duration: (widest - start) as f64 * period,
        moved: positions[widest] - positions[start],
        goal_moved: goals[widest] - goals[start],
        gap_after,
        held_for: held as f64 * period,
        until_the_end: widest + held == len,
    })
}

impl GaveWay {
    /// One sentence for a verdict.
    pub fn describe(&self, joint: Joint) -> String {
        let unit = joint.unit();
        format!(
            "at t = {:.2} s the {joint} ran {:.3} {unit} away from its goal in {:.2} s while the goal moved {:.3} {unit}, and stayed {:.3} {unit} off it {}: the drive gave way (a servo cutting its torque under overload or heat, or a slipping clutch), which no effect of the catalogue does while the goal holds",
            self.start,
            self.moved.abs(),
            self.duration,
            self.goal_moved.abs(),
            self.gap_after,
            if self.until_the_end {
                format!("to the end of the recording ({:.2} s)", self.held_for)
            } else {
                format!("for {:.2} s", self.held_for)
            }
        )
    }
}

/// What the workbench can say of a joint under the model as given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VerdictState {
    /// The error is at the noise floor and what is left is white.
    Explained,
    /// A significant (and plausible) candidate names the missing effect.
    Missing,
    /// The error is well above the noise floor or structured, and no candidate explains it.
    Unexplained,
}

impl VerdictState {
    pub fn name(self) -> &'static str {
        match self {
            VerdictState::Explained => "explained",
            VerdictState::Missing => "missing",
            VerdictState::Unexplained => "unexplained",
        }
    }
}

#[derive(Clone, Debug)]
pub struct Verdict {
    pub joint: Joint,
    pub state: VerdictState,
    /// Validation RMSE of the model as given, joint units.
    pub rmse: f64,
    pub noise_floor: f64,
    pub whiteness: Whiteness,
    /// Where a goal-commanded joint ran away from its goal in the recording the validation
    /// part is taken from.
    pub gave_way: Option<GaveWay>,
    /// One sentence for the report's first lines.
    pub text: String,
    /// On an *unexplained* joint, the candidate that would remove more than
    /// [`BLOCKED_CANDIDATE_SHARE`] of its error but is not significant.
    pub blocked: Option<EffectKind>,
    /// Effects of the joint's model (first) whose look-alike (second) fits the data as well
    /// (see [`crate::rival_forms`]): the recording cannot tell the two apart.
    pub look_alikes: Vec<(EffectKind, EffectKind)>,
}

/// The verdict on `joint` from its validation residual, the noise floor of its measurement
/// and the candidates of the diagnosis (best first).
pub(crate) fn verdict(
    joint: Joint,
    rmse: f64,
    residual: &[f64],
    noise_floor: f64,
    candidates: &[Candidate],
    force: &ForceDiagnostics,
    gave_way: Option<&GaveWay>,
) -> Verdict {
    let whiteness = Whiteness::of(residual);
    let unit = joint.unit();
    let times = rmse / noise_floor.max(f64::MIN_POSITIVE);
    let structure = format!(
        "{} of {} autocorrelation lags outside the 99 % band",
        whiteness.lags_outside,
        whiteness.autocorrelation.len()
    );
    let error = format!(
        "the error ({rmse:.3e} {unit}) is {times:.1} times the noise floor ({noise_floor:.3e} {unit})"
    );
    let missing = candidates
        .iter()
        .find(|c| c.joint == joint && c.significant);
    let mut blocked_by = None;
    let (state, text) = if let Some(c) = missing {
        let with = if c.companions.is_empty() {
            String::new()
        } else {
            let names: Vec<&str> = c.companions.iter().map(|k| k.name()).collect();
            format!(" (with {})", names.join(", "))
        };
        (
            VerdictState::Missing,
            format!(
                "{joint}: missing {}{with}: {error}; adding it removes {:.0} % of it",
                c.effect,
                100.0 * c.improvement
            ),
        )
    } else if times <= EXPLAINED_FLOOR_FACTOR && whiteness.is_white() {
        (
            VerdictState::Explained,
            format!("{joint}: explained: {error} and what is left is white ({structure})"),
        )
    } else {
        let why = match (times > EXPLAINED_FLOOR_FACTOR, !whiteness.is_white()) {
            (true, true) => format!("{error}, and the residual is structured ({structure})"),
            (true, false) => error,
            _ => format!("the residual is structured ({structure}) though {error}"),
        };
        // A candidate that removes most of the error but is not significant is named with
        // what held it back: "no candidate explains it" would be false.
        let blocked = candidates
            .iter()
            .filter(|c| c.joint == joint && c.improvement > BLOCKED_CANDIDATE_SHARE)
            .max_by(|a, b| a.improvement.total_cmp(&b.improvement));
        blocked_by = blocked.map(|c| c.effect);
        let catalogue = match blocked {
            Some(c) => format!(
                "{} would remove {:.0} % of it but is not significant: {}",
                c.effect,
                100.0 * c.improvement,
                c.implausible
                    .as_deref()
                    .unwrap_or("its error drop does not pay for its parameters (AIC)")
            ),
            None => "no candidate of the catalogue explains it".to_string(),
        };
        (
            VerdictState::Unexplained,
            format!(
                "{joint}: unexplained: {why}; {catalogue}; {}{}",
                gave_way
                    .map(|g| format!("{}; ", g.describe(joint)))
                    .unwrap_or_default(),
                force.summary(),
            ),
        )
    };
    Verdict {
        joint,
        state,
        rmse,
        noise_floor,
        whiteness,
        gave_way: gave_way.cloned(),
        text,
        blocked: blocked_by,
        look_alikes: Vec::new(),
    }
}

/// Why a fitted candidate is not physically plausible, if it is not: a parameter the data
/// does not identify (standard error above its value, or a singular fit), one at the bound
/// where the effect vanishes, or one absurd for the joint. `names` are the parameters the
/// candidate added (`effect.param`).
pub(crate) fn implausibility(fit: &JointFit, names: &[String], data: &JointData) -> Option<String> {
    // Delay and resolution are searched on their grids, not fitted: no standard errors.
    let fitted: Vec<&String> = names
        .iter()
        .filter(|n| !n.starts_with("delay.") && !n.starts_with("quantization."))
        .collect();
    if fitted.is_empty() {
        return None;
    }
    if !fit.parameters.iter().any(FittedParameter::is_determined) {
        return Some(
            "the data cannot tell its parameters apart (the fit's covariance is singular)".into(),
        );
    }
    let measured = data.estimation_measured();
    let peak_acceleration = data.peak_acceleration();
    let span = span(measured);
    for p in fit.parameters.iter().filter(|p| fitted.contains(&&p.name)) {
        let (name, v, se) = (&p.name, p.value, p.std_error);
        if !p.is_determined() {
            return Some(format!(
                "{name} is not determined by this data (it trades off with another parameter, or the data never reaches what it controls)"
            ));
        }
        if v.abs() < 1e-9 && !name.ends_with(".p") && !name.ends_with(".o") {
            return Some(format!(
                "{name} = {v:.3e} sits at its bound 0, where the effect vanishes"
            ));
        }
        if !(se.is_finite() && se <= MAX_RELATIVE_STD_ERROR * v.abs()) && !name.ends_with(".p") {
            return Some(format!(
                "{name} = {v:.4} ± {se:.2e} is not identified by this data (standard error above its value)"
            ));
        }
        let acceleration = matches!(
            name.as_str(),
            "coulomb.c" | "stribeck.s" | "hysteresis.c" | "gravity.g" | "offset.o" | "cogging.m"
        );
        if acceleration && v.abs() > ABSURD_ACCELERATION_FACTOR * peak_acceleration.max(1e-9) {
            return Some(format!(
                "{name} = {v:.3e} is over {ABSURD_ACCELERATION_FACTOR:.0} times the largest acceleration the joint shows ({peak_acceleration:.3e}): absurd for it"
            ));
        }
        if name == "stribeck.vs" && v < twin::actuator::FRICTION_EPS / 10.0 {
            return Some(format!(
                "stribeck.vs = {v:.2e} is below what the friction's smoothing (eps = {}) can resolve",
                twin::actuator::FRICTION_EPS
            ));
        }
        if name == "backlash.b" && v > 0.2 * span {
            return Some(format!(
                "backlash.b = {v:.3e} is over a fifth of the range the joint moved ({span:.3e})"
            ));
        }
        // Pre-sliding is a small stretch at each reversal; one over much of the travel is
        // a spring or a damping the friction state stands in for, not hysteresis.
        if name == "hysteresis.x0" && v > 0.2 * span {
            return Some(format!(
                "hysteresis.x0 = {v:.3e} is over a fifth of the range the joint moved ({span:.3e}): that is not pre-sliding"
            ));
        }
    }
    None
}

#[cfg(test)]
mod gave_way_tests {
    use super::gave_way;

    const PERIOD: f64 = 0.01;

    /// A goal that rises to 1.5 over 3 s and then holds, and a joint that follows it with a
    /// first-order lag of `lag` s; from `drop_at` on (if any) the joint falls 0.6 towards 0.9
    /// within 0.3 s and stays there.
    fn run(lag: f64, drop_at: Option<f64>) -> (Vec<f64>, Vec<f64>) {
        let n = 600;
        let goals: Vec<f64> = (0..n)
            .map(|i| 1.5 * (i as f64 * PERIOD / 3.0).min(1.0))
            .collect();
        let mut q = 0.0;
        let positions = goals
            .iter()
            .enumerate()
            .map(|(i, g)| {
                let t = i as f64 * PERIOD;
                q += (g - q) * PERIOD / lag;
                match drop_at {
                    Some(at) if t >= at => q - 0.6 * ((t - at) / 0.3).min(1.0),
                    _ => q,
                }
            })
            .collect();
        (positions, goals)
    }

    #[test]
    fn a_joint_that_follows_its_goal_never_gave_way() {
        for lag in [0.05, 0.3, 1.0] {
            let (q, g) = run(lag, None);
            assert_eq!(gave_way(&q, &g, PERIOD), None, "lag {lag}");
        }
        // A step of the goal: the gap opens because the goal moved, and closes again.
        let g: Vec<f64> = (0..600).map(|i| if i < 300 { 0.0 } else { 1.0 }).collect();
        let mut x = 0.0;
        let q: Vec<f64> = g
            .iter()
            .map(|g| {
                x += (g - x) * PERIOD / 0.2;
                x
            })
            .collect();
        assert_eq!(gave_way(&q, &g, PERIOD), None);
    }

    #[test]
    fn a_joint_that_falls_away_from_a_held_goal_gave_way_and_says_when() {
        let (q, g) = run(0.1, Some(4.5));
        let found = gave_way(&q, &g, PERIOD).expect("the fall");
        assert!((4.2..=4.5).contains(&found.start), "{found:?}");
        assert!((found.moved + 0.6).abs() < 0.05, "{found:?}");
        assert!(found.goal_moved.abs() < 1e-9, "{found:?}");
        assert!((found.gap_after - 0.6).abs() < 0.05, "{found:?}");
        assert!(found.until_the_end, "{found:?}");
        // ...and a fall the joint recovers from is timed up to where it is back.
        let mut q = q;
        for (i, x) in q.iter_mut().enumerate().skip(520) {
            *x = 1.5 - 0.6 * (1.0 - ((i - 520) as f64 / 20.0).min(1.0));
        }
        let found = gave_way(&q, &g, PERIOD).expect("the fall");
        // Widest at 4.8 s, back within half the gap by 5.3 s.
        assert!(
            !found.until_the_end && (0.4..0.6).contains(&found.held_for),
            "{found:?}"
        );
    }
}
