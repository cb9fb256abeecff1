//! Measured against twin: the free run of a model on the measured commands, and its errors on
//! the validation part of the file.

use crate::ESTIMATE_FRACTION;
use std::ops::Range;
use twin::actuator::{ActuatorModel, Effect, EffectKind, JointModel, simulate_from};
use twin::custom_term::OtherJoints;
use twin::joints::{Joint, JointVector, N_JOINTS};
use twin::kinematics::forward;
use twin::measurement::Measurement;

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
    /// Further recordings the fits estimate on, each whole and each simulated from its own
    /// start ([`Data::several`]); usually none.
    pub more_estimates: Vec<&'a Measurement>,
    /// Per joint held by both recordings: it never moves in the estimation part or in the
    /// validation part (see [`is_idle`]), so there is nothing to fit or nothing to judge.
    idle: [bool; N_JOINTS],
}

impl<'a> Data<'a> {
    pub fn one_file(m: &'a Measurement, split: &Split) -> Data<'a> {
        Data::with_idle(Data {
            estimate: m,
            estimate_range: split.estimate.clone(),
            validate: m,
            validate_range: split.validate.clone(),
            validate_align: split.estimate.clone(),
            more_estimates: Vec::new(),
            idle: [false; N_JOINTS],
        })
    }

    pub fn two_files(estimate: &'a Measurement, validate: &'a Measurement) -> Data<'a> {
        Data::with_idle(Data {
            estimate,
            estimate_range: 0..estimate.len(),
            validate,
            validate_range: 0..validate.len(),
            validate_align: 0..(validate.len() / 10).max(1),
            more_estimates: Vec::new(),
            idle: [false; N_JOINTS],
        })
    }

    /// Several recordings estimate one model, each whole and each from its own start (days
    /// of the same rig); `validate` judges it. A joint takes part where every recording
    /// holds it.
    pub fn several(estimates: &[&'a Measurement], validate: &'a Measurement) -> Data<'a> {
        let (first, more) = estimates
            .split_first()
            .expect("at least one recording to estimate on");
        let mut data = Data::two_files(first, validate);
        data.more_estimates = more.to_vec();
        data
    }

    /// Why `other` cannot be fitted together with `first` ([`Data::several`]), if it cannot:
    /// the recordings must hold the same joints, at one period. Each is named as given.
    pub fn refuses_together(
        (first_name, first): (&str, &Measurement),
        (other_name, other): (&str, &Measurement),
    ) -> Option<String> {
        let (a, b): (Vec<Joint>, Vec<Joint>) = (first.joints().collect(), other.joints().collect());
        if a != b {
            let names = |js: &[Joint]| js.iter().map(|j| j.name()).collect::<Vec<_>>().join(", ");
            return Some(format!(
                "{other_name} holds {} but {first_name} holds {}: recordings fitted together must hold the same joints",
                names(&b),
                names(&a)
            ));
        }
        if other.period != first.period {
            return Some(format!(
                "{other_name} is sampled every {} s but {first_name} every {} s: recordings fitted together share one period",
                other.period, first.period
            ));
        }
        None
    }

    fn with_idle(mut self) -> Self {
        for j in Joint::ALL {
            self.idle[j.index()] = self.estimate.has(j)
                && self.validate.has(j)
                && (is_idle(self.estimate, j, self.estimate_range.clone())
                    || is_idle(self.validate, j, self.validate_range.clone()));
        }
        self
    }

    /// The joints both recordings hold and that move in both parts: the ones fitted,
    /// diagnosed and judged.
    pub fn has(&self, joint: Joint) -> bool {
        self.estimate.has(joint)
            && self.validate.has(joint)
            && self.more_estimates.iter().all(|m| m.has(joint))
            && !self.idle[joint.index()]
    }

    /// A joint both recordings hold that never moves in one of the parts (see [`is_idle`]).
    pub fn is_idle(&self, joint: Joint) -> bool {
        self.idle[joint.index()]
    }

    pub fn idle_joints(&self) -> impl Iterator<Item = Joint> + '_ {
        Joint::ALL.into_iter().filter(|&j| self.is_idle(j))
    }

    /// Why `joint` cannot take a change, if it cannot: absent from a recording, or idle.
    pub fn refuses(&self, joint: Joint) -> Option<String> {
        if self.is_idle(joint) {
            Some(format!(
                "the recording's {joint} never moves (nothing is commanded and its position stays within its noise), so the data says nothing about it"
            ))
        } else if !self.has(joint) {
            Some(format!("the recording does not hold {joint}"))
        } else {
            None
        }
    }

    pub fn joints(&self) -> impl Iterator<Item = Joint> + '_ {
        Joint::ALL.into_iter().filter(|&j| self.has(j))
    }

    /// Why nothing can be judged, where no joint of the recordings moves (see
    /// [`Comparison::nothing_to_judge`]).
    pub fn nothing_to_judge(&self) -> Option<String> {
        nothing_to_judge(self.joints().next().is_some(), self.idle)
    }
}

