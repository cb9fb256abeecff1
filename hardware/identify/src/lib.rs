//! System identification: compare the twin with a measurement, find which effect of the
//! catalogue is missing, fit it.
//!
//! - Errors are always of a **free-run** simulation (the model driven by the measured commands
//!   from the first measured pose, never corrected by the measurement), and reported on the
//!   validation part of the file (the last 30 % by default, [`Split`]).
//! - Joints are independent in the model, so every fit is per joint.
//! - Continuous parameters are fitted by Levenberg–Marquardt on the estimation part, in a
//!   transformed space that keeps them in bounds (`ln` of each positive parameter). The delay
//!   is searched on the 1 ms grid; the encoder resolution is read off the data, because the
//!   error is a step function of it.

use std::ops::Range;

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra_lm::{DMatrix, DVector, Dyn, Owned};

use twin::actuator::{
    ActuatorModel, Effect, EffectKind, JointModel, STEP, simulate, simulate_joint,
};
use twin::joints::{Joint, JointVector, N_JOINTS};
use twin::kinematics::forward;
use twin::measurement::Measurement;

/// Fraction of the samples used to estimate parameters; the rest validates.
pub const ESTIMATE_FRACTION: f64 = 0.7;
/// Longest delay the grid search tries.
pub const MAX_FIT_DELAY_MS: usize = 60;
/// A candidate is significant only if it removes at least this fraction of its joint's
/// validation RMSE...
pub const MIN_IMPROVEMENT: f64 = 0.10;
/// ...and lowers the joint's validation AIC by at least this much.
pub const MIN_AIC_DROP: f64 = 10.0;
/// Ranking penalty per parameter beyond the first, in fractions of error removed.
pub const PARSIMONY: f64 = 0.01;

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
fn initial_offsets(sim: &[JointVector], m: &Measurement, range: Range<usize>) -> JointVector {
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
fn resolution(model: &JointModel) -> Option<f64> {
    match model.effect(EffectKind::Quantization) {
        Some(Effect::Quantization { r }) if *r > 0.0 => Some(*r),
        _ => None,
    }
}

fn without_quantization(model: &JointModel) -> JointModel {
    let mut m = model.clone();
    m.remove_effect(EffectKind::Quantization);
    m
}

fn quantize(x: f64, r: Option<f64>) -> f64 {
    match r {
        Some(r) => r * (x / r).round(),
        None => x,
    }
}

/// The free run with its initial position estimated on `estimate`: simulated without the
/// encoder's rounding, shifted by the mean residual, then rounded. The shift must come
/// before the rounding, or it would move the staircase off the encoder's grid.
fn aligned_free_run(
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

/// One joint's series, as the fits see it.
struct JointData<'a> {
    commands: Vec<f64>,
    measured: Vec<f64>,
    period: f64,
    split: &'a Split,
}

impl<'a> JointData<'a> {
    fn new(m: &Measurement, joint: Joint, split: &'a Split) -> Self {
        let j = joint.index();
        JointData {
            commands: m.commands.iter().map(|u| u[j]).collect(),
            measured: m.positions.iter().map(|q| q[j]).collect(),
            period: m.period,
            split,
        }
    }

    fn simulate(&self, model: &JointModel, upto: usize) -> Vec<f64> {
        simulate_joint(model, self.measured[0], &self.commands[..upto], self.period)
    }

    /// Mean of measured − simulated on the estimation part (see [`initial_offsets`]).
    fn offset(&self, sim: &[f64]) -> f64 {
        let r = &self.split.estimate;
        r.clone().map(|i| self.measured[i] - sim[i]).sum::<f64>() / r.len().max(1) as f64
    }

    /// Residuals on the estimation part.
    fn estimation_residuals(&self, model: &JointModel) -> Vec<f64> {
        let r = &self.split.estimate;
        let sim = self.aligned(model, r.end);
        r.clone().map(|i| sim[i] - self.measured[i]).collect()
    }

    /// The free run up to `upto`, its initial position estimated (see [`aligned_free_run`]).
    fn aligned(&self, model: &JointModel, upto: usize) -> Vec<f64> {
        let sim = self.simulate(&without_quantization(model), upto);
        let offset = self.offset(&sim);
        let r = resolution(model);
        sim.into_iter().map(|x| quantize(x + offset, r)).collect()
    }

    /// Sum of squares on the validation part (free run over the whole file).
    fn validation_rss(&self, model: &JointModel) -> f64 {
        let sim = self.aligned(model, self.measured.len());
        self.split
            .validate
            .clone()
            .map(|i| (sim[i] - self.measured[i]).powi(2))
            .sum()
    }
}

/// The parameters LM moves, in transformed space. Delay and quantization are not among them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Slot {
    K,
    Tau,
    Effect(EffectKind, usize),
}

fn is_searched(kind: EffectKind) -> bool {
    matches!(kind, EffectKind::Delay | EffectKind::Quantization)
}

