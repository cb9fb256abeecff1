//! Measured against twin: the free run of a model on the measured commands, and its errors on
//! the validation part of the file.

use super::*;

/// Which samples estimate and which validate.
#[derive(Clone, Debug, PartialEq)]
pub struct Split {
    pub estimate: Range<usize>,
    pub validate: Range<usize>,
}

impl Split {
    /// The first 70 % estimate, the last 30 % validate.
    pub fn default_for(samples: usize) -> Split {
        let cut = ((samples as f64) * ESTIMATE_FRACTION).round() as usize;
        Split {
            estimate: 0..cut,
            validate: cut..samples,
        }
    }
}

/// Errors of a model against a measurement, on the validation part.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// Per joint, joint units.
    pub rmse: JointVector,
    /// Per joint, 100·(1 − NRMSE).
    pub fit_percent: JointVector,
    /// Of the tool tip through the forward kinematics, millimetres.
    pub tip_rmse_mm: f64,
}

/// The model's free-run response to the measured commands.
pub fn free_run(model: &ActuatorModel, m: &Measurement) -> Vec<JointVector> {
    simulate(model, m.positions[0], &m.commands, m.period, None)
}

/// The constant offset that best aligns `sim` with the measurement on `range`, per joint.
///
/// The first measured position starts the free run (§3), but it carries the encoder noise of
/// one sample, and a position offset never decays (the joint integrates velocity). So the
/// initial position is in effect estimated: the mean residual of the estimation part is
/// removed everywhere. Without this, any effect that shifts the free run a little would
/// "explain" the first sample's noise.
pub(crate) fn initial_offsets(
    sim: &[JointVector],
    m: &Measurement,
    range: Range<usize>,
) -> JointVector {
    let n = range.len().max(1) as f64;
    std::array::from_fn(|j| {
        range
            .clone()
            .map(|i| m.positions[i][j] - sim[i][j])
            .sum::<f64>()
            / n
    })
}

/// The encoder resolution of a joint model, if it has one.
pub(crate) fn resolution(model: &JointModel) -> Option<f64> {
    match model.effect(EffectKind::Quantization) {
        Some(Effect::Quantization { r }) if *r > 0.0 => Some(*r),
        _ => None,
    }
}

pub(crate) fn without_quantization(model: &JointModel) -> JointModel {
    let mut m = model.clone();
    m.remove_effect(EffectKind::Quantization);
    m
}

pub(crate) fn quantize(x: f64, r: Option<f64>) -> f64 {
    match r {
        Some(r) => r * (x / r).round(),
        None => x,
    }
}

/// The free run with its initial position estimated on `estimate`: simulated without the
/// encoder's rounding, shifted by the mean residual, then rounded. The shift must come
/// before the rounding, or it would move the staircase off the encoder's grid.
pub(crate) fn aligned_free_run(
    model: &ActuatorModel,
    m: &Measurement,
    estimate: Range<usize>,
) -> Vec<JointVector> {
    let mut raw_model = model.clone();
    for jm in &mut raw_model.joints {
        *jm = without_quantization(jm);
    }
    let mut sim = free_run(&raw_model, m);
    let offsets = initial_offsets(&sim, m, estimate);
    let r: [Option<f64>; N_JOINTS] = std::array::from_fn(|j| resolution(&model.joints[j]));
    for q in &mut sim {
        for j in 0..N_JOINTS {
            q[j] = quantize(q[j] + offsets[j], r[j]);
        }
    }
    sim
}

/// Errors on the validation part, the initial position estimated on the estimation part.
pub fn compare(model: &ActuatorModel, m: &Measurement, split: &Split) -> Comparison {
    let sim = aligned_free_run(model, m, split.estimate.clone());
    let range = split.validate.clone();
    let n = range.len().max(1) as f64;
    let mut rmse = [0.0; N_JOINTS];
    let mut fit_percent = [0.0; N_JOINTS];
    for j in 0..N_JOINTS {
        let meas: Vec<f64> = m.positions[range.clone()].iter().map(|q| q[j]).collect();
        let mean = meas.iter().sum::<f64>() / n;
        let err2: f64 = range
            .clone()
            .map(|i| (sim[i][j] - m.positions[i][j]).powi(2))
            .sum();
        let spread2: f64 = meas.iter().map(|y| (y - mean).powi(2)).sum();
        rmse[j] = (err2 / n).sqrt();
        fit_percent[j] = if spread2 > 0.0 {
            100.0 * (1.0 - (err2 / spread2).sqrt())
        } else {
            0.0
        };
    }
    let tip2: f64 = range
        .map(|i| (forward(&sim[i]) - forward(&m.positions[i])).norm_squared())
        .sum();
    Comparison {
        rmse,
        fit_percent,
        tip_rmse_mm: 1000.0 * (tip2 / n).sqrt(),
    }
}