/// The message for recordings with no joint to judge: the idle ones named.
fn nothing_to_judge(any_moves: bool, idle: [bool; N_JOINTS]) -> Option<String> {
    if any_moves {
        return None;
    }
    let idle: Vec<String> = Joint::ALL
        .into_iter()
        .filter(|j| idle[j.index()])
        .map(|j| j.to_string())
        .collect();
    Some(if idle.is_empty() {
        "nothing to judge: the recordings hold no joint".to_string()
    } else {
        format!(
            "nothing to judge: no joint moves in the recordings ({} never leave their start, and nothing is commanded there); record with the joints driven, e.g. the standard excitation",
            idle.join(", ")
        )
    })
}

/// How far beyond its sample-to-sample noise a joint must move to count as moving: the
/// range of Gaussian noise over a million samples stays under about 10σ.
const IDLE_SPREAD_NOISE: f64 = 12.0;

/// Whether `joint` never moves over `range` of `m`: nothing is commanded (every velocity
/// command zero, or every goal the same) and its measured position spreads no further than
/// its noise does. A joint left still while another is driven records such a column (often
/// of exact zeros); a fit has nothing to estimate from it and a fit percentage is undefined.
pub fn is_idle(m: &Measurement, joint: Joint, range: Range<usize>) -> bool {
    let j = joint.index();
    let range = range.start.min(m.len())..range.end.min(m.len());
    let commanded = match &m.goals[j] {
        Some(goals) => {
            let g = &goals[range.start.min(goals.len())..range.end.min(goals.len())];
            g.iter().any(|&x| x != g[0])
        }
        None => m.commands[range.clone()].iter().any(|u| u[j] != 0.0),
    };
    if commanded {
        return false;
    }
    let q: Vec<f64> = m.positions[range].iter().map(|p| p[j]).collect();
    let (lo, hi) = q
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if q.len() < 2 || !(hi > lo) {
        return true;
    }
    let diff_ms = q.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum::<f64>() / (q.len() - 1) as f64;
    let sigma = (diff_ms / 2.0).sqrt();
    hi - lo <= IDLE_SPREAD_NOISE * sigma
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
    /// The joints compared; the others are absent from the recording or idle.
    pub present: [bool; N_JOINTS],
    /// The joints the recordings hold that never move (see [`Data::is_idle`]): no error and
    /// no fit percentage, which would mean nothing.
    pub idle: [bool; N_JOINTS],
    /// The motor side's error per joint (joint units), where the validation recording has a
    /// motor-side encoder (`qm_J`): the run's motor against it, each less its mean (the
    /// encoder's zero is its own). `None` elsewhere.
    pub motor_rmse: [Option<f64>; N_JOINTS],
}

impl Comparison {
    pub fn joints(&self) -> impl Iterator<Item = Joint> + '_ {
        Joint::ALL.into_iter().filter(|j| self.present[j.index()])
    }

    /// Why nothing can be judged, where no joint of the recordings moves: the idle joints
    /// named. `None` where at least one joint moves.
    pub fn nothing_to_judge(&self) -> Option<String> {
        nothing_to_judge(self.joints().next().is_some(), self.idle)
    }

    /// One number for an error history: the tool-tip error in mm, or, for a recording without
    /// the tip's joints, the largest joint error in display units. With its label.
    pub fn headline(&self) -> (f64, String) {
        match self.tip_rmse_mm {
            Some(tip) => (tip, "tool-tip error (mm)".to_string()),
            None => {
                let (joint, value) = self
                    .joints()
                    .map(|j| (j, self.rmse[j.index()] * j.display_unit().0))
                    .max_by(|a, b| a.1.total_cmp(&b.1))
                    .unwrap_or((Joint::Pitch, 0.0));
                (value, format!("{joint} error ({})", joint.display_unit().1))
            }
        }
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

/// Samples that estimate the start of a position-dependent model (see [`Series::aligned`]).
const START_SAMPLES: usize = 5;

/// How far, in steps of the encoder grid, the second run that measures a run's sensitivity
/// to its start is started from the first: well inside a cell, so that the run's response
/// to it is still the linear one.
const SENSITIVITY_STEP: f64 = 0.25;

/// One joint's series in one recording, and its free run with the initial position estimated
/// on `align`.
///
/// The first measured position starts the free run (§3), but it carries the encoder noise of
/// one sample. So the initial position is in effect estimated: the mean residual of `align`
/// is the estimate of that error. Without this, any effect that shifts the free run a little
/// would "explain" the first sample's noise.
///
/// For a model whose response does not depend on where it starts (a velocity servo with no
/// position-dependent force), shifting the start shifts the whole run, so the residual's mean
/// is removed everywhere. Otherwise (gravity, cogging, a position loop pulling to a goal the
/// file gives, a custom term) the run is simulated again from a start corrected by the mean
/// residual of the first few samples: under a position loop the correction decays as the
/// real servo's error would.
///
/// Simulated without the encoder's rounding, rounded after the shift: the shift must come
/// before the rounding, or it would move the staircase off the encoder's grid.
#[derive(Clone)]
pub(crate) struct Series<'a> {
    /// The recording, for what custom terms read of the other joints.
    recording: &'a Measurement,
    pub(crate) commands: Vec<f64>,
    pub(crate) measured: Vec<f64>,
    /// The motor-side encoder's readings, where the recording has them (`qm_J`).
    pub(crate) motor: Option<Vec<f64>>,
    q0: f64,
    r0: f64,
    /// The reference starts at the first measured position (no goal column), so it moves with
    /// the estimated start.
    r0_is_q0: bool,
    pub(crate) period: f64,
    align: Range<usize>,
}