fn slots(model: &JointModel) -> Vec<Slot> {
    let mut s = vec![Slot::K, Slot::Tau];
    for e in model.effects() {
        if !is_searched(e.kind()) {
            s.extend((0..e.kind().parameter_names().len()).map(|i| Slot::Effect(e.kind(), i)));
        }
    }
    s
}

/// Natural value → unbounded coordinate. tau > 1 ms, everything else > 0.
fn to_theta(slot: Slot, v: f64) -> f64 {
    match slot {
        Slot::Tau => (v - STEP).max(1e-12).ln(),
        _ => v.max(1e-12).ln(),
    }
}

fn from_theta(slot: Slot, t: f64) -> f64 {
    match slot {
        Slot::Tau => STEP + t.exp(),
        _ => t.exp(),
    }
}

fn get(model: &JointModel, slot: Slot) -> f64 {
    match slot {
        Slot::K => model.k,
        Slot::Tau => model.tau,
        Slot::Effect(kind, i) => model
            .effect(kind)
            .expect("slot of a present effect")
            .parameters()[i],
    }
}

fn with_values(template: &JointModel, slots: &[Slot], values: &[f64]) -> JointModel {
    let mut m = template.clone();
    for (&slot, &v) in slots.iter().zip(values) {
        match slot {
            Slot::K => m.k = v,
            Slot::Tau => m.tau = v,
            Slot::Effect(kind, i) => {
                let mut p = m.effect(kind).expect("present").parameters();
                p[i] = v;
                m.set_effect(kind.with_parameters(&p));
            }
        }
    }
    m
}

struct Problem<'a, 'b> {
    data: &'b JointData<'a>,
    template: JointModel,
    slots: Vec<Slot>,
    theta: DVector<f64>,
}

impl Problem<'_, '_> {
    fn model_at(&self, theta: &DVector<f64>) -> JointModel {
        let values: Vec<f64> = self
            .slots
            .iter()
            .zip(theta.iter())
            .map(|(&s, &t)| from_theta(s, t))
            .collect();
        with_values(&self.template, &self.slots, &values)
    }

    fn residuals_at(&self, theta: &DVector<f64>) -> DVector<f64> {
        DVector::from_vec(self.data.estimation_residuals(&self.model_at(theta)))
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_, '_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.theta.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let r = self.residuals_at(&self.theta);
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        // Forward differences: the simulator has no derivatives of its own.
        let r0 = self.residuals_at(&self.theta);
        let mut jac = DMatrix::zeros(r0.len(), self.theta.len());
        for c in 0..self.theta.len() {
            let h = 1e-5 * self.theta[c].abs().max(1.0);
            let mut t = self.theta.clone();
            t[c] += h;
            let r = self.residuals_at(&t);
            jac.set_column(c, &((r - &r0) / h));
        }
        jac.iter().all(|v| v.is_finite()).then_some(jac)
    }
}

/// One parameter as fitted, with its standard error (natural units).
#[derive(Clone, Debug, PartialEq)]
pub struct FittedParameter {
    /// `k`, `tau`, or `effect.parameter` (`coulomb.c`).
    pub name: String,
    pub value: f64,
    pub std_error: f64,
}

/// A fitted joint model and what the fit knows about its parameters.
#[derive(Clone, Debug)]
pub struct JointFit {
    pub model: JointModel,
    /// Every parameter LM moved (delay and resolution are searched, so not among them).
    pub parameters: Vec<FittedParameter>,
    /// Sum of squared residuals on the estimation part.
    pub estimation_rss: f64,
}

fn slot_name(slot: Slot) -> String {
    match slot {
        Slot::K => "k".into(),
        Slot::Tau => "tau".into(),
        Slot::Effect(kind, i) => format!("{}.{}", kind, kind.parameter_names()[i]),
    }
}

fn sum_sq(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum()
}

/// LM from the template's current values; the template's searched effects stay as they are.
fn least_squares(data: &JointData<'_>, template: &JointModel) -> JointFit {
    let slots = slots(template);
    let theta = DVector::from_iterator(
        slots.len(),
        slots.iter().map(|&s| to_theta(s, get(template, s))),
    );
    let problem = Problem {
        data,
        template: template.clone(),
        slots: slots.clone(),
        theta,
    };
    let (problem, _report) = LevenbergMarquardt::new()
        .with_patience(30)
        .minimize(problem);
    let model = problem.model_at(&problem.theta);
    let residuals = data.estimation_residuals(&model);
    let rss = sum_sq(&residuals);
    // Standard errors: σ²(JᵀJ)⁻¹ in θ, carried to natural units by the transform's slope.
    let dof = (residuals.len().saturating_sub(slots.len())).max(1) as f64;
    let parameters = problem
        .jacobian()
        .and_then(|j| (j.transpose() * &j).try_inverse())
        .map(|cov| {
            slots
                .iter()
                .enumerate()
                .map(|(i, &s)| {
                    let slope =
                        from_theta(s, problem.theta[i]) - if s == Slot::Tau { STEP } else { 0.0 };
                    FittedParameter {
                        name: slot_name(s),
                        value: get(&model, s),
                        std_error: (rss / dof * cov[(i, i)].max(0.0)).sqrt() * slope,
                    }
                })
                .collect()
        })
        .unwrap_or_default();
    JointFit {
        model,
        parameters,
        estimation_rss: rss,
    }
}

