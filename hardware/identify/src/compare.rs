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

/// What a fit estimates on and what its errors are measured on: one file split in two
/// ([`Split`]), or the whole of one file estimating and the whole of another validating
/// (`--validate`).
#[derive(Clone, Debug)]
pub struct Data<'a> {
    pub estimate: &'a Measurement,
    pub estimate_range: Range<usize>,
    pub validate: &'a Measurement,
    pub validate_range: Range<usize>,
    /// Where the validation run's initial position is estimated (see [`initial_offsets`]):
    /// the estimation part of the same file, or the first tenth of a separate one.
    pub validate_align: Range<usize>,
}

impl<'a> Data<'a> {
    pub fn one_file(m: &'a Measurement, split: &Split) -> Data<'a> {
        Data {
            estimate: m,
            estimate_range: split.estimate.clone(),
            validate: m,
            validate_range: split.validate.clone(),
            validate_align: split.estimate.clone(),
        }
    }

    pub fn two_files(estimate: &'a Measurement, validate: &'a Measurement) -> Data<'a> {
        Data {
            estimate,
            estimate_range: 0..estimate.len(),
            validate,
            validate_range: 0..validate.len(),
            validate_align: 0..(validate.len() / 10).max(1),
        }
    }

    /// Whether validation is on another recording.
    pub fn separate(&self) -> bool {
        !std::ptr::eq(self.estimate, self.validate)
    }

    /// The joints both recordings hold.
    pub fn has(&self, joint: Joint) -> bool {
        self.estimate.has(joint) && self.validate.has(joint)
    }

    pub fn joints(&self) -> impl Iterator<Item = Joint> + '_ {
        Joint::ALL.into_iter().filter(|&j| self.has(j))
    }
}

/// Errors of a model against a measurement, on the validation part.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// Per joint, joint units (0 for an absent joint: see `present`).
    pub rmse: JointVector,
    /// Per joint, 100·(1 − NRMSE).
    pub fit_percent: JointVector,
    /// Of the tool tip through the forward kinematics, millimetres; only when the recording
    /// holds every joint that moves the tip (pitch, yaw, insertion).
    pub tip_rmse_mm: Option<f64>,
    /// The joints compared; the others are absent from the recording.
    pub present: [bool; N_JOINTS],
}

impl Comparison {
    pub fn joints(&self) -> impl Iterator<Item = Joint> + '_ {
        Joint::ALL.into_iter().filter(|j| self.present[j.index()])
    }
}

/// The model's free-run response to the measured commands, from the first measured pose and
/// the recording's initial reference (§3).
pub fn free_run(model: &ActuatorModel, m: &Measurement) -> Vec<JointVector> {
    simulate_from(
        model,
        m.positions[0],
        m.initial_reference(),
        &m.commands,
        m.period,
        None,
    )
}

/// The constant offset that best aligns `sim` with the measurement on `range`, per joint.
///
/// The first measured position starts the free run (§3), but it carries the encoder noise of
/// one sample, and a position offset never decays (the joint integrates velocity). So the
/// initial position is in effect estimated: the mean residual of the estimation part is
/// removed everywhere. Without this, any effect that shifts the free run a little would
/// "explain" the first sample's noise. A joint with a position loop holds its own position
/// (an initial offset decays), so it is not shifted.
pub(crate) fn initial_offsets(
    model: &ActuatorModel,
    sim: &[JointVector],
    m: &Measurement,
    range: Range<usize>,
) -> JointVector {
    let n = range.len().max(1) as f64;
    std::array::from_fn(|j| {
        if model.joints[j].has_position_loop() {
            return 0.0;
        }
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
    let offsets = initial_offsets(model, &sim, m, estimate);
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
    compare_data(model, &Data::one_file(m, split))
}

/// Errors on the validation data (see [`Data`]).
pub fn compare_data(model: &ActuatorModel, data: &Data<'_>) -> Comparison {
    let m = data.validate;
    let sim = aligned_free_run(model, m, data.validate_align.clone());
    let range = data.validate_range.clone();
    let n = range.len().max(1) as f64;
    let present: [bool; N_JOINTS] = std::array::from_fn(|j| data.has(Joint::ALL[j]));
    let mut rmse = [0.0; N_JOINTS];
    let mut fit_percent = [0.0; N_JOINTS];
    for j in (0..N_JOINTS).filter(|&j| present[j]) {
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
    let tip_joints = [Joint::Pitch, Joint::Yaw, Joint::Insertion];
    let tip_rmse_mm = tip_joints.iter().all(|&j| present[j.index()]).then(|| {
        let tip2: f64 = range
            .map(|i| (forward(&sim[i]) - forward(&m.positions[i])).norm_squared())
            .sum();
        1000.0 * (tip2 / n).sqrt()
    });
    Comparison {
        rmse,
        fit_percent,
        tip_rmse_mm,
        present,
    }
}