impl<'a> Series<'a> {
    /// The same series, its start estimated over `align` instead.
    pub(crate) fn aligned_over(&self, align: Range<usize>) -> Self {
        Series {
            align,
            ..self.clone()
        }
    }

    pub(crate) fn new(m: &'a Measurement, joint: Joint, align: Range<usize>) -> Self {
        let j = joint.index();
        let measured: Vec<f64> = m.positions.iter().map(|q| q[j]).collect();
        Series {
            recording: m,
            commands: m.commands.iter().map(|u| u[j]).collect(),
            q0: measured[0],
            r0: m.initial_reference()[j],
            r0_is_q0: m.goals[j].is_none(),
            motor: m.motor[j].clone(),
            measured,
            period: m.period,
            align,
        }
    }

    /// What custom terms read of the other joints over the first `upto` samples.
    pub(crate) fn other_joints(&self, upto: usize, at: OtherJointsAt) -> Vec<OtherJoints> {
        other_joints(self.recording, upto, at)
    }

    /// Where the reference starts (§3): the first goal, or the first measured position.
    pub(crate) fn reference_start(&self) -> f64 {
        self.r0
    }

    /// Commanded by goal positions (a position servo), not by velocities.
    pub(crate) fn goal_commanded(&self) -> bool {
        !self.r0_is_q0
    }

    pub(crate) fn aligned(&self, model: &JointModel, upto: usize) -> Vec<f64> {
        self.aligned_many(&[model], upto)
            .pop()
            .expect("one run per model")
    }

    /// [`Series::aligned`] for several models, simulated side by side in the twin's lanes
    /// (the fits' forward differences and starts come in groups).
    pub(crate) fn aligned_many(&self, models: &[&JointModel], upto: usize) -> Vec<Vec<f64>> {
        self.aligned_many_as(models, upto, Output::Measured)
    }

    /// [`Series::aligned_many`], measured or before the encoder's rounding.
    pub(crate) fn aligned_many_as(
        &self,
        models: &[&JointModel],
        upto: usize,
        output: Output,
    ) -> Vec<Vec<f64>> {
        self.aligned_runs(models, upto, output, false)
            .into_iter()
            .map(|r| r.load)
            .collect()
    }

    /// [`Series::aligned_many_as`] with the motor side of each run too, where `with_motor`
    /// and the recording has a motor-side encoder: the same run, shifted by the same start.
    pub(crate) fn aligned_runs(
        &self,
        models: &[&JointModel],
        upto: usize,
        output: Output,
        with_motor: bool,
    ) -> Vec<Run> {
        let with_motor = with_motor && self.motor.is_some();
        let mut out = Vec::with_capacity(models.len());
        for group in models.chunks(SIMULATION_LANES) {
            out.extend(self.aligned_group(group, upto, output, with_motor));
        }
        out
    }

