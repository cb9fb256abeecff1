//! Where a missing force shows: the equation error (the measured acceleration, from the
//! smoothing differentiator, minus the model's acceleration at the measured state) against
//! the quantities an effect can depend on. A free-run position residual integrates every
//! force error into drift, so a torque that depends on the angle is invisible in it; the
//! equation error is local in time and shows it where it acts. With it, as MATLAB's `resid`
//! draws them: the free-run residual's autocorrelation and the equation error's
//! cross-correlation with the command at lags, each against the 99 % band of white noise.

use crate::compare::Data;
use crate::diagnostics::{JointDiagnostics, correlation, diagnostics_data, since_reversal};
use crate::fit::{JointData, angle_periodogram};
use crate::suggest::equation_error_on;
use twin::actuator::{ActuatorModel, JointModel};
use twin::joints::Joint;

/// Quantile bins of a quantity for the share of the error its binned mean explains.
const BINS: usize = 24;
/// A quantity lines up with the force error when its binned mean explains at least this
/// share of the error's variance...
pub const LINES_UP_SHARE: f64 = 0.10;
/// ...and at least this many times the share the same quantity explains shifted by half the
/// recording (a null that keeps both series' own correlation in time).
const OVER_CHANCE: f64 = 2.0;
/// Parts of the recording the time is tested on.
const TIME_BINS: usize = 4;
/// Lags of the cross-correlation with the command, each side, samples.
const CROSS_LAGS: usize = 30;

/// What the force error is tested against.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    Angle,
    /// The angle, against the error times the direction of motion: a friction that varies
    /// along the travel flips sign with the motion and averages away against the angle alone.
    AngleWithDirection,
    Velocity,
    Command,
    SinceReversal,
    Time,
}

impl Quantity {
    pub const ALL: [Quantity; 6] = [
        Quantity::Angle,
        Quantity::AngleWithDirection,
        Quantity::Velocity,
        Quantity::Command,
        Quantity::SinceReversal,
        Quantity::Time,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Quantity::Angle => "angle",
            Quantity::AngleWithDirection => "angle, with the direction of motion",
            Quantity::Velocity => "velocity",
            Quantity::Command => "command",
            Quantity::SinceReversal => "time since a reversal",
            Quantity::Time => "time (beyond angle and velocity)",
        }
    }

    /// What a force error lining up with it points to, for the report.
    pub fn hint(self) -> &'static str {
        match self {
            Quantity::Angle => "a force that depends on where the joint is: a load or a ripple",
            Quantity::AngleWithDirection => "a friction whose strength varies along the travel",
            Quantity::Velocity => "a force that depends on the speed: friction or damping",
            Quantity::Command => {
                "a force that follows the command: a gain, a saturation or a delay (or, on a joint that tracks its command, whatever follows the velocity)"
            }
            Quantity::SinceReversal => {
                "something that happens after the motion turns: backlash or breakaway friction"
            }
            Quantity::Time => {
                "the joint changes over the recording: heating, wear, or a protection that cuts in"
            }
        }
    }
}

/// The share of the force error's variance one quantity explains.
#[derive(Clone, Debug)]
pub struct Alignment {
    pub quantity: Quantity,
    /// Variance of the error's binned mean over its variance (the correlation ratio η²).
    pub share: f64,
    /// The same share with the quantity shifted by half the recording (0 for time, which
    /// has no such null).
    pub chance: f64,
    pub lines_up: bool,
}

/// The equation-error diagnostics of one joint, on the validation samples.
#[derive(Clone, Debug)]
pub struct ForceDiagnostics {
    pub joint: Joint,
    /// Per sample (the differentiator's interior samples): the quantities...
    pub time: Vec<f64>,
    pub angle: Vec<f64>,
    pub velocity: Vec<f64>,
    pub command: Vec<f64>,
    pub since_reversal: Vec<f64>,
    /// ...and the force error, joint units/s².
    pub error: Vec<f64>,
    /// The force error times the direction of motion (`tanh(w/eps)`).
    pub error_with_direction: Vec<f64>,
    /// One per [`Quantity::ALL`], in that order.
    pub alignments: Vec<Alignment>,
    /// `(lag s, correlation)` of the free-run residual with the command `lag` earlier, lags
    /// of both signs.
    pub command_cross: Vec<(f64, f64)>,
    /// ±2.576/√N: the 99 % band of white noise for those correlations.
    pub band: f64,
}

impl ForceDiagnostics {
    /// The samples of one quantity.
    pub fn quantity(&self, q: Quantity) -> &[f64] {
        match q {
            Quantity::Angle | Quantity::AngleWithDirection => &self.angle,
            Quantity::Velocity => &self.velocity,
            Quantity::Command => &self.command,
            Quantity::SinceReversal => &self.since_reversal,
            Quantity::Time => &self.time,
        }
    }

