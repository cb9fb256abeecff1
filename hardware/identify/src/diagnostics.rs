//! Residual diagnostics per joint: the force error against angle, velocity, time since a
//! reversal, and its correlation with lagged commands.

use crate::MAX_FIT_DELAY_MS;
use crate::compare::{Data, Split, aligned_free_run};
use twin::actuator::{ActuatorModel, STEP};
use twin::joints::Joint;
use twin::measurement::Measurement;

/// What the residual of one joint looks like against the quantities each effect depends on:
/// the data behind the workbench's plots and the evidence sentences.
#[derive(Clone, Debug)]
pub struct JointDiagnostics {
    pub joint: Joint,
    pub time: Vec<f64>,
    pub measured: Vec<f64>,
    pub simulated: Vec<f64>,
    /// measured − simulated.
    pub residual: Vec<f64>,
    /// Measured velocity (central difference).
    pub velocity: Vec<f64>,
    /// Measured acceleration (second difference).
    pub acceleration: Vec<f64>,
    /// Seconds since the command last changed sign.
    pub since_reversal: Vec<f64>,
    /// The commanded velocity.
    pub commands: Vec<f64>,
    /// Correlation of the residual's change with the command `lag` seconds earlier.
    pub command_correlation: Vec<(f64, f64)>,
}

pub(crate) fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n < 3 {
        return 0.0;
    }
    let (ma, mb) = (
        a[..n].iter().sum::<f64>() / n as f64,
        b[..n].iter().sum::<f64>() / n as f64,
    );
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (x, y) = (a[i] - ma, b[i] - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    if saa > 0.0 && sbb > 0.0 {
        sab / (saa * sbb).sqrt()
    } else {
        0.0
    }
}

/// Residual diagnostics of every joint for `model` on the whole measurement (the initial
/// position estimated on the estimation part, as in [`compare`]).
pub fn diagnostics(model: &ActuatorModel, m: &Measurement, split: &Split) -> Vec<JointDiagnostics> {
    diagnostics_data(model, &Data::one_file(m, split))
}

/// [`diagnostics`] on the validation recording of any [`Data`], for the joints it holds.
pub fn diagnostics_data(model: &ActuatorModel, data: &Data<'_>) -> Vec<JointDiagnostics> {
    let m = data.validate;
    let sim = aligned_free_run(model, m, data.validate_align.clone()).load;
    let n = m.len();
    let p = m.period;
    data.joints()
        .map(|joint| {
            let j = joint.index();
            let measured: Vec<f64> = m.positions.iter().map(|q| q[j]).collect();
            let simulated: Vec<f64> = sim.iter().map(|q| q[j]).collect();
            let residual: Vec<f64> = measured
                .iter()
                .zip(&simulated)
                .map(|(a, b)| a - b)
                .collect();
            let at = |i: isize| measured[i.clamp(0, n as isize - 1) as usize];
            let velocity = (0..n as isize)
                .map(|i| (at(i + 1) - at(i - 1)) / (2.0 * p))
                .collect();
            let acceleration = (0..n as isize)
                .map(|i| (at(i + 1) - 2.0 * at(i) + at(i - 1)) / (p * p))
                .collect();
            let command: Vec<f64> = m.commands.iter().map(|u| u[j]).collect();
            let since_reversal = since_reversal(&command, p);
            // The residual's rate against the command at each lag: a delay shows as a peak away
            // from zero.
            let rate: Vec<f64> = residual.windows(2).map(|w| (w[1] - w[0]) / p).collect();
            let max_lag = ((MAX_FIT_DELAY_MS as f64 * STEP) / p).round() as usize;
            let command_correlation = (0..=max_lag.min(n / 4))
                .map(|lag| {
                    (
                        lag as f64 * p,
                        correlation(&rate[lag..], &command[..command.len() - lag]),
                    )
                })
                .collect();
            JointDiagnostics {
                joint,
                time: m.times(),
                measured,
                simulated,
                residual,
                velocity,
                acceleration,
                since_reversal,
                commands: command,
                command_correlation,
            }
        })
        .collect()
}

/// Seconds since the command last changed sign, per sample.
pub(crate) fn since_reversal(commands: &[f64], period: f64) -> Vec<f64> {
    let mut last = 0.0;
    let mut sign = 0.0;
    commands
        .iter()
        .enumerate()
        .map(|(i, u)| {
            let s = u.signum();
            if *u != 0.0 && s != sign {
                sign = s;
                last = i as f64 * period;
            }
            i as f64 * period - last
        })
        .collect()
}