    /// At most [`SIMULATION_LANES`] models at once.
    fn aligned_group(
        &self,
        models: &[&JointModel],
        upto: usize,
        output: Output,
        with_motor: bool,
    ) -> Vec<Run> {
        let range = self.align.start..self.align.end.min(upto);
        struct Plan {
            raw: JointModel,
            resolution: Option<f64>,
            invariant: bool,
            over: Range<usize>,
            /// The step of the encoder grid `over` sits on cleanly, where the start is taken
            /// by the cells: a shift for an invariant model, along the run's sensitivity to
            /// its start otherwise (see below).
            cells: Option<f64>,
        }
        let plans: Vec<Plan> = models
            .iter()
            .map(|model| {
                let raw = without_quantization(model);
                let invariant = !raw.effects().iter().any(|e| {
                    matches!(e.kind(), EffectKind::Gravity | EffectKind::Cogging)
                        || (e.kind() == EffectKind::PositionLoop && !self.r0_is_q0)
                }) && raw
                    .custom_terms()
                    .iter()
                    // A term of w, u and t only moves with the start.
                    .all(|t| !t.uses("th") && !t.uses("r"));
                // Over the whole part the mean residual holds the model's own errors too. A
                // velocity servo forgives that (the shift is all it does), so on a
                // velocity-commanded recording it is the estimate. A position-dependent model
                // does not (a start moved by them sticks under friction), and a
                // goal-commanded servo starts at rest where it is measured: the start is then
                // estimated from the first samples only, the noise of one sample averaged; the
                // same for every model of such a recording, so that no candidate wins by
                // changing how its start is estimated.
                //
                // On an encoder grid the recording sits on cleanly, though, the first samples
                // often lie in one cell: their mean leaves the start off by up to half a step,
                // an error that a position-dependent run keeps, so the truth itself would miss
                // by about r/√12 and any effect that bends the run's beginning would seem to
                // explain it. There the start is estimated over the whole of `align`, through
                // the run's own sensitivity to it: the run from a start moved by a quarter
                // step says how each sample follows the start (one everywhere for a velocity
                // servo, less where gravity pulls back, decaying under a position loop), and
                // the cells pick the start along that line by the measure a velocity servo's
                // shift has ([`shift_into_cells`]), so that neither kind of model gets the
                // stronger estimate.
                let resolution = resolution(model);
                let clean_over = |over: &Range<usize>| {
                    resolution.filter(|&r| on_clean_grid(&self.measured[over.clone()], r))
                };
                let first_samples = range.start..(range.start + START_SAMPLES).min(range.end);
                let (over, cells) = if invariant {
                    let over = if self.r0_is_q0 {
                        range.clone()
                    } else {
                        first_samples
                    };
                    let cells = clean_over(&over);
                    (over, cells)
                } else {
                    match clean_over(&range).filter(|_| range.len() > START_SAMPLES) {
                        Some(r) => (range.clone(), Some(r)),
                        None => (first_samples, None),
                    }
                };
                Plan {
                    resolution,
                    raw,
                    invariant,
                    over,
                    cells,
                }
            })
            .collect();
        // A model the start moves must be run again from the estimated start, so its first
        // run only goes as far as the estimate looks.
        let first_run = plans
            .iter()
            .map(|p| {
                if p.invariant {
                    upto
                } else {
                    p.over.end.max(1).min(upto)
                }
            })
            .max()
            .unwrap_or(0);
        let raws: Vec<&JointModel> = plans.iter().map(|p| &p.raw).collect();
        let n = plans.len();
        // A term across joints reads the other joints as they were measured.
        let others = models
            .iter()
            .any(|m| {
                m.custom_terms()
                    .iter()
                    .any(|t| !t.other_joints().is_empty())
            })
            .then(|| self.other_joints(upto, OtherJointsAt::OverTheSample));
        let (first, first_motor) = twin::actuator::simulate_joints_sides_from(
            &raws,
            &vec![self.q0; n],
            &vec![self.r0; n],
            &self.commands[..first_run],
            others.as_deref(),
            self.period,
            with_motor,
        );
        // Some of the models run again from starts moved by `shift` (each by its own), over
        // the first `len` samples.
        let run_moved = |which: &[usize], shift: &dyn Fn(usize) -> f64, len: usize, motor: bool| {
            if which.is_empty() {
                return (Vec::new(), Vec::new());
            }
            let starts: Vec<f64> = which.iter().map(|&i| self.q0 + shift(i)).collect();
            let references: Vec<f64> = which
                .iter()
                .map(|&i| {
                    if self.r0_is_q0 {
                        self.r0 + shift(i)
                    } else {
                        self.r0
                    }
                })
                .collect();
            let models: Vec<&JointModel> = which.iter().map(|&i| &plans[i].raw).collect();
            twin::actuator::simulate_joints_sides_from(
                &models,
                &starts,
                &references,
                &self.commands[..len],
                others.as_deref(),
                self.period,
                motor,
            )
        };
        // The runs from a start moved by a fraction of a step, for the starts estimated
        // through their sensitivity.
        let along_sensitivity = |p: &Plan| p.cells.filter(|_| !p.invariant);
        let moved: Vec<usize> = (0..n)
            .filter(|&i| along_sensitivity(&plans[i]).is_some())
            .collect();
        let start_step = |i: usize| SENSITIVITY_STEP * plans[i].cells.unwrap_or(0.0);
        let mut moved_runs = run_moved(&moved, &start_step, first_run, false)
            .0
            .into_iter();
        let offsets: Vec<f64> = plans
            .iter()
            .zip(&first)
            .map(|(p, sim)| {
                if let Some(r) = along_sensitivity(p) {
                    let moved = moved_runs.next().expect("a moved run");
                    let over = p.over.clone();
                    let sensitivity: Vec<f64> = over
                        .clone()
                        .map(|i| (moved[i] - sim[i]) / (SENSITIVITY_STEP * r))
                        .collect();
                    let weight: f64 = sensitivity.iter().map(|s| s * s).sum();
                    if weight > 0.0 && weight.is_finite() {
                        // Least squares along the sensitivity, then the cells' preference.
                        let least_squares = over
                            .clone()
                            .zip(&sensitivity)
                            .map(|(i, s)| s * (self.measured[i] - sim[i]))
                            .sum::<f64>()
                            / weight;
                        return shift_into_cells_along(
                            &self.measured[over.clone()],
                            &sim[over],
                            &sensitivity,
                            r,
                            least_squares,
                        );
                    }
                }
                let mean = p
                    .over
                    .clone()
                    .map(|i| self.measured[i] - sim[i])
                    .sum::<f64>()
                    / p.over.len().max(1) as f64;
                // On an encoder grid the recording sits on cleanly, the shift the fit's
                // measure of a miss prefers (the run in every sample's cell of the grid, near
                // its centre): the mean of the rounding errors is good to r/√(12N), the cells
                // to about r/N.
                match p.cells {
                    Some(r) if p.invariant => shift_into_cells(
                        &self.measured[p.over.clone()],
                        &sim[p.over.clone()],
                        r,
                        mean,
                    ),
                    _ => mean,
                }
            })
            .collect();
        // The runs again from their estimated starts, side by side.
        let again: Vec<usize> = (0..n).filter(|&i| !plans[i].invariant).collect();
        let (second, second_motor) = run_moved(&again, &|i| offsets[i], upto, with_motor);
        let (mut second, mut second_motor) = (second.into_iter(), second_motor.into_iter());
        let mut first_motor = first_motor.into_iter();
        plans
            .iter()
            .zip(first)
            .zip(offsets)
            .map(|((p, sim), offset)| {
                let resolution = match output {
                    Output::Measured => p.resolution,
                    Output::Unrounded => None,
                };
                let motor = first_motor.next();
                if p.invariant {
                    Run {
                        load: sim[..upto]
                            .iter()
                            .map(|&x| quantize(x + offset, resolution))
                            .collect(),
                        motor: motor.map(|th| th[..upto].iter().map(|&x| x + offset).collect()),
                    }
                } else {
                    let sim = second.next().expect("a second run");
                    Run {
                        load: sim.into_iter().map(|x| quantize(x, resolution)).collect(),
                        motor: second_motor.next(),
                    }
                }
            })
            .collect()
    }
}