    pub fn alignment(&self, q: Quantity) -> &Alignment {
        self.alignments
            .iter()
            .find(|a| a.quantity == q)
            .expect("every quantity is tested")
    }

    /// The quantities the error lines up with, strongest first.
    pub fn lined_up(&self) -> Vec<&Alignment> {
        let mut v: Vec<&Alignment> = self.alignments.iter().filter(|a| a.lines_up).collect();
        v.sort_by(|a, b| b.share.total_cmp(&a.share));
        v
    }

    /// One sentence: what the force error lines up with.
    pub fn summary(&self) -> String {
        let lined = self.lined_up();
        match lined.first() {
            Some(top) => {
                let also: Vec<String> = lined[1..]
                    .iter()
                    .map(|a| format!("{} ({:.0} %)", a.quantity.name(), 100.0 * a.share))
                    .collect();
                format!(
                    "the force error lines up with the {} ({:.0} % of its variance{}): {}",
                    top.quantity.name(),
                    100.0 * top.share,
                    if also.is_empty() {
                        String::new()
                    } else {
                        format!("; also {}", also.join(", "))
                    },
                    top.quantity.hint()
                )
            }
            None => {
                let best = self
                    .alignments
                    .iter()
                    .max_by(|a, b| a.share.total_cmp(&b.share))
                    .map_or(0.0, |a| a.share);
                format!(
                    "the force error lines up with none of angle, velocity, command, time since a reversal and time (at most {:.0} % of its variance each)",
                    100.0 * best
                )
            }
        }
    }
}

/// `(mean x, mean y, samples)` of `y` on [`BINS`] quantile bins of `x`: the curve the
/// share is of, and the one the report draws over the points.
pub fn binned_means(x: &[f64], y: &[f64]) -> Vec<(f64, f64, usize)> {
    bins_of(x, y, BINS)
        .iter()
        .map(|bin| {
            let k = bin.len().max(1) as f64;
            (
                bin.iter().map(|&i| x[i]).sum::<f64>() / k,
                bin.iter().map(|&i| y[i]).sum::<f64>() / k,
                bin.len(),
            )
        })
        .collect()
}