/// Starting values tried for a newly added effect (several, because friction and backlash
/// fits have local minima), in joint units.
fn initial_guesses(kind: EffectKind, joint: Joint, data: &JointData<'_>) -> Vec<Effect> {
    let scale = if joint == Joint::Insertion { 0.1 } else { 1.0 };
    match kind {
        EffectKind::Coulomb => vec![
            Effect::Coulomb { c: 0.05 * scale },
            Effect::Coulomb { c: 0.5 * scale },
        ],
        EffectKind::Stribeck => [(0.2, 0.02), (1.0, 0.02), (0.2, 0.1), (1.0, 0.1)]
            .iter()
            .map(|&(s, vs)| Effect::Stribeck {
                s: s * scale,
                vs: vs * scale,
            })
            .collect(),
        EffectKind::Gravity => vec![Effect::Gravity { g: 0.3 }, Effect::Gravity { g: 2.0 }],
        EffectKind::Backlash => vec![
            Effect::Backlash { b: 0.0005 * scale },
            Effect::Backlash { b: 0.003 * scale },
        ],
        EffectKind::AccelLimit => {
            // From the largest acceleration the measurement shows.
            let p2 = data.period * data.period;
            let peak = data
                .measured
                .windows(3)
                .map(|w| ((w[2] - 2.0 * w[1] + w[0]) / p2).abs())
                .fold(0.0, f64::max);
            let peak = if peak > 0.0 { peak } else { 10.0 * scale };
            vec![
                Effect::AccelLimit { a: 0.5 * peak },
                Effect::AccelLimit { a: 1.0 * peak },
            ]
        }
        EffectKind::Delay => vec![Effect::Delay { d: 0.0 }],
        EffectKind::Quantization => vec![Effect::Quantization {
            r: estimate_resolution(&data.measured),
        }],
    }
}

/// The encoder resolution the data shows: the largest step `r` such that the sample-to-sample
/// changes lie on its multiples (|mean of e^{2πiΔq/r}| high). Changes, not values, because
/// they are small multiples of `r`, so the test is not thrown off by a slightly wrong `r`.
/// Searched below a third of the changes' spread (above it every `r` looks coherent).
/// Returns a tiny step when there is nothing to find.
/// |mean of e^{2πix/r}|: 1 when every x is a multiple of r, near 0 when they ignore r.
fn grid_coherence(xs: &[f64], r: f64) -> f64 {
    let (mut c, mut s) = (0.0, 0.0);
    for &x in xs {
        let (sin, cos) = (std::f64::consts::TAU * x / r).sin_cos();
        c += cos;
        s += sin;
    }
    (c * c + s * s).sqrt() / xs.len().max(1) as f64
}