/// One aligned run: the load side as the joint's encoder reads it, and the motor side where
/// it was asked for and the recording has it.
pub(crate) struct Run {
    pub(crate) load: Vec<f64>,
    pub(crate) motor: Option<Vec<f64>>,
}

/// The motor side's error: the run against the motor encoder over `range`, less its mean
/// there (a motor encoder's zero is its own: only its motion against the load's is read).
pub(crate) fn motor_misses(measured: &[f64], run: &[f64], range: Range<usize>) -> Vec<f64> {
    let n = range.len().max(1) as f64;
    let mean = range.clone().map(|i| run[i] - measured[i]).sum::<f64>() / n;
    range.map(|i| run[i] - measured[i] - mean).collect()
}

/// What an aligned run gives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Output {
    /// The model's measurement: rounded to its encoder's grid.
    Measured,
    /// The position before the rounding.
    Unrounded,
}

/// Positions on the grid of step `r` (its points at multiples of `r`, as the model rounds)
/// with noise well under the cells' size on top (the noise floor's test, at the model's phase).
pub(crate) fn on_clean_grid(measured: &[f64], r: f64) -> bool {
    if measured.is_empty() || !(r > 0.0) {
        return false;
    }
    spread_about_grid(measured, r, 0.0) < ON_GRID_SPREAD * (r / 12f64.sqrt())
}