/// The sample indices of `bins` quantile bins of `x` (none when there are too few samples).
fn bins_of(x: &[f64], y: &[f64], bins: usize) -> Vec<Vec<usize>> {
    let n = x.len().min(y.len());
    if n < 2 * bins {
        return Vec::new();
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    (0..bins)
        .map(|b| order[b * n / bins..(b + 1) * n / bins].to_vec())
        .collect()
}

/// The correlation ratio η² of `y` on `bins` quantile bins of `x`, and `y` less its bin's
/// mean (what the quantity leaves).
fn binned_share(x: &[f64], y: &[f64], bins: usize) -> (f64, Vec<f64>) {
    let n = x.len().min(y.len());
    let mut rest = y[..n].to_vec();
    let groups = bins_of(x, y, bins);
    let (lo, hi) = x[..n]
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    // A quantity that takes a single value (a joint at rest, a constant command) has no bins.
    if groups.is_empty() || hi - lo <= 1e-12 * hi.abs().max(1.0) {
        return (0.0, rest);
    }
    let mean = y[..n].iter().sum::<f64>() / n as f64;
    let total: f64 = y[..n].iter().map(|v| (v - mean).powi(2)).sum();
    if total <= 0.0 {
        return (0.0, rest);
    }
    let mut between = 0.0;
    for bin in &groups {
        let m = bin.iter().map(|&i| y[i]).sum::<f64>() / bin.len().max(1) as f64;
        between += bin.len() as f64 * (m - mean).powi(2);
        for &i in bin {
            rest[i] -= m;
        }
    }
    (between / total, rest)
}

/// The share of `y`'s variance the angle explains: by its binned mean (a slow trend, a
/// load) or by the strongest sinusoid in it (a ripple too fine for the bins).
fn angle_share(angle: &[f64], y: &[f64]) -> f64 {
    let total: f64 = {
        let m = y.iter().sum::<f64>() / y.len().max(1) as f64;
        y.iter().map(|v| (v - m).powi(2)).sum::<f64>()
    };
    let periodic = angle_periodogram(angle, y)
        .first()
        .map_or(0.0, |&(_, power)| power / total.max(1e-300));
    binned_share(angle, y, BINS).0.max(periodic)
}

/// The force diagnostics of one joint under `model`, on its validation samples.
/// `residual` and `commands` are the joint's free-run residual and commands on the same
/// validation samples.
pub(crate) fn force_diagnostics(
    jd: &JointData,
    model: &JointModel,
    joint: Joint,
    residual: &[f64],
    commands: &[f64],
) -> ForceDiagnostics {
    let series = &jd.validate;
    let range = jd.validate_range.clone();
    let ee = equation_error_on(series, range.clone(), model);
    let period = series.period;
    let reversal_all = since_reversal(&series.commands, period);
    let first = ee
        .states
        .first()
        .map_or(0, |s| (s.t / period).round() as usize);
    let time: Vec<f64> = ee.states.iter().map(|s| s.t).collect();
    let angle: Vec<f64> = ee.states.iter().map(|s| s.th).collect();
    let velocity: Vec<f64> = ee.states.iter().map(|s| s.w).collect();
    let command: Vec<f64> = ee.states.iter().map(|s| s.u).collect();
    let since: Vec<f64> = (0..ee.states.len())
        .map(|i| reversal_all.get(first + i).copied().unwrap_or(0.0))
        .collect();
    let error = ee.error;
    let n = error.len();
    let half = |x: &[f64]| -> Vec<f64> { (0..n).map(|i| x[(i + n / 2) % n]).collect() };
    let signed: Vec<f64> = error
        .iter()
        .zip(&velocity)
        .map(|(e, w)| e * (w / twin::actuator::FRICTION_EPS).tanh())
        .collect();
    let alignments = Quantity::ALL
        .iter()
        .map(|&quantity| {
            let (share, chance) = match quantity {
                // The time's share is of what the angle and the velocity leave, on quarters
                // of the recording: a force error that only follows the trajectory's phase
                // is not a change of the joint over time.
                Quantity::Time => {
                    let (_, after_velocity) = binned_share(&velocity, &error, BINS);
                    let (_, rest) = binned_share(&angle, &after_velocity, BINS);
                    let total: f64 = error.iter().map(|e| e * e).sum::<f64>().max(1e-300);
                    let left: f64 = rest.iter().map(|e| e * e).sum();
                    let (share, _) = binned_share(&time, &rest, TIME_BINS);
                    (share * left / total, 0.0)
                }
                Quantity::Angle => (
                    angle_share(&angle, &error),
                    angle_share(&half(&angle), &error),
                ),
                Quantity::AngleWithDirection => (
                    angle_share(&angle, &signed),
                    angle_share(&half(&angle), &signed),
                ),
                _ => {
                    let x = match quantity {
                        Quantity::Velocity => &velocity,
                        Quantity::Command => &command,
                        _ => &since,
                    };
                    (
                        binned_share(x, &error, BINS).0,
                        binned_share(&half(x), &error, BINS).0,
                    )
                }
            };
            Alignment {
                quantity,
                share,
                chance,
                lines_up: share >= LINES_UP_SHARE && share >= OVER_CHANCE * chance,
            }
        })
        .collect();
    // As MATLAB's `resid`: the free-run residual (white under a right model, unlike the
    // equation error, which the differentiator's smoothing colours) against the command.
    let m = residual.len().min(commands.len());
    let command_cross = (-(CROSS_LAGS as isize)..=CROSS_LAGS as isize)
        .map(|lag| {
            let l = (lag.unsigned_abs()).min(m);
            let (e, u) = if lag >= 0 {
                (&residual[l..m], &commands[..m - l])
            } else {
                (&residual[..m - l], &commands[l..m])
            };
            (lag as f64 * period, correlation(e, u))
        })
        .collect();
    ForceDiagnostics {
        joint,
        time,
        angle,
        velocity,
        command,
        since_reversal: since,
        error,
        error_with_direction: signed,
        alignments,
        command_cross,
        band: 2.576 / (m.max(1) as f64).sqrt(),
    }
}

/// [`ForceDiagnostics`] of every joint the data holds, under `model`.
pub fn force_diagnostics_data(model: &ActuatorModel, data: &Data<'_>) -> Vec<ForceDiagnostics> {
    force_diagnostics_with(model, data, &diagnostics_data(model, data))
}

/// [`force_diagnostics_data`] from the residual diagnostics of `model` already computed (a
/// diagnosis has them: its free run is not run again).
pub(crate) fn force_diagnostics_with(
    model: &ActuatorModel,
    data: &Data<'_>,
    diags: &[JointDiagnostics],
) -> Vec<ForceDiagnostics> {
    let range = data.validate_range.clone();
    diags
        .iter()
        .map(|d| {
            let j = d.joint;
            force_diagnostics(
                &JointData::new(data, j),
                model.joint(j),
                j,
                &d.residual[range.clone()],
                &d.commands[range.clone()],
            )
        })
        .collect()
}