pub fn estimate_resolution(values: &[f64]) -> f64 {
    let diffs: Vec<f64> = values.windows(2).map(|w| w[1] - w[0]).collect();
    if diffs.is_empty() {
        return 1e-6;
    }
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    let spread =
        (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / diffs.len() as f64).sqrt();
    let coherence = |r: f64| grid_coherence(&diffs, r);
    // Scan in 0.5 % steps from spread/3 down to spread/3000 (finer steps hide in the noise).
    // Multiples of r are multiples of r/2, r/3, ... as well, so take the largest step that
    // is nearly as coherent as the best one.
    let mut scan = Vec::new();
    let mut r = spread / 3.0;
    while r > spread / 3000.0 && r > 0.0 {
        scan.push((r, coherence(r)));
        r *= 0.995;
    }
    let top = scan.iter().map(|&(_, c)| c).fold(0.0, f64::max);
    let Some(&(coarse, _)) = scan.iter().find(|&&(_, c)| c >= 0.8 * top) else {
        return 1e-6;
    };
    // The model quantizes absolute positions, so r must be right to about r/|q|: refine on
    // the values themselves, whose coherence peaks sharply at the true step.
    let best_near = |centre: f64, half_width: i32, step: f64| {
        (-half_width..=half_width)
            .map(|k| centre * (1.0 + k as f64 * step))
            .map(|r| (r, grid_coherence(values, r)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(centre, |(r, _)| r)
    };
    // The coarse step can be a few per cent high; the peak is about 1e-4 wide (relative).
    let near = best_near(coarse, 1000, 4e-5);
    best_near(near, 40, 2e-6)
}

/// Fits the template (its base and every effect it has) to one joint of the data.
fn fit_joint_data(data: &JointData<'_>, template: &JointModel) -> JointFit {
    let mut template = template.clone();
    if template.effect(EffectKind::Quantization).is_some() {
        template.set_effect(Effect::Quantization {
            r: estimate_resolution(&data.measured[data.split.estimate.clone()]),
        });
    }
    if template.effect(EffectKind::Delay).is_none() {
        return least_squares(data, &template);
    }
    // Delay on the 1 ms grid, each delay with the other parameters refitted (the base
    // absorbs part of a delay, so they cannot stay as they were): every 5 ms first, then
    // every 1 ms around the best.
    let fit_at = |d: usize| {
        least_squares(
            data,
            &template
                .clone()
                .with_effect(Effect::Delay { d: d as f64 * STEP }),
        )
    };
    let best_of = |fits: Vec<(usize, JointFit)>| {
        fits.into_iter()
            .min_by(|a, b| a.1.estimation_rss.total_cmp(&b.1.estimation_rss))
            .expect("non-empty")
    };
    let (coarse, _) = best_of(
        (0..=MAX_FIT_DELAY_MS)
            .step_by(5)
            .map(|d| (d, fit_at(d)))
            .collect(),
    );
    let lo = coarse.saturating_sub(4);
    let hi = (coarse + 4).min(MAX_FIT_DELAY_MS);
    best_of((lo..=hi).map(|d| (d, fit_at(d))).collect()).1
}

/// Refits `model`'s joint `joint` (base first, then with its effects), best of all starts.
pub fn fit_joint(model: &JointModel, joint: Joint, m: &Measurement, split: &Split) -> JointFit {
    let data = JointData::new(m, joint, split);
    fit_joint_data(&data, model)
}

/// One candidate of [`diagnose`]: the model with one more effect on one joint.
#[derive(Clone, Debug)]
pub struct Candidate {
    pub effect: EffectKind,
    pub joint: Joint,
    /// The whole model with the candidate added and fitted.
    pub model: ActuatorModel,
    pub comparison: Comparison,
    /// Fraction of the joint's baseline validation RMSE removed (may be negative).
    pub improvement: f64,
    /// Change of the joint's validation AIC (negative is better).
    pub aic_change: f64,
    pub significant: bool,
    pub params: Vec<(String, f64)>,
    /// The whole joint's fitted parameters, with standard errors.
    pub parameters: Vec<FittedParameter>,
    pub evidence: String,
}

#[derive(Clone, Debug)]
pub struct Diagnosis {
    /// The input model with every joint's parameters refitted: the best model without
    /// anything added.
    pub baseline_model: ActuatorModel,
    pub baseline: Comparison,
    /// Best first.
    pub candidates: Vec<Candidate>,
}

/// AIC of Gaussian residuals: n·ln(RSS/n) + 2p.
fn aic(rss: f64, n: usize, params: usize) -> f64 {
    let n = n.max(1) as f64;
    n * (rss.max(1e-300) / n).ln() + 2.0 * params as f64
}

fn free_parameters(model: &JointModel) -> usize {
    2 + model
        .effects()
        .iter()
        .map(|e| e.kind().parameter_names().len())
        .sum::<usize>()
}

/// Refits the model as it is, every joint.
pub fn refit(model: &ActuatorModel, m: &Measurement, split: &Split) -> ActuatorModel {
    let fits = refit_joints(model, m, split);
    ActuatorModel {
        joints: fits.map(|f| f.model),
    }
}

/// Refits every joint of the model as it is, one thread per joint.
fn refit_joints(model: &ActuatorModel, m: &Measurement, split: &Split) -> [JointFit; N_JOINTS] {
    std::thread::scope(|scope| {
        let handles = Joint::ALL.map(|j| {
            let jm = model.joint(j).clone();
            scope.spawn(move || fit_joint(&jm, j, m, split))
        });
        handles.map(|h| h.join().expect("fit thread"))
    })
}

/// Adds `kind` to `base` and fits it from each starting value; the best fit wins.
fn add_and_fit(
    data: &JointData<'_>,
    base: &JointModel,
    kind: EffectKind,
    joint: Joint,
) -> JointFit {
    initial_guesses(kind, joint, data)
        .into_iter()
        .map(|e| fit_joint_data(data, &base.clone().with_effect(e)))
        .min_by(|a, b| a.estimation_rss.total_cmp(&b.estimation_rss))
        .expect("at least one start")
}

/// Tries every (effect, joint) of the catalogue the model lacks, refits, and ranks them by
/// how much of the joint's validation error they remove.
pub fn diagnose(model: &ActuatorModel, m: &Measurement, split: &Split) -> Diagnosis {
    let baseline_model = refit(model, m, split);
    let baseline = compare(&baseline_model, m, split);
    let diags = diagnostics(&baseline_model, m, split);
    let diags = &diags;
    let n_val = split.validate.len();
    let mut candidates: Vec<Candidate> = std::thread::scope(|scope| {
        let handles: Vec<_> = Joint::ALL
            .into_iter()
            .map(|joint| {
                let base = baseline_model.joint(joint).clone();
                let baseline_model = &baseline_model;
                let baseline = &baseline;
                scope.spawn(move || {
                    let data = JointData::new(m, joint, split);
                    let base_rss = data.validation_rss(&base);
                    let base_aic = aic(base_rss, n_val, free_parameters(&base));
                    let mut out = Vec::new();
                    for kind in EffectKind::ALL {
                        if !kind.applies_to(joint) || base.effect(kind).is_some() {
                            continue;
                        }
                        let fit = add_and_fit(&data, &base, kind, joint);
                        let mut whole = baseline_model.clone();
                        whole.joints[joint.index()] = fit.model.clone();
                        let comparison = compare(&whole, m, split);
                        let j = joint.index();
                        let improvement = if baseline.rmse[j] > 0.0 {
                            1.0 - comparison.rmse[j] / baseline.rmse[j]
                        } else {
                            0.0
                        };
                        let cand_rss = data.validation_rss(&fit.model);
                        let aic_change =
                            aic(cand_rss, n_val, free_parameters(&fit.model)) - base_aic;
                        let significant =
                            improvement >= MIN_IMPROVEMENT && aic_change <= -MIN_AIC_DROP;
                        let effect = fit.model.effect(kind).expect("added");
                        let params: Vec<(String, f64)> = kind
                            .parameter_names()
                            .iter()
                            .map(|n| n.to_string())
                            .zip(effect.parameters())
                            .collect();
                        let evidence = evidence(
                            kind,
                            &diags[j],
                            baseline.rmse[j],
                            comparison.rmse[j],
                            &params,
                            significant,
                        );
                        out.push(Candidate {
                            effect: kind,
                            joint,
                            model: whole,
                            comparison,
                            improvement,
                            aic_change,
                            significant,
                            params,
                            parameters: fit.parameters,
                            evidence,
                        });
                    }
                    out
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("candidate thread"))
            .collect()
    });
    // Best first; between near-equals the simpler effect wins (a Stribeck term with a large
    // breakaway speed is Coulomb friction with a spare parameter).
    let rank =
        |c: &Candidate| c.improvement - PARSIMONY * (c.effect.parameter_names().len() - 1) as f64;
    candidates.sort_by(|a, b| rank(b).total_cmp(&rank(a)));
    Diagnosis {
        baseline_model,
        baseline,
        candidates,
    }
}

fn evidence(
    kind: EffectKind,
    diag: &JointDiagnostics,
    before: f64,
    after: f64,
    params: &[(String, f64)],
    significant: bool,
) -> String {
    let joint = diag.joint;
    let unit = joint.unit();
    let values: Vec<String> = params
        .iter()
        .map(|(n, v)| format!("{n} = {v:.4}"))
        .collect();
    let share = if before > 0.0 {
        100.0 * (1.0 - after / before)
    } else {
        0.0
    };
    format!(
        "{}; adding {kind} ({}) on {joint} with {} takes the {joint} validation RMSE from {before:.2e} to {after:.2e} {unit} ({share:.0} % removed){}",
        symptom(kind, diag, params),
        kind.meaning(),
        values.join(", "),
        if significant { "" } else { "; not significant" }
    )
}

/// What the baseline's residual shows that this effect would explain, in numbers.
fn symptom(kind: EffectKind, d: &JointDiagnostics, params: &[(String, f64)]) -> String {
    let joint = d.joint;
    let unit = joint.unit();
    let p = if d.time.len() > 1 {
        d.time[1] - d.time[0]
    } else {
        1.0
    };
    // The residual's rate: what the model gets wrong about the joint's velocity, over five
    // samples so that encoder noise does not swamp it.
    let rate: Vec<f64> = d
        .residual
        .windows(6)
        .map(|w| (w[5] - w[0]) / (5.0 * p))
        .collect();
    let mean = |xs: &mut dyn Iterator<Item = f64>| {
        let (s, n) = xs.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
        if n > 0 { s / n as f64 } else { 0.0 }
    };
    let n = rate.len();
    match kind {
        EffectKind::Coulomb | EffectKind::Stribeck => {
            let vmax = d.velocity.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            let band = 0.15 * vmax;
            let above = mean(
                &mut (0..n)
                    .filter(|&i| d.velocity[i] > 0.0 && d.velocity[i] < band)
                    .map(|i| rate[i]),
            );
            let below = mean(
                &mut (0..n)
                    .filter(|&i| d.velocity[i] < 0.0 && d.velocity[i] > -band)
                    .map(|i| rate[i]),
            );
            format!(
                "the residual's rate jumps by {:.3} {unit}/s where the {joint} velocity changes sign",
                below - above
            )
        }
        EffectKind::Delay => {
            let (lag, r) = d
                .command_correlation
                .iter()
                .copied()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .unwrap_or((0.0, 0.0));
            format!(
                "the residual's rate follows the {joint} command best {:.0} ms later (r = {r:.2})",
                lag * 1000.0
            )
        }
        EffectKind::Gravity => {
            // Under a velocity loop a load torque shows in the position as its running integral.
            let mut integral = 0.0;
            let load: Vec<f64> = d
                .measured
                .iter()
                .map(|q| {
                    integral += q.sin() * p;
                    integral
                })
                .collect();
            format!(
                "the residual follows the running integral of sin({joint}) with r = {:.2}",
                correlation(&d.residual, &load).abs()
            )
        }
        EffectKind::Backlash => {
            let after = mean(
                &mut (0..n)
                    .filter(|&i| d.since_reversal[i] < 0.1)
                    .map(|i| rate[i].abs()),
            );
            let elsewhere = mean(
                &mut (0..n)
                    .filter(|&i| d.since_reversal[i] >= 0.1)
                    .map(|i| rate[i].abs()),
            );
            format!(
                "the residual moves at {after:.2e} {unit}/s in the 100 ms after a command reversal against {elsewhere:.2e} elsewhere"
            )
        }
        EffectKind::AccelLimit => {
            let mut acc: Vec<f64> = d.acceleration[..n].iter().map(|a| a.abs()).collect();
            acc.sort_by(f64::total_cmp);
            let threshold = acc.get(n * 9 / 10).copied().unwrap_or(0.0);
            let high = mean(
                &mut (0..n)
                    .filter(|&i| d.acceleration[i].abs() >= threshold)
                    .map(|i| rate[i].abs()),
            );
            let rest = mean(
                &mut (0..n)
                    .filter(|&i| d.acceleration[i].abs() < threshold)
                    .map(|i| rate[i].abs()),
            );
            format!(
                "the residual moves at {high:.2e} {unit}/s in the 10 % of samples with the largest acceleration against {rest:.2e} elsewhere"
            )
        }
        EffectKind::Quantization => {
            let r = params.first().map_or(0.0, |p| p.1);
            format!("the measured {joint} positions lie on a grid of {r:.3e} {unit}")
        }
    }
}

/// Result of [`fit`].
#[derive(Clone, Debug)]
pub struct FitResult {
    pub before: Comparison,
    pub after: Comparison,
    pub model: ActuatorModel,
    /// Per joint, every fitted parameter with its standard error.
    pub parameters: [Vec<FittedParameter>; N_JOINTS],
}

/// Adds the effects (with starting values) and refits every joint; the base is refitted first.
pub fn fit(
    model: &ActuatorModel,
    m: &Measurement,
    split: &Split,
    add: &[(EffectKind, Joint)],
) -> Result<FitResult, String> {
    if let Some((kind, joint)) = add.iter().find(|(k, j)| !k.applies_to(*j)) {
        return Err(format!("{kind} does not apply to {joint}"));
    }
    let before = compare(model, m, split);
    let mut fits = refit_joints(model, m, split);
    for &(kind, joint) in add {
        let data = JointData::new(m, joint, split);
        let base = fits[joint.index()].model.clone();
        fits[joint.index()] = add_and_fit(&data, &base, kind, joint);
    }
    let fitted = ActuatorModel {
        joints: fits.clone().map(|f| f.model),
    };
    let after = compare(&fitted, m, split);
    Ok(FitResult {
        before,
        after,
        model: fitted,
        parameters: fits.map(|f| f.parameters),
    })
}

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
    /// Correlation of the residual's change with the command `lag` seconds earlier.
    pub command_correlation: Vec<(f64, f64)>,
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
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
    let sim = aligned_free_run(model, m, split.estimate.clone());
    let n = m.len();
    let p = m.period;
    Joint::ALL
        .iter()
        .map(|&joint| {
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
            let mut last_reversal = 0.0;
            let mut sign = 0.0;
            let since_reversal = m
                .commands
                .iter()
                .enumerate()
                .map(|(i, u)| {
                    let s = u[j].signum();
                    if u[j] != 0.0 && s != sign {
                        sign = s;
                        last_reversal = i as f64 * p;
                    }
                    i as f64 * p - last_reversal
                })
                .collect();
            // The residual's rate against the command at each lag: a delay shows as a peak away
            // from zero.
            let rate: Vec<f64> = residual.windows(2).map(|w| (w[1] - w[0]) / p).collect();
            let command: Vec<f64> = m.commands.iter().map(|u| u[j]).collect();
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
                command_correlation,
            }
        })
        .collect()
}

/// JSON forms of the results, as `rig calibrate --json` prints them.
pub mod json {
    use serde_json::{Map, Value, json};

    use super::*;

    fn per_joint(v: &JointVector) -> Value {
        Value::Object(
            Joint::ALL
                .iter()
                .map(|j| (j.name().to_string(), json!(v[j.index()])))
                .collect(),
        )
    }

    pub fn comparison(c: &Comparison) -> Value {
        json!({"rmse": per_joint(&c.rmse), "fit_percent": per_joint(&c.fit_percent), "tip_rmse_mm": c.tip_rmse_mm})
    }

    pub fn model(m: &ActuatorModel) -> Value {
        let mut joints = Map::new();
        for j in Joint::ALL {
            let jm = m.joint(j);
            let effects: Map<String, Value> = jm
                .effects()
                .iter()
                .map(|e| {
                    let params: Map<String, Value> = e
                        .kind()
                        .parameter_names()
                        .iter()
                        .zip(e.parameters())
                        .map(|(n, v)| (n.to_string(), json!(v)))
                        .collect();
                    (e.kind().name().to_string(), Value::Object(params))
                })
                .collect();
            joints.insert(
                j.name().into(),
                json!({"k": jm.k, "tau": jm.tau, "effects": effects}),
            );
        }
        Value::Object(joints)
    }

    pub fn diagnosis(d: &Diagnosis) -> Value {
        let candidates: Vec<Value> = d
            .candidates
            .iter()
            .map(|c| {
                let params: Map<String, Value> = c
                    .params
                    .iter()
                    .map(|(n, v)| (n.clone(), json!(v)))
                    .collect();
                json!({
                    "effect": c.effect.name(),
                    "joint": c.joint.name(),
                    "rmse": per_joint(&c.comparison.rmse),
                    "tip_rmse_mm": c.comparison.tip_rmse_mm,
                    "improvement": c.improvement,
                    "significant": c.significant,
                    "params": params,
                    "evidence": c.evidence,
                })
            })
            .collect();
        json!({"baseline": comparison(&d.baseline), "candidates": candidates})
    }

    pub fn fit_result(f: &FitResult) -> Value {
        json!({"before": comparison(&f.before), "after": comparison(&f.after), "model": model(&f.model)})
    }
}

/// The workbench's standard excitation, as velocity commands: two sines per joint whose
/// positions stay centred on the start pose (so from home the tool stays well inside the
/// workspace cone), slow stretches and reversals for friction and backlash, and a square
/// wave whose steps wake the acceleration limit. Record it on the rig with `rig record`.
pub fn standard_excitation(seconds: f64, period: f64) -> Vec<JointVector> {
    // Per joint: (position amplitude, angular frequency) twice, and the square wave's height.
    const WAVES: [[(f64, f64); 2]; N_JOINTS] = [
        [(0.12, 1.1), (0.03, 3.7)],
        [(0.10, 0.9), (0.03, 2.9)],
        [(0.02, 1.3), (0.006, 4.1)],
        [(0.6, 1.7), (0.08, 5.3)],
    ];
    const SQUARE: JointVector = [0.05, 0.05, 0.004, 0.2];
    let n = (seconds / period).round() as usize;
    (0..n)
        .map(|i| {
            let t = i as f64 * period;
            let square = if (t * 0.7).fract() < 0.5 { 1.0 } else { -1.0 };
            std::array::from_fn(|j| {
                WAVES[j]
                    .iter()
                    .map(|&(a, w)| a * w * (w * t).cos())
                    .sum::<f64>()
                    + SQUARE[j] * square
            })
        })
        .collect()
}

#[test]
fn the_standard_excitation_stays_in_the_workspace() {
    let commands = standard_excitation(60.0, 0.01);
    let q = simulate(
        &ActuatorModel::nominal(),
        twin::board::HOME,
        &commands,
        0.01,
        None,
    );
    assert!(q.iter().all(twin::kinematics::in_workspace));
    let limits = twin::joints::velocity_limits();
    assert!(
        commands
            .iter()
            .all(|u| (0..N_JOINTS).all(|j| u[j].abs() <= limits[j]))
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use twin::actuator::MeasurementNoise;
    use twin::board::HOME;

    fn measure(truth: &ActuatorModel, seconds: f64) -> Measurement {
        let period = 0.01;
        let commands = standard_excitation(seconds, period);
        let noise = MeasurementNoise {
            std: [1e-4, 1e-4, 2e-5, 1e-4],
            seed: 3,
        };
        let positions = simulate(truth, HOME, &commands, period, Some(&noise));
        Measurement {
            period,
            commands,
            positions,
            extra: Vec::new(),
        }
    }

    fn hidden(effect: Effect, joint: Joint) -> ActuatorModel {
        let mut m = ActuatorModel::nominal();
        m.joint_mut(joint).set_effect(effect);
        m
    }

    fn check_found(effect: Effect, joint: Joint) {
        let truth = hidden(effect, joint);
        let m = measure(&truth, 30.0);
        let split = Split::default_for(m.len());
        let d = diagnose(&ActuatorModel::nominal(), &m, &split);
        let top = &d.candidates[0];
        let listing: Vec<String> = d
            .candidates
            .iter()
            .take(4)
            .map(|c| {
                format!(
                    "{}:{} {:.3} {}",
                    c.effect, c.joint, c.improvement, c.significant
                )
            })
            .collect();
        assert_eq!(
            (top.effect, top.joint),
            (effect.kind(), joint),
            "ranking: {listing:?}"
        );
        assert!(top.significant, "{}", top.evidence);
        let true_rmse = compare(&truth, &m, &split).rmse[joint.index()];
        assert!(
            top.comparison.rmse[joint.index()] <= 1.5 * true_rmse.max(1e-12),
            "{} vs true {}",
            top.comparison.rmse[joint.index()],
            true_rmse
        );
        for ((name, got), want) in top.params.iter().zip(effect.parameters()) {
            assert!(
                (got - want).abs() <= 0.15 * want,
                "{name}: fitted {got}, truth {want}"
            );
        }
    }

    #[test]
    fn finds_a_hidden_coulomb_friction() {
        check_found(Effect::Coulomb { c: 0.35 }, Joint::Yaw);
    }

    #[test]
    fn finds_a_hidden_delay() {
        check_found(Effect::Delay { d: 0.018 }, Joint::Pitch);
    }

    #[test]
    fn finds_a_hidden_gravity_load() {
        check_found(Effect::Gravity { g: 1.5 }, Joint::Pitch);
    }

    #[test]
    fn finds_a_hidden_backlash() {
        check_found(Effect::Backlash { b: 0.0008 }, Joint::Insertion);
    }

    #[test]
    fn finds_a_hidden_encoder_resolution() {
        check_found(Effect::Quantization { r: 0.0015 }, Joint::Roll);
    }

    #[test]
    fn finds_a_hidden_stribeck_breakaway() {
        check_found(Effect::Stribeck { s: 1.2, vs: 0.04 }, Joint::Yaw);
    }

    #[test]
    fn finds_a_hidden_acceleration_limit() {
        check_found(Effect::AccelLimit { a: 6.0 }, Joint::Roll);
    }

    #[test]
    fn nothing_hidden_means_nothing_significant() {
        let m = measure(&ActuatorModel::nominal(), 30.0);
        let d = diagnose(&ActuatorModel::nominal(), &m, &Split::default_for(m.len()));
        let significant: Vec<String> = d
            .candidates
            .iter()
            .filter(|c| c.significant)
            .map(|c| c.evidence.clone())
            .collect();
        assert!(significant.is_empty(), "{significant:?}");
    }

    #[test]
    fn two_hidden_effects_are_found_one_after_the_other() {
        let mut truth = ActuatorModel::nominal();
        truth
            .joint_mut(Joint::Yaw)
            .set_effect(Effect::Coulomb { c: 0.4 });
        truth
            .joint_mut(Joint::Pitch)
            .set_effect(Effect::Delay { d: 0.015 });
        let m = measure(&truth, 30.0);
        let split = Split::default_for(m.len());
        let total = |c: &Comparison| c.tip_rmse_mm;
        let mut model = ActuatorModel::nominal();
        let mut errors = vec![total(&compare(&refit(&model, &m, &split), &m, &split))];
        let mut found = Vec::new();
        for _ in 0..2 {
            let d = diagnose(&model, &m, &split);
            let top = d.candidates[0].clone();
            assert!(top.significant, "{}", top.evidence);
            found.push((top.effect, top.joint));
            model = fit(&model, &m, &split, &[(top.effect, top.joint)])
                .unwrap()
                .model;
            errors.push(total(&compare(&model, &m, &split)));
        }
        found.sort();
        assert_eq!(
            found,
            vec![
                (EffectKind::Delay, Joint::Pitch),
                (EffectKind::Coulomb, Joint::Yaw)
            ]
        );
        assert!(
            errors[1] < errors[0] && errors[2] < errors[1],
            "tip error by revision: {errors:?} mm"
        );
        // With both in, nothing more is significant.
        let d = diagnose(&model, &m, &split);
        assert!(
            d.candidates.iter().all(|c| !c.significant),
            "{:?}",
            d.candidates[0].evidence
        );
    }

    #[test]
    fn json_has_the_documented_shape() {
        let truth = hidden(Effect::Coulomb { c: 0.3 }, Joint::Yaw);
        let m = measure(&truth, 10.0);
        let split = Split::default_for(m.len());
        let f = fit(
            &ActuatorModel::nominal(),
            &m,
            &split,
            &[(EffectKind::Coulomb, Joint::Yaw)],
        )
        .unwrap();
        let v = json::fit_result(&f);
        assert!(
            v["before"]["rmse"]["yaw"].as_f64().unwrap()
                > v["after"]["rmse"]["yaw"].as_f64().unwrap()
        );
        assert!(v["after"]["tip_rmse_mm"].is_f64());
        let c = v["model"]["yaw"]["effects"]["coulomb"]["c"]
            .as_f64()
            .unwrap();
        assert!((c - 0.3).abs() < 0.05, "{c}");
        assert!(
            v["model"]["pitch"]["effects"]
                .as_object()
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn the_resolution_is_read_off_the_data() {
        let values: Vec<f64> = (0..2000)
            .map(|i| 0.0015 * ((i as f64 * 0.37).sin() * 200.0).round())
            .collect();
        let r = estimate_resolution(&values);
        assert!((r - 0.0015).abs() < 0.0015 * 0.01, "{r}");
    }
}