/// Positions whose spread about a grid ([`spread_about_grid`]) is under this share of the
/// rounding's (r/√12) sit on the grid, disturbed by noise.
pub(crate) const ON_GRID_SPREAD: f64 = 0.5;

/// The RMS distance of the positions from the nearest point of the grid of step `r` whose
/// points lie at `(k + phase)·r`: about the noise σ where positions are on the grid plus noise
/// (σ well under r/4), r/√12 where they ignore it.
pub(crate) fn spread_about_grid(measured: &[f64], r: f64, phase: f64) -> f64 {
    let n = measured.len().max(1) as f64;
    let mean_square = measured
        .iter()
        .map(|&q| {
            let f = q / r - phase;
            (f - f.round()).powi(2)
        })
        .sum::<f64>()
        / n;
    r * mean_square.sqrt()
}

/// A model's miss of one sample on the grid: its distance from the sample's cell's centre
/// (the measured position's nearest grid point), and how far it lies outside the cell (± r/2)
/// counted again. The distance alone is least squares on the cells, which a model that is not
/// yet right needs (a slope everywhere, no dead zone to hide a missing effect in); the part
/// outside makes a run that leaves a cell cost more than one that stays in it, which is what
/// rounding does to the measured error.
pub(crate) fn cell_miss(x: f64, measured: f64, r: f64) -> f64 {
    miss_from_centre(x - cell_centre(measured, r), r)
}

/// A model's miss of one sample on the grid for the fit's last stage: how far its unrounded
/// position lies outside the sample's cell, and its distance from the centre only at
/// [`EDGE_CENTRE_WEIGHT`]. Least squares on the centres treats the rounding as noise of
/// r/√12 and leaves the parameters that imprecise; where the noise is well under the cells,
/// the true run stays inside every cell, and the moments it crosses from one to the next pin
/// the parameters far better. The small centre term keeps a slope inside the cells.
pub(crate) fn edge_miss(x: f64, measured: f64, r: f64) -> f64 {
    grid_miss(x - cell_centre(measured, r), r, EDGE_CENTRE_WEIGHT)
}

/// The weight of the distance from the cell's centre in [`edge_miss`].
const EDGE_CENTRE_WEIGHT: f64 = 0.1;

/// The centre of the grid cell (step `r`) a measured position lies in.
fn cell_centre(measured: f64, r: f64) -> f64 {
    r * (measured / r).round()
}

/// [`cell_miss`] of a position `d` from its cell's centre.
fn miss_from_centre(d: f64, r: f64) -> f64 {
    grid_miss(d, r, 1.0)
}

/// A position `d` from its cell's centre (step `r`): the distance at `centre_weight`, and
/// how far it lies outside the cell.
fn grid_miss(d: f64, r: f64, centre_weight: f64) -> f64 {
    centre_weight * d + d.signum() * (d.abs() - 0.5 * r).max(0.0)
}

/// The shift `o` of `run` that the fit's own measure of a miss on the grid ([`cell_miss`],
/// squared and summed) prefers. That sum is convex in `o` and its slope rises with `o`, so
/// bisection on the slope finds it from any bracket; around `start` (the mean residual) it is
/// at most a few steps wide.
fn shift_into_cells(measured: &[f64], run: &[f64], r: f64, start: f64) -> f64 {
    shift_into_cells_along(measured, run, &vec![1.0; run.len()], r, start)
}

/// [`shift_into_cells`] for a run that follows its start by `sensitivity` (per sample): the
/// start `o` the cells prefer for the run `run + o·sensitivity`. Each sample's term is still
/// convex in `o`, so the sum is, and bisection on its slope finds the least.
fn shift_into_cells_along(
    measured: &[f64],
    run: &[f64],
    sensitivity: &[f64],
    r: f64,
    start: f64,
) -> f64 {
    let centres: Vec<f64> = measured.iter().map(|&m| cell_centre(m, r)).collect();
    let slope = |o: f64| -> f64 {
        centres
            .iter()
            .zip(run)
            .zip(sensitivity)
            .map(|((&centre, &x), &s)| {
                let d = x + o * s - centre;
                // The miss's own slope: one inside the cell, two outside it.
                let rate = if d.abs() > 0.5 * r { 2.0 } else { 1.0 };
                miss_from_centre(d, r) * rate * s
            })
            .sum()
    };
    let (mut lo, mut hi) = (start - r, start + r);
    for _ in 0..20 {
        if slope(lo) <= 0.0 {
            break;
        }
        lo -= hi - lo;
    }
    for _ in 0..20 {
        if slope(hi) >= 0.0 {
            break;
        }
        hi += hi - lo;
    }
    // 1e-9 of the bracket is far below anything a grid point's position can tell.
    for _ in 0..30 {
        let mid = 0.5 * (lo + hi);
        if slope(mid) > 0.0 {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

/// How a custom term's reading of the other joints is taken from a recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum OtherJointsAt {
    /// Held over each sample's period, as a free run holds the command: the means over
    /// `[t_i, t_i+1)`, the position's midpoint and the velocity of the step to the next sample.
    OverTheSample,
    /// At the sample itself (the equation error's states): the position, and the central
    /// difference.
    TheSample,
}

/// What a custom term reads of the other joints (`th_J, w_J, u_J`, §3) over the first `upto`
/// samples of a recording: the measured position and velocity, and the command. A joint the
/// recording lacks reads as at rest at zero.
pub(crate) fn other_joints(m: &Measurement, upto: usize, at: OtherJointsAt) -> Vec<OtherJoints> {
    let n = m.len();
    let upto = upto.min(n);
    let present: [bool; N_JOINTS] = std::array::from_fn(|j| m.has(Joint::ALL[j]));
    (0..upto)
        .map(|i| {
            let next = (i + 1).min(n - 1);
            let (a, b) = match at {
                OtherJointsAt::OverTheSample if next > i => (i, next),
                _ => (i.saturating_sub(1), next),
            };
            let span = (b - a).max(1) as f64 * m.period;
            std::array::from_fn(|j| {
                if !present[j] {
                    return [0.0; 3];
                }
                let q = &m.positions;
                let w = (q[b][j] - q[a][j]) / span;
                let th = match at {
                    OtherJointsAt::OverTheSample => 0.5 * (q[i][j] + q[next][j]),
                    OtherJointsAt::TheSample => q[i][j],
                };
                [th, w, m.commands[i][j]]
            })
        })
        .collect()
}

/// How many models the twin simulates side by side.
const SIMULATION_LANES: usize = twin::actuator::SIMULATION_LANES;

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

/// The free run of every joint, its initial position estimated on `align` (see
/// [`Series::aligned`]); absent joints keep the recording's values.
pub(crate) fn aligned_free_run(
    model: &ActuatorModel,
    m: &Measurement,
    align: Range<usize>,
) -> FreeRun {
    let mut load = m.positions.clone();
    let mut motor: [Option<Vec<f64>>; N_JOINTS] = Default::default();
    for joint in m.joints() {
        let with_motor = m.motor[joint.index()].is_some();
        let Some(run) = Series::new(m, joint, align.clone())
            .aligned_runs(&[model.joint(joint)], m.len(), Output::Measured, with_motor)
            .pop()
        else {
            continue;
        };
        for (q, x) in load.iter_mut().zip(run.load) {
            q[joint.index()] = x;
        }
        motor[joint.index()] = run.motor;
    }
    FreeRun { load, motor }
}

/// A free run of every joint a recording holds, each from its estimated start: the load side
/// (the recording's own positions where it holds no joint), and the motor side where the
/// recording has a motor-side encoder.
pub(crate) struct FreeRun {
    pub(crate) load: Vec<JointVector>,
    pub(crate) motor: [Option<Vec<f64>>; N_JOINTS],
}

/// Errors on the validation part, the initial position estimated on the estimation part.
pub fn compare(model: &ActuatorModel, m: &Measurement, split: &Split) -> Comparison {
    compare_data(model, &Data::one_file(m, split))
}

/// Errors on the validation data (see [`Data`]).
pub fn compare_data(model: &ActuatorModel, data: &Data<'_>) -> Comparison {
    let m = data.validate;
    let run = aligned_free_run(model, m, data.validate_align.clone());
    let sim = &run.load;
    let range = data.validate_range.clone();
    let n = range.len().max(1) as f64;
    let present: [bool; N_JOINTS] = std::array::from_fn(|j| data.has(Joint::ALL[j]));
    let idle: [bool; N_JOINTS] = std::array::from_fn(|j| data.is_idle(Joint::ALL[j]));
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
    // An idle joint still places the tip (where it stands).
    let tip_rmse_mm = tip_joints
        .iter()
        .all(|&j| present[j.index()] || idle[j.index()])
        .then(|| {
            let tip2: f64 = range
                .map(|i| (forward(&sim[i]) - forward(&m.positions[i])).norm_squared())
                .sum();
            1000.0 * (tip2 / n).sqrt()
        });
    let motor_rmse = std::array::from_fn(|j| {
        let joint = Joint::ALL[j];
        let measured = m.motor[j].as_ref().filter(|_| data.has(joint))?;
        let misses = motor_misses(
            measured,
            run.motor[j].as_ref()?,
            data.validate_range.clone(),
        );
        Some((misses.iter().map(|e| e * e).sum::<f64>() / n).sqrt())
    });
    Comparison {
        rmse,
        fit_percent,
        tip_rmse_mm,
        present,
        idle,
        motor_rmse,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run shifted by an unknown amount and rounded: the shift the cells prefer puts the run
    /// in at least as many cells as the mean of the rounding errors does, and is as close to
    /// the truth, within a few thousandths of a step; with noise on top as well.
    #[test]
    fn the_shift_into_the_cells_is_at_least_the_mean() {
        let r = 1e-3;
        let mut noise = twin::noise::NoiseSource::new(3);
        for (case, sigma) in [(0, 0.0), (1, 0.0), (2, 0.05 * r), (3, 0.1 * r)] {
            let truth = (0.13 + 0.17 * case as f64) * r;
            let run: Vec<f64> = (0..2000)
                .map(|i| 0.05 * (i as f64 * 0.003).sin() + 0.01 * (i as f64 * 0.05).sin())
                .collect();
            let measured: Vec<f64> = run
                .iter()
                .map(|&x| r * ((x + truth) / r).round() + sigma * noise.gaussian())
                .collect();
            assert!(on_clean_grid(&measured, r), "case {case}");
            let outside = |o: f64| {
                measured
                    .iter()
                    .zip(&run)
                    .filter(|&(&m, &x)| (x + o - r * (m / r).round()).abs() > 0.5 * r)
                    .count()
            };
            let mean = measured.iter().zip(&run).map(|(m, x)| m - x).sum::<f64>() / 2000.0;
            let shift = shift_into_cells(&measured, &run, r, mean);
            assert!(outside(shift) <= outside(mean), "case {case}");
            let tolerance = if sigma == 0.0 { 5e-3 * r } else { 0.02 * r };
            assert!(
                (shift - truth).abs() < tolerance,
                "case {case}: {shift} against {truth} (the mean: {mean})"
            );
        }
        // Positions spread across the grid are not on it cleanly.
        let spread: Vec<f64> = (0..2000).map(|i| i as f64 * 1.37e-4).collect();
        assert!(!on_clean_grid(&spread, r));
    }

    /// A joint under gravity on an encoder grid, started off its cell's centre: its first
    /// samples lie in one cell, so their mean leaves the start off by a fraction of a step, and
    /// a position-dependent run keeps that error (the truth then misses by about a third of a
    /// step). Estimated through the run's sensitivity over the estimation part, the truth
    /// misses the recording by not much more than its run from the exact start does.
    #[test]
    fn a_position_dependent_run_on_a_grid_starts_where_the_cells_put_it() {
        let r = 2e-3;
        let mut truth = ActuatorModel::nominal();
        let pitch = truth.joint_mut(Joint::Pitch);
        pitch.set_effect(Effect::Gravity { g: 0.67, p: -0.05 });
        pitch.set_effect(Effect::Quantization { r });
        let period = 0.02;
        let commands = crate::excitation::standard_excitation(30.0, period);
        for (seed, off) in [(1, 0.37), (2, -0.21), (3, 0.45)] {
            let mut start = twin::board::HOME;
            start[0] = r * ((start[0] / r).round() + off);
            let noise = twin::actuator::MeasurementNoise {
                std: [0.05 * r, 1e-5, 1e-5, 1e-5],
                seed,
            };
            let m = Measurement::simulated(&truth, start, commands.clone(), period, Some(&noise));
            let exact = Measurement::simulated(&truth, start, commands.clone(), period, None);
            let split = Split::default_for(m.len());
            let from_exact_start = (split
                .validate
                .clone()
                .map(|i| (exact.positions[i][0] - m.positions[i][0]).powi(2))
                .sum::<f64>()
                / split.validate.len() as f64)
                .sqrt();
            let estimated = compare_data(&truth, &Data::one_file(&m, &split)).rmse[0];
            assert!(
                estimated <= 2.0 * from_exact_start,
                "start {off} steps off the centre: {estimated:e} against {from_exact_start:e} from the exact start"
            );
        }
    }

    #[test]
    fn outside_a_cell_the_miss_grows_with_the_distance() {
        let r = 1.0;
        // Inside the cell of 3 (2.5 to 3.5): its distance from the centre.
        assert!((cell_miss(3.2, 3.04, r) - 0.2).abs() < 1e-12);
        // Past its edge: the distance beyond it counted again.
        assert!((cell_miss(3.9, 2.98, r) - (0.4 + 0.9)).abs() < 1e-12);
        assert!((cell_miss(2.0, 3.0, r) + (0.5 + 1.0)).abs() < 1e-12);
    }
}
