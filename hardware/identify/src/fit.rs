//! Fitting a joint's parameters: Levenberg–Marquardt in a bounded, transformed space, the delay
//! on the 1 ms grid, the encoder resolution read off the data.

use crate::compare::{
    Comparison, Data, Output, Series, Split, cell_miss, compare_data, edge_miss, motor_misses,
    on_clean_grid, resolution,
};
use crate::{MAX_FIT_DELAY_MS, REMOVE_BELOW};
use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra_lm::{DMatrix, DVector, Dyn, Owned};
use std::ops::Range;
use twin::actuator::{
    ActuatorModel, Domain, Effect, EffectKind, JointModel, MAX_ELASTIC_RESONANCE, STEP,
};
use twin::custom_term::CustomTerm;
use twin::joints::{Joint, N_JOINTS};
use twin::measurement::Measurement;

/// One joint's data, as the fits see it: what it estimates on and what validates.
pub(crate) struct JointData<'a> {
    pub(crate) estimate: Series<'a>,
    pub(crate) estimate_range: Range<usize>,
    pub(crate) validate: Series<'a>,
    pub(crate) validate_range: Range<usize>,
    /// Further recordings estimated on, whole (see [`Data::several`]). The start guesses
    /// read the first recording only; the fit's misses are of all of them.
    pub(crate) more: Vec<Series<'a>>,
}

impl<'a> JointData<'a> {
    pub(crate) fn new(data: &Data<'a>, joint: Joint) -> Self {
        JointData {
            estimate: Series::new(data.estimate, joint, data.estimate_range.clone()),
            estimate_range: data.estimate_range.clone(),
            validate: Series::new(data.validate, joint, data.validate_align.clone()),
            validate_range: data.validate_range.clone(),
            more: data
                .more_estimates
                .iter()
                .map(|m| Series::new(m, joint, 0..m.len()))
                .collect(),
        }
    }

    /// The first `share` of the estimation part alone (of the first recording), validated as
    /// before.
    fn over_first(&self, share: f64) -> Self {
        let r = &self.estimate_range;
        let len = ((r.len() as f64 * share).round() as usize).clamp(1.min(r.len()), r.len());
        let range = r.start..r.start + len;
        JointData {
            estimate: self.estimate.aligned_over(range.clone()),
            estimate_range: range,
            validate: self.validate.clone(),
            validate_range: self.validate_range.clone(),
            more: Vec::new(),
        }
    }

    /// The measured positions the fit sees.
    pub(crate) fn estimation_measured(&self) -> &[f64] {
        &self.estimate.measured[self.estimate_range.clone()]
    }

    /// The largest acceleration the estimation part shows (second difference), joint units/s².
    pub(crate) fn peak_acceleration(&self) -> f64 {
        let p2 = self.estimate.period * self.estimate.period;
        self.estimation_measured()
            .windows(3)
            .map(|w| ((w[2] - 2.0 * w[1] + w[0]) / p2).abs())
            .fold(0.0, f64::max)
    }

    /// How a fit of `model` measures its miss of the estimation part (see [`Miss`]): decided
    /// once per fit, since neither the data nor the model's encoder step (never a fitted
    /// parameter) changes within one.
    fn miss_for(&self, model: &JointModel) -> Miss {
        match resolution(model) {
            Some(step)
                if on_clean_grid(&self.estimate.measured[self.estimate_range.clone()], step) =>
            {
                Miss::Cells(step)
            }
            _ => Miss::Measured,
        }
    }

    /// Residuals on the estimation part.
    fn estimation_residuals(&self, model: &JointModel, miss: Miss) -> Vec<f64> {
        self.estimation_residuals_many(&[model], miss)
            .pop()
            .expect("one model")
    }

    /// The same for several models, simulated side by side (all of one resolution: a fit's
    /// models differ in their fitted parameters only).
    ///
    /// Where the recording has the joint's motor-side encoder, the motor side's misses follow
    /// the load side's, one per sample, of the same weight (each encoder's noise is taken to
    /// be alike): the transmission's deflection is then measured, not inferred.
    ///
    /// With several recordings, each one's misses follow the one before's (see
    /// [`JointData::more`]).
    fn estimation_residuals_many(&self, models: &[&JointModel], miss: Miss) -> Vec<Vec<f64>> {
        let output = match miss {
            Miss::Measured => Output::Measured,
            Miss::Cells(_) | Miss::Edges(_) | Miss::Unrounded => Output::Unrounded,
        };
        let parts = std::iter::once((&self.estimate, self.estimate_range.clone()))
            .chain(self.more.iter().map(|s| (s, 0..s.measured.len())));
        let mut out: Vec<Vec<f64>> = vec![Vec::new(); models.len()];
        for (series, r) in parts {
            let runs = series.aligned_runs(models, r.end, output, true);
            for (misses, run) in out.iter_mut().zip(runs) {
                let sim = &run.load;
                misses.extend(r.clone().map(|i| {
                    let measured = series.measured[i];
                    match miss {
                        Miss::Cells(step) => cell_miss(sim[i], measured, step),
                        Miss::Edges(step) => edge_miss(sim[i], measured, step),
                        Miss::Measured | Miss::Unrounded => sim[i] - measured,
                    }
                }));
                if let (Some(motor), Some(measured)) = (&run.motor, &series.motor) {
                    misses.extend(motor_misses(measured, motor, r.clone()));
                }
            }
        }
        out
    }

    /// Sum of squares on the validation part (free run over the whole validation file).
    pub(crate) fn validation_rss(&self, model: &JointModel) -> f64 {
        let sim = self.validate.aligned(model, self.validate.measured.len());
        self.validate_range
            .clone()
            .map(|i| (sim[i] - self.validate.measured[i]).powi(2))
            .sum()
    }
}

/// How a fit measures a model's miss of the estimation data.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Miss {
    /// For a model with an encoder grid of this step that the recording sits on cleanly, its
    /// unrounded position's distance from each sample's cell of the grid ([`cell_miss`]). A
    /// rounded run is flat between its flips, so LM's differences see nothing or a whole
    /// step; the cells give it a slope.
    Cells(f64),
    /// The same grid, the miss measured from the cells' edges ([`edge_miss`]): the last stage
    /// of such a fit, from where the cells left it.
    Edges(f64),
    /// The model's measurement (rounded to its grid, if it has one) against the recording's.
    Measured,
    /// The unrounded position against the recording's: smooth, for the standard errors (the
    /// rounding counted as noise, so they err on the large side).
    Unrounded,
}

/// The parameters LM moves, in transformed space. Delay, quantization and held custom
/// parameters are not among them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Slot {
    K,
    Tau,
    Effect(EffectKind, usize),
    /// Parameter `.1` of custom term `.0` (indices into the joint model's terms).
    Custom(usize, usize),
}

pub(crate) fn is_searched(kind: EffectKind) -> bool {
    matches!(kind, EffectKind::Delay | EffectKind::Quantization)
}

pub(crate) fn slots(model: &JointModel) -> Vec<Slot> {
    let mut s = vec![Slot::K, Slot::Tau];
    for e in model.effects() {
        if !is_searched(e.kind()) {
            s.extend((0..e.kind().parameter_names().len()).map(|i| Slot::Effect(e.kind(), i)));
        }
    }
    for (t, term) in model.custom_terms().iter().enumerate() {
        for (i, p) in term.parameters.iter().enumerate() {
            if !p.fixed {
                s.push(Slot::Custom(t, i));
            }
        }
    }
    s
}

/// Whether LM moves the slot in log space (a positive parameter) or as it is.
fn is_logarithmic(slot: Slot) -> bool {
    match slot {
        Slot::K | Slot::Tau => true,
        Slot::Effect(kind, i) => kind.parameter_domains()[i] != Domain::Any,
        // A custom term's parameter may have either sign.
        Slot::Custom(..) => false,
    }
}

/// Natural value → unbounded coordinate. tau > 1 ms, positive parameters > 0.
pub(crate) fn to_theta(slot: Slot, v: f64) -> f64 {
    match slot {
        Slot::Tau => (v - STEP).max(1e-12).ln(),
        _ if is_logarithmic(slot) => v.max(1e-12).ln(),
        _ => v,
    }
}

pub(crate) fn from_theta(slot: Slot, t: f64) -> f64 {
    match slot {
        Slot::Tau => STEP + t.exp(),
        _ if is_logarithmic(slot) => t.exp(),
        _ => t,
    }
}

/// d(natural)/dθ at θ, to carry standard errors to natural units.
fn slope(slot: Slot, t: f64) -> f64 {
    if is_logarithmic(slot) { t.exp() } else { 1.0 }
}

pub(crate) fn get(model: &JointModel, slot: Slot) -> f64 {
    match slot {
        Slot::K => model.k,
        Slot::Tau => model.tau,
        Slot::Effect(kind, i) => model
            .effect(kind)
            .expect("slot of a present effect")
            .parameters()[i],
        Slot::Custom(t, i) => model.custom_terms()[t].parameters[i].value,
    }
}

pub(crate) fn with_values(template: &JointModel, slots: &[Slot], values: &[f64]) -> JointModel {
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

            Slot::Custom(t, i) => {
                let term = m.custom_terms()[t].with_value(i, v);
                m.set_custom_term(term);
            }
        }
    }
    // A step of LM may ask for a transmission stiffer than the integrator resolves: it gets
    // the stiffest one it does (a flat cost beyond), never a model that fails to simulate.
    if let Some(&Effect::Elastic { f, zeta, rho }) = m.effect(EffectKind::Elastic) {
        let highest = MAX_ELASTIC_RESONANCE / (1.0 + rho).sqrt();
        if f > highest {
            m.set_effect(Effect::Elastic {
                f: highest,
                zeta,
                rho,
            });
        }
    }
    m
}

pub(crate) struct Problem<'b> {
    data: &'b JointData<'b>,
    template: JointModel,
    slots: Vec<Slot>,
    theta: DVector<f64>,
    /// The residuals at `theta`: LM asks for them and then for the Jacobian at the same
    /// point, whose forward differences start from them (one free run saved per Jacobian).
    at_theta: std::cell::RefCell<Option<DVector<f64>>>,
    miss: Miss,
}

impl Problem<'_> {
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
        DVector::from_vec(
            self.data
                .estimation_residuals(&self.model_at(theta), self.miss),
        )
    }

    /// The residuals at `theta`, computed once per point.
    fn residuals_here(&self) -> DVector<f64> {
        self.at_theta
            .borrow_mut()
            .get_or_insert_with(|| self.residuals_at(&self.theta))
            .clone()
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for Problem<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        if self.theta != *x {
            self.at_theta.replace(None);
        }
        self.theta.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.theta.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let r = self.residuals_here();
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        // Forward differences: the simulator has no derivatives of its own.
        let r0 = self.residuals_here();
        let mut jac = DMatrix::zeros(r0.len(), self.theta.len());
        // Every column's run at once: the twin simulates them side by side.
        let steps: Vec<f64> = self.theta.iter().map(|t| 1e-5 * t.abs().max(1.0)).collect();
        let models: Vec<JointModel> = (0..self.theta.len())
            .map(|c| {
                let mut t = self.theta.clone();
                t[c] += steps[c];
                self.model_at(&t)
            })
            .collect();
        let refs: Vec<&JointModel> = models.iter().collect();
        let runs = self.data.estimation_residuals_many(&refs, self.miss);
        for (c, r) in runs.into_iter().enumerate() {
            let r = DVector::from_vec(r);
            jac.set_column(c, &((r - &r0) / steps[c]));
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
    /// Infinite where the fit's covariance is singular ([`FittedParameter::is_determined`]).
    pub std_error: f64,
}

impl FittedParameter {
    /// Whether the data determined the parameter at all (a singular fit's are not).
    pub fn is_determined(&self) -> bool {
        self.std_error.is_finite()
    }

    /// Whether the data tells the value from zero: determined, with its standard error below
    /// the value. A parameter whose error exceeds it is consistent with the effect's absence
    /// (a spring this recording never flexes, a friction it never meets).
    pub fn is_resolved(&self) -> bool {
        self.is_determined() && self.std_error < self.value.abs()
    }
}

/// What to say beside a fit with parameters that are not [`FittedParameter::is_determined`].
pub const NOT_DETERMINED_NOTE: &str = "not determined: this data does not tell the parameter apart from others (only a combination of them is determined, e.g. a product) or never reaches what it controls (e.g. a limit the motion never reaches); no uncertainty can be given, only the error is measured";

/// `name = value ± error`, or `(not determined)` in place of the error.
impl std::fmt::Display for FittedParameter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_resolved() {
            write!(
                f,
                "{} = {:.5} ± {:.1e}",
                self.name, self.value, self.std_error
            )
        } else if self.is_determined() {
            write!(
                f,
                "{} = {:.5} ± {:.1e} (not resolved: the error exceeds the value)",
                self.name, self.value, self.std_error
            )
        } else {
            write!(f, "{} = {:.5} (not determined)", self.name, self.value)
        }
    }
}

/// A fitted joint model and what the fit knows about its parameters.
#[derive(Clone, Debug)]
pub struct JointFit {
    pub model: JointModel,
    /// Every parameter LM moved (delay and resolution are searched, so not among them), in
    /// the order of the model's slots, also when the fit is singular.
    pub parameters: Vec<FittedParameter>,
    /// Sum of squared residuals on the estimation part.
    pub estimation_rss: f64,
}

pub(crate) fn slot_name(model: &JointModel, slot: Slot) -> String {
    match slot {
        Slot::K => "k".into(),
        Slot::Tau => "tau".into(),
        Slot::Effect(kind, i) => format!("{}.{}", kind, kind.parameter_names()[i]),
        Slot::Custom(t, i) => {
            let term = &model.custom_terms()[t];
            format!("custom.{}.{}", term.name, term.parameters[i].name)
        }
    }
}

pub(crate) fn sum_sq(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum()
}

/// LM's budget: at most `patience·(n + 1)` free runs for `n` parameters.
const PATIENCE: usize = 30;
/// The budget of a start that competes with others; only the best one goes on (see
/// [`best_of_starts`]).
const SCREENING_PATIENCE: usize = 6;

/// LM from the template's current values on a budget; the template's searched effects stay
/// as they are.
fn least_squares_for(data: &JointData, template: &JointModel, patience: usize) -> JointFit {
    let slots = slots(template);
    let theta = DVector::from_iterator(
        slots.len(),
        slots.iter().map(|&s| to_theta(s, get(template, s))),
    );
    let start = theta.clone();
    let problem = Problem {
        data,
        template: template.clone(),
        slots: slots.clone(),
        theta,
        at_theta: Default::default(),
        miss: data.miss_for(template),
    };
    let start_residuals = problem.residuals_here();
    let start_rss = sum_sq(start_residuals.as_slice());
    let (mut problem, _report) = LevenbergMarquardt::new()
        .with_patience(patience)
        .minimize(problem);
    let mut model = problem.model_at(&problem.theta);
    // On a clean grid, from the cells' centres to their edges (see [`edge_miss`]), kept only
    // where the rounded run then misses the recording less.
    if let Miss::Cells(step) = problem.miss {
        let rounded_rss = |m: &JointModel| sum_sq(&data.estimation_residuals(m, Miss::Measured));
        let centred = problem.theta.clone();
        problem.miss = Miss::Edges(step);
        problem.at_theta.replace(None);
        let (polished, _) = LevenbergMarquardt::new()
            .with_patience(patience)
            .minimize(problem);
        problem = polished;
        problem.miss = Miss::Cells(step);
        problem.at_theta.replace(None);
        let edged = problem.model_at(&problem.theta);
        if rounded_rss(&edged) < rounded_rss(&model) {
            model = edged;
        } else {
            problem.set_params(&centred);
        }
    }
    let mut residuals = data.estimation_residuals(&model, problem.miss);
    let mut rss = sum_sq(&residuals);
    // LM can end where it cannot evaluate (a log-space slot driven past f64's range, say
    // k = ∞ from a start at k ≈ 0): a fit never hands back a model worse than its start.
    if !(rss <= start_rss) && start_rss.is_finite() {
        problem.set_params(&start);
        model = problem.model_at(&problem.theta);
        residuals = start_residuals.as_slice().to_vec();
        rss = start_rss;
    }
    // Standard errors: σ²(JᵀJ)⁻¹ in θ, carried to natural units by the transform's slope.
    // Where JᵀJ is singular the data does not tell the parameters apart: every value is
    // still reported, each with an infinite standard error. With an encoder grid, from the
    // unrounded run (see [`Miss::Unrounded`]).
    let noise_rss = if resolution(&model).is_some() {
        problem.miss = Miss::Unrounded;
        problem.at_theta.replace(None);
        sum_sq(problem.residuals_here().as_slice())
    } else {
        rss
    };
    let dof = (residuals.len().saturating_sub(slots.len())).max(1) as f64;
    let variances = problem
        .jacobian()
        .map(|j| determined_variances(&j))
        .unwrap_or_else(|| vec![None; slots.len()]);
    let parameters = slots
        .iter()
        .enumerate()
        .map(|(i, &s)| FittedParameter {
            name: slot_name(&model, s),
            value: get(&model, s),
            std_error: variances[i].map_or(f64::INFINITY, |v| {
                (noise_rss / dof * v).sqrt() * slope(s, problem.theta[i])
            }),
        })
        .collect();
    JointFit {
        model,
        parameters,
        estimation_rss: rss,
    }
}

/// Directions of the scaled normal matrix with an eigenvalue below this fraction of the
/// largest are ones the data does not see: forward-difference Jacobians are good to about
/// 1e-5 relative, so their products to about 1e-10.
const NULL_EIGENVALUE: f64 = 1e-10;
/// A parameter with more than this share of a null direction is not determined.
const NULL_SHARE: f64 = 1e-2;

/// The diagonal of `(JᵀJ)⁺` per parameter, `None` for a parameter the data does not
/// determine: its column is zero (the data never reaches what it controls), or it trades off
/// with others along a direction the data does not see (only a product or a sum of them is
/// determined, as `k·w` of a term `k·w·x` with both `k` and `x` fitted). Columns are scaled
/// to unit norm first, so that parameters of very different sizes do not look singular.
pub(crate) fn determined_variances(jacobian: &DMatrix<f64>) -> Vec<Option<f64>> {
    let n = jacobian.ncols();
    let norms: Vec<f64> = (0..n).map(|c| jacobian.column(c).norm()).collect();
    let largest = norms.iter().fold(0.0f64, |a, &b| a.max(b));
    let seen: Vec<usize> = (0..n)
        .filter(|&c| norms[c] > 1e-12 * largest.max(f64::MIN_POSITIVE) && norms[c] > 0.0)
        .collect();
    let mut out = vec![None; n];
    if seen.is_empty() {
        return out;
    }
    let scaled = DMatrix::from_fn(jacobian.nrows(), seen.len(), |r, k| {
        jacobian[(r, seen[k])] / norms[seen[k]]
    });
    let eigen = (scaled.transpose() * &scaled).symmetric_eigen();
    let top = eigen.eigenvalues.iter().fold(0.0f64, |a, &b| a.max(b));
    for (k, &c) in seen.iter().enumerate() {
        let mut variance = 0.0;
        let mut null_share = 0.0;
        for (e, &lambda) in eigen.eigenvalues.iter().enumerate() {
            let v2 = eigen.eigenvectors[(k, e)].powi(2);
            if lambda > NULL_EIGENVALUE * top {
                variance += v2 / lambda;
            } else {
                null_share += v2;
            }
        }
        if null_share <= NULL_SHARE && variance.is_finite() {
            out[c] = Some(variance / norms[c].powi(2));
        }
    }
    out
}

/// Starting values tried for a newly added effect (several, because friction and backlash
/// fits have local minima), in joint units.
pub(crate) fn initial_guesses(
    kind: EffectKind,
    joint: Joint,
    data: &JointData,
    base: &JointModel,
) -> Vec<Effect> {
    let scale = if joint == Joint::Insertion { 0.1 } else { 1.0 };
    let series = &data.estimate;
    // The largest commanded speed (the joint's unit scale where nothing is commanded).
    let peak_command = {
        let peak = series.commands[data.estimate_range.clone()]
            .iter()
            .fold(0.0f64, |a, u| a.max(u.abs()));
        if peak > 0.0 { peak } else { scale }
    };
    match kind {
        EffectKind::Coulomb => vec![
            Effect::Coulomb { c: 0.05 * scale },
            Effect::Coulomb { c: 0.5 * scale },
        ],
        // Coulomb's two levels, each with a short and a long pre-sliding distance.
        EffectKind::Hysteresis => [(0.05, 0.0005), (0.5, 0.0005), (0.05, 0.005), (0.5, 0.005)]
            .iter()
            .map(|&(c, x0)| Effect::Hysteresis {
                c: c * scale,
                x0: x0 * scale,
            })
            .collect(),
        EffectKind::Elastic => elastic_guesses(data, base),
        EffectKind::Stribeck => [(0.2, 0.02), (1.0, 0.02), (0.2, 0.1), (1.0, 0.1)]
            .iter()
            .map(|&(s, vs)| Effect::Stribeck {
                s: s * scale,
                vs: vs * scale,
            })
            .collect(),
        // The rig's arms. (A heavy pendulum on a bench servo comes with its position loop,
        // `fit_position_servo`; started that high alone, gravity finds a stiff spring that
        // fits the estimation part and fails validation.)
        // The angle offset from both sides too: from p = 0 alone a large offset is reached
        // through a stiff-spring minimum.
        EffectKind::Gravity => [(0.3, 0.0), (2.0, 0.0), (2.0, 0.5), (2.0, -0.5)]
            .iter()
            .map(|&(g, p)| Effect::Gravity { g, p })
            .collect(),
        // Below the largest command, or the ceiling would never be reached.
        EffectKind::Saturation => [0.5, 0.75, 0.9]
            .iter()
            .map(|f| Effect::Saturation {
                v: f * peak_command,
            })
            .collect(),
        // At the largest commanded speed, a tenth and a half of the base loop's own damping.
        EffectKind::Drag => [0.1, 0.5]
            .iter()
            .map(|f| Effect::Drag {
                cd: f / (base.tau * peak_command),
            })
            .collect(),
        // Friction from a fifth of the load to more than the load (a gear that holds it).
        EffectKind::LoadFriction => vec![
            Effect::LoadFriction { mu: 0.2 },
            Effect::LoadFriction { mu: 1.0 },
        ],
        EffectKind::Offset => vec![
            Effect::Offset { o: 0.05 * scale },
            Effect::Offset { o: -0.05 * scale },
        ],
        EffectKind::Cogging => cogging_guesses(data, base),
        // From a soft pull to the stiffness of a hobby servo's firmware loop.
        EffectKind::PositionLoop => [3.0, 30.0, 300.0]
            .iter()
            .map(|&kp| Effect::PositionLoop { kp })
            .collect(),
        EffectKind::Backlash => vec![
            Effect::Backlash { b: 0.0005 * scale },
            Effect::Backlash { b: 0.003 * scale },
        ],
        EffectKind::AccelLimit => {
            // From the largest acceleration the measurement shows.
            let peak = data.peak_acceleration();
            let peak = if peak > 0.0 { peak } else { 10.0 * scale };
            vec![
                Effect::AccelLimit { a: 0.5 * peak },
                Effect::AccelLimit { a: 1.0 * peak },
            ]
        }
        EffectKind::Delay => vec![Effect::Delay { d: 0.0 }],
        EffectKind::Quantization => vec![Effect::Quantization {
            r: estimate_resolution(data.estimation_measured()),
        }],
    }
}

/// The periods per joint unit a position-periodic force shows, strongest first, with the
/// power of each: a least-squares periodogram of the residual *rate* against the measured
/// angle. (Under a velocity loop a force error shows in the velocity, `τ·F`, so the rate of
/// the position residual carries it without the noise of a second difference.) The grid
/// runs from two periods over the angle's span to the finest the sampling resolves.
pub fn angle_periodogram(angle: &[f64], residual_rate: &[f64]) -> Vec<(f64, f64)> {
    let n = angle.len().min(residual_rate.len());
    if n < 16 {
        return Vec::new();
    }
    let (lo, hi) = angle[..n]
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let span = hi - lo;
    if !(span > 0.0) {
        return Vec::new();
    }
    // The finest period: the angle must move less than half of it between samples for most
    // samples (95th percentile of the step).
    let mut steps: Vec<f64> = angle[..n].windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    steps.sort_by(f64::total_cmp);
    let step95 = steps[steps.len() * 95 / 100].max(1e-9);
    let n_min = 2.0 * std::f64::consts::TAU / span;
    let n_max = (std::f64::consts::PI / step95).min(2000.0);
    // A quarter of the periodogram's resolution (one period more over the span).
    let dn = 0.25 * std::f64::consts::TAU / span;
    let mean = residual_rate[..n].iter().sum::<f64>() / n as f64;
    let y: Vec<f64> = residual_rate[..n].iter().map(|v| v - mean).collect();
    let mut out = Vec::new();
    let mut periods = n_min;
    while periods <= n_max {
        let (mut ss, mut cc, mut sc, mut ys, mut yc) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..n {
            let (s, c) = (periods * angle[i]).sin_cos();
            ss += s * s;
            cc += c * c;
            sc += s * c;
            ys += y[i] * s;
            yc += y[i] * c;
        }
        // The variance a fitted a·sin + b·cos explains.
        let det = ss * cc - sc * sc;
        let power = if det > 0.0 {
            (cc * ys * ys - 2.0 * sc * ys * yc + ss * yc * yc) / det
        } else {
            0.0
        };
        out.push((periods, power));
        periods += dn;
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

/// The strongest oscillation of a residual in time, from a periodogram over frequency.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ringing {
    /// Hz.
    pub frequency: f64,
    /// The share of the residual's variance that a sinusoid at that frequency explains.
    pub share: f64,
    /// Its power over the periodogram's median power: how far the peak stands out of the
    /// spectrum's floor (about 1–10 for a residual of noise alone).
    pub over_median: f64,
}

/// The residual's strongest frequency between `from_hz` (at least two periods over the
/// record) and Nyquist's, by a periodogram (Goertzel's form of the DFT at each frequency, the
/// grid a quarter of the record's resolution). `None` for a record too short, a band that
/// is empty or a residual that is flat.
pub fn ringing(residual: &[f64], period: f64, from_hz: f64) -> Option<Ringing> {
    let n = residual.len();
    if n < 32 || !(period > 0.0) {
        return None;
    }
    let mean = residual.iter().sum::<f64>() / n as f64;
    let y: Vec<f64> = residual.iter().map(|r| r - mean).collect();
    let total: f64 = y.iter().map(|v| v * v).sum();
    if !(total > 0.0) {
        return None;
    }
    let duration = n as f64 * period;
    let nyquist = 0.5 / period;
    let df = 0.25 / duration;
    let mut f = (2.0 / duration).max(from_hz);
    let mut spectrum = Vec::new();
    while f < 0.98 * nyquist {
        // Goertzel's recurrence: the DFT at this frequency in one pass.
        let omega = std::f64::consts::TAU * f * period;
        let coeff = 2.0 * omega.cos();
        let (mut s1, mut s2) = (0.0, 0.0);
        for &v in &y {
            let s0 = v + coeff * s1 - s2;
            s2 = s1;
            s1 = s0;
        }
        // |Σ y·e^(-iωk)|², phase-free from the last two states.
        let magnitude2 = s1 * s1 + s2 * s2 - coeff * s1 * s2;
        let power = 2.0 * magnitude2 / n as f64;
        spectrum.push((f, power));
        f += df;
    }
    if spectrum.is_empty() {
        return None;
    }
    let &(frequency, power) = spectrum.iter().max_by(|a, b| a.1.total_cmp(&b.1))?;
    let mut powers: Vec<f64> = spectrum.iter().map(|p| p.1).collect();
    powers.sort_by(f64::total_cmp);
    let median = powers[powers.len() / 2].max(1e-300);
    Some(Ringing {
        frequency,
        share: (power / total).min(1.0),
        over_median: power / median,
    })
}

/// Where an elastic transmission's ring is looked for: above twice the base velocity loop's
/// corner `1/(2π·tau)`, below which the residual is the motion itself (an elastic load held
/// back by a velocity loop also lags it by `rho·tau`, which the spectrum shows at the
/// command's own frequencies).
pub(crate) fn ring_band_from(tau: f64) -> f64 {
    2.0 / (std::f64::consts::TAU * tau)
}

/// Starting values for an elastic transmission: where the base model's residual rings above
/// the servo's band and stands out of its spectrum, at that frequency with a light and a
/// heavy load; and always two frequencies across what the sampling resolves (a ring the
/// noise hides, or one below the band), each with a middling load and damping.
fn elastic_guesses(data: &JointData, base: &JointModel) -> Vec<Effect> {
    let series = &data.estimate;
    let range = data.estimate_range.clone();
    let sim = series.aligned(base, range.end);
    let residual: Vec<f64> = range.clone().map(|i| series.measured[i] - sim[i]).collect();
    let nyquist = 0.5 / series.period;
    // The velocity loop holds the motor, so the load rings near the spring's own f (the
    // free two-mass f·√(1 + rho) is for a motor that swings); every start is kept inside
    // what the step resolves.
    let elastic = |ring: f64, rho: f64, zeta: f64| {
        let f = ring.min(0.95 * MAX_ELASTIC_RESONANCE / (1.0 + rho).sqrt());
        Effect::Elastic { f, zeta, rho }
    };
    let mut out = Vec::new();
    if let Some(r) = ringing(&residual, series.period, ring_band_from(base.tau))
        && r.over_median > 20.0
    {
        out.push(elastic(r.frequency, 0.3, 0.05));
        out.push(elastic(r.frequency, 1.0, 0.2));
    }
    out.push(elastic(0.1 * nyquist, 0.5, 0.2));
    out.push(elastic(0.3 * nyquist, 0.5, 0.1));
    out
}

/// Starting values for cogging: the periodogram's two strongest, well separated periods,
/// each at two phases; the amplitude from the residual rate's size (`F ≈ rate/τ`). The
/// residual is the base model's free run against the measurement.
fn cogging_guesses(data: &JointData, base: &JointModel) -> Vec<Effect> {
    let series = &data.estimate;
    let range = data.estimate_range.clone();
    let angle = &series.measured[range.clone()];
    let sim = series.aligned(base, range.end);
    let residual: Vec<f64> = range.clone().map(|i| series.measured[i] - sim[i]).collect();
    let rate: Vec<f64> = residual
        .windows(2)
        .map(|w| (w[1] - w[0]) / series.period)
        .collect();
    let peaks = angle_periodogram(angle, &rate);
    // Each period with the amplitude of its own sinusoid in the rate (the explained sum of
    // squares is n·A²/2), not the whole residual's size: beside a larger effect (a friction,
    // a drag) that would start the ripple many times too strong, where the fit trades the
    // servo's lag against it and stalls.
    let samples = rate.len().max(1) as f64;
    let mut chosen: Vec<(f64, f64)> = Vec::new();
    for &(n, power) in &peaks {
        if chosen.iter().all(|&(c, _)| (c - n).abs() > 0.05 * c) {
            chosen.push((n, (2.0 * power / samples).sqrt()));
        }
        if chosen.len() == 2 {
            break;
        }
    }
    if chosen.is_empty() {
        // No periodogram (a joint that barely turns): one period over what it does cover,
        // at the residual's size.
        let span = angle
            .iter()
            .fold(0.0f64, |a, x| a.max((x - angle[0]).abs()));
        let rms = (rate.iter().map(|r| r * r).sum::<f64>() / samples).sqrt();
        chosen.push((
            if span > 0.0 {
                std::f64::consts::TAU / span
            } else {
                1.0
            },
            rms,
        ));
    }
    chosen
        .into_iter()
        .flat_map(|(n, amplitude)| {
            let m = (amplitude / base.tau).max(1e-3);
            [0.0, std::f64::consts::PI].map(|p| Effect::Cogging { m, n, p })
        })
        .collect()
}

/// The effects a position loop is also tried with on a goal-commanded joint.
///
/// A position servo under a load needs its loop, the load and the friction that lets it hold
/// still together: fitted alone, each of the three does worse than the velocity servo it
/// replaces (measured on the BAM pendulum runs, docs/results/bam-sts3032), so adding one at a time never
/// finds them. The loop is therefore also fitted with gravity, and with gravity and Coulomb
/// friction, and with gravity and both frictions (a geared servo's friction grows with the
/// load it holds: BAM's extended models), from a base with half its velocity feed-forward;
/// the caller keeps the set the estimation data prefers.
pub(crate) const POSITION_SERVO_COMPANIONS: [&[EffectKind]; 3] = [
    &[EffectKind::Gravity],
    &[EffectKind::Gravity, EffectKind::Coulomb],
    &[
        EffectKind::Gravity,
        EffectKind::Coulomb,
        EffectKind::LoadFriction,
    ],
];

/// The position loop with `companions` (absent from `base`), best of a few starts.
pub(crate) fn fit_position_servo(
    data: &JointData,
    base: &JointModel,
    joint: Joint,
    companions: &[EffectKind],
) -> JointFit {
    let mut start = base.clone();
    start.k *= 0.5;
    let mut starts = vec![start];
    for &kind in companions {
        starts = starts
            .into_iter()
            .flat_map(|m| {
                let guesses: Vec<Effect> = match kind {
                    EffectKind::Gravity => vec![Effect::Gravity { g: 30.0, p: 0.0 }],
                    EffectKind::Coulomb => {
                        vec![Effect::Coulomb { c: 1.0 }, Effect::Coulomb { c: 10.0 }]
                    }
                    other => initial_guesses(other, joint, data, base),
                };
                guesses.into_iter().map(move |e| m.clone().with_effect(e))
            })
            .collect();
    }
    let starts = starts
        .into_iter()
        .flat_map(|m| [100.0, 1000.0].map(|kp| m.clone().with_effect(Effect::PositionLoop { kp })))
        .collect();
    best_of_starts(data, starts)
}

/// `kinds` (absent from `base`) added together, from every combination of their starting
/// values; the best fit wins.
pub(crate) fn add_and_fit_together(
    data: &JointData,
    base: &JointModel,
    joint: Joint,
    kinds: &[EffectKind],
) -> JointFit {
    let mut starts = vec![base.clone()];
    for &kind in kinds {
        starts = starts
            .into_iter()
            .flat_map(|m| {
                initial_guesses(kind, joint, data, &m)
                    .into_iter()
                    .map(move |e| m.clone().with_effect(e))
                    .collect::<Vec<_>>()
            })
            .collect();
    }
    best_of_starts(data, starts)
}

/// Values (and changes) the resolution search looks at, spread over the data.
const RESOLUTION_SAMPLES: usize = 1000;

/// |mean of e^{2πix/r}|: 1 when every x is a multiple of r, near 0 when they ignore r.
pub(crate) fn grid_coherence(xs: &[f64], r: f64) -> f64 {
    let (mut c, mut s) = (0.0, 0.0);
    for &x in xs {
        let (sin, cos) = (std::f64::consts::TAU * x / r).sin_cos();
        c += cos;
        s += sin;
    }
    (c * c + s * s).sqrt() / xs.len().max(1) as f64
}

/// The encoder resolution the data shows: the largest step `r` such that the changes (over
/// one sample and over longer lags) lie on its multiples (|mean of e^{2πiΔq/r}| high),
/// refined on the values. Changes first, because they are small multiples of `r`, so the
/// search is not thrown off by a slightly wrong `r`; the values then decide, because only the
/// true step (or a fraction of it) has every position on its grid. Returns a tiny step when
/// there is nothing to find.
pub fn estimate_resolution(values: &[f64]) -> f64 {
    // Every value is on the grid: a spread-out sample of them shows it as well as all of
    // them, at a fraction of the cost (the search evaluates thousands of steps).
    let stride = values.len().div_ceil(RESOLUTION_SAMPLES).max(1);
    let sample: Vec<f64> = values.iter().step_by(stride).copied().collect();
    let sample = sample.as_slice();
    let span = sample.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - sample.iter().copied().fold(f64::INFINITY, f64::min);
    // A grid a joint crosses only a few steps of cannot be told from a joint parked still.
    let crossed = |r: f64| span >= MIN_GRID_STEPS * r;
    // The model quantizes absolute positions, so r must be right to about r/|q|: refine on
    // the values themselves, whose coherence peaks sharply at the true step.
    let best_near = |centre: f64, half_width: i32, step: f64| {
        (-half_width..=half_width)
            .map(|k| centre * (1.0 + k as f64 * step))
            .map(|r| (r, grid_coherence(sample, r)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(centre, |(r, _)| r)
    };
    // Steps whose grid holds the positions (coherent, and crossed), with their coherence.
    let mut candidates: Vec<(f64, f64)> = Vec::new();
    let add = |r: f64, candidates: &mut Vec<(f64, f64)>| {
        let coherence = grid_coherence(sample, r);
        if crossed(r) && coherence >= GRID_PEAK {
            candidates.push((r, coherence));
        }
    };
    // Where no grid holds them, the step of the one-sample changes: what the callers' own
    // tests (the changes' coherence, the positions on it) then reject.
    let mut nothing_better = None;
    // Changes over longer lags too: a joint that crosses a step every few samples has changes
    // of 0 or 1 step, which are multiples of any step below its spread; over 16 samples they
    // are many steps. Every lag's changes are multiples of the step.
    for lag in RESOLUTION_LAGS {
        if lag > 1 && lag >= values.len() / 4 {
            break;
        }
        let all: Vec<f64> = values.windows(lag + 1).map(|w| w[lag] - w[0]).collect();
        let stride = all.len().div_ceil(RESOLUTION_SAMPLES).max(1);
        let diffs: Vec<f64> = all.iter().step_by(stride).copied().collect();
        if diffs.is_empty() {
            continue;
        }
        let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
        let spread =
            (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / diffs.len() as f64).sqrt();
        // A step below a third of the changes' spread: a few per cent high at most, and the
        // values' peak is about 1e-4 wide (relative). A lag whose step is one already
        // refined adds nothing.
        if let Some(coarse) = coarse_resolution(&diffs, spread)
            && !candidates
                .iter()
                .any(|&(r, _)| (coarse / r - 1.0).abs() < 0.03)
        {
            let r = best_near(best_near(coarse, 1000, 4e-5), 40, 2e-6);
            nothing_better.get_or_insert(r);
            add(r, &mut candidates);
        }
    }
    let Some(best) = candidates.iter().map(|&(_, c)| c).reduce(f64::max) else {
        return nothing_better.unwrap_or(1e-6);
    };
    // Multiples of r are multiples of r/2, r/3, ... as well, and noise on the grid looks
    // larger against a smaller step: the true step is the largest about as coherent as any.
    let (r, coherence) = candidates
        .iter()
        .copied()
        .filter(|&(_, c)| c >= ON_THE_GRID_AS_WELL * best)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .expect("the best candidate passes");
    // A step found from the changes may be a fraction of the true one (changes of two steps
    // only): a multiple of it whose grid holds the positions as well is the step.
    for m in (2..=MAX_STEP_MULTIPLE).rev() {
        let rm = best_near(m as f64 * r, 40, 2e-6);
        if crossed(rm) && grid_coherence(sample, rm) >= ON_THE_GRID_AS_WELL * coherence {
            return rm;
        }
    }
    r
}

/// The lags (in samples) whose changes the resolution search reads.
const RESOLUTION_LAGS: [usize; 5] = [1, 4, 16, 64, 256];
/// A candidate step holds the positions as well as another where its values' coherence is
/// within this share of the other's (a wrong multiple of the step loses the positions between
/// its points; the true step never has less coherence than its fractions).
const ON_THE_GRID_AS_WELL: f64 = 0.98;
/// The multiples of a found step tried as the true step.
const MAX_STEP_MULTIPLE: usize = 6;
/// How many steps of a grid the positions must span for it to count.
const MIN_GRID_STEPS: f64 = 20.0;

/// The step the sample-to-sample changes lie on, to a few per cent, searched below a third of
/// the changes' spread (see [`estimate_resolution`]); `None` when there is nothing to find.
fn coarse_resolution(diffs: &[f64], spread: f64) -> Option<f64> {
    let coherence = |r: f64| grid_coherence(diffs, r);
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
    scan.iter()
        .find(|&&(_, c)| c >= 0.8 * top)
        .map(|&(coarse, _)| coarse)
}

/// The values' coherence a step must have to be taken as their grid.
const GRID_PEAK: f64 = 0.3;

/// Fits the template (its base and every effect it has) to one joint of the data.
pub(crate) fn fit_joint_data(data: &JointData, template: &JointModel) -> JointFit {
    fit_joint_data_for(data, template, PATIENCE)
}

/// Several starts of one model (the first of each effect's kind decides where LM begins):
/// each is fitted on a small budget, and only the best goes on to a full fit. Starts in the
/// wrong basin show it within a few steps, so this costs little accuracy and most of the time
/// that full fits from every start took.
pub(crate) fn best_of_starts(data: &JointData, starts: Vec<JointModel>) -> JointFit {
    if starts.len() == 1 {
        return fit_joint_data(data, &starts[0]);
    }
    let screened = starts
        .iter()
        .map(|m| fit_joint_data_for(data, m, SCREENING_PATIENCE))
        .min_by(|a, b| a.estimation_rss.total_cmp(&b.estimation_rss))
        .expect("at least one start");
    fit_joint_data(data, &screened.model)
}

fn fit_joint_data_for(data: &JointData, template: &JointModel, patience: usize) -> JointFit {
    let mut template = template.clone();
    if template.effect(EffectKind::Quantization).is_some() {
        template.set_effect(Effect::Quantization {
            r: estimate_resolution(data.estimation_measured()),
        });
    }
    if template.effect(EffectKind::Delay).is_none() {
        return least_squares_for(data, &template, patience);
    }
    // Delay on the 1 ms grid, each delay with the other parameters refitted (the base
    // absorbs part of a delay, so they cannot stay as they were): every 5 ms first, then
    // every 1 ms around the best.
    let fit_at = |d: usize| {
        least_squares_for(
            data,
            &template
                .clone()
                .with_effect(Effect::Delay { d: d as f64 * STEP }),
            patience,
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
    fit_joint_data(&JointData::new(&Data::one_file(m, split), joint), model)
}

/// Result of [`fit`].
#[derive(Clone, Debug)]
pub struct FitResult {
    pub before: Comparison,
    pub after: Comparison,
    pub model: ActuatorModel,
    /// Per joint, every fitted parameter with its standard error (none for a joint in
    /// `kept_start`).
    pub parameters: [Vec<FittedParameter>; N_JOINTS],
    /// Joints whose fit ended worse on the validation data than the model they started from:
    /// they keep the start, and the output says so.
    pub kept_start: Vec<KeptStart>,
}

/// A joint whose fit did worse on validation than its start (see [`FitResult::kept_start`]).
#[derive(Clone, Debug, PartialEq)]
pub struct KeptStart {
    pub joint: Joint,
    /// Validation RMSE of the start and of the fit that was set aside, joint units.
    pub start_rmse: f64,
    pub fitted_rmse: f64,
}

impl std::fmt::Display for KeptStart {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let unit = self.joint.unit();
        write!(
            f,
            "{}: the fit ended worse on the validation data ({:.4e} {unit} against {:.4e} {unit} before it), so {} keeps the model it started from, unchanged",
            self.joint, self.fitted_rmse, self.start_rmse, self.joint
        )
    }
}

/// What an engineer asks a fit to change: catalogue effects and custom terms to add, per
/// joint, and effects of the model to take out first (a re-examination's offer).
#[derive(Clone, Debug, Default)]
pub struct Additions {
    pub effects: Vec<(EffectKind, Joint)>,
    pub terms: Vec<(Joint, CustomTerm)>,
    pub removals: Vec<(EffectKind, Joint)>,
}

impl Additions {
    pub fn effects(effects: &[(EffectKind, Joint)]) -> Self {
        Additions {
            effects: effects.to_vec(),
            ..Additions::default()
        }
    }
}

/// Adds the effects (with starting values) and refits every joint; the base is refitted first.
pub fn fit(
    model: &ActuatorModel,
    m: &Measurement,
    split: &Split,
    add: &[(EffectKind, Joint)],
) -> Result<FitResult, String> {
    fit_data(model, &Data::one_file(m, split), &Additions::effects(add))
}

/// [`fit`] on any [`Data`], adding catalogue effects and custom terms.
pub fn fit_data(
    model: &ActuatorModel,
    data: &Data<'_>,
    add: &Additions,
) -> Result<FitResult, String> {
    for (kind, joint) in &add.effects {
        if let Some(why) = data.refuses(*joint) {
            return Err(format!("cannot add {kind} to {joint}: {why}"));
        }
    }
    for (joint, term) in &add.terms {
        if let Some(why) = data.refuses(*joint) {
            return Err(format!(
                "cannot add the term {} to {joint}: {why}",
                term.name
            ));
        }
        // A term across joints reads the other joint's measured motion.
        for other in term.other_joints() {
            if !(data.estimate.has(other) && data.validate.has(other)) {
                return Err(format!(
                    "cannot add the term {} to {joint}: it reads {other}, and the recording does not hold {other}",
                    term.name
                ));
            }
        }
    }
    let before = compare_data(model, data);
    let mut reduced = model.clone();
    for &(kind, joint) in &add.removals {
        if reduced.joint_mut(joint).remove_effect(kind).is_none() {
            return Err(format!(
                "cannot remove {kind} from {joint}: the model has no {kind} on {joint}"
            ));
        }
    }
    reduced.validate()?;
    let mut fits = refit_joints_data(&reduced, data);
    for &(kind, joint) in &add.effects {
        let jd = JointData::new(data, joint);
        let base = fits[joint.index()].model.clone();
        fits[joint.index()] = add_and_fit(&jd, &base, kind, joint);
    }
    for (joint, term) in &add.terms {
        let jd = JointData::new(data, *joint);
        let with = fits[joint.index()]
            .model
            .clone()
            .with_custom_term(term.clone());
        fits[joint.index()] = fit_joint_data(&jd, &with);
    }
    let mut fitted = ActuatorModel {
        joints: fits.clone().map(|f| f.model),
    };
    let mut parameters = fits.map(|f| f.parameters);
    let mut after = compare_data(&fitted, data);
    // A fit is judged on the data it did not see: one that ends worse there than the model
    // it started from (estimation data fitted, validation missed) is set aside. Taking an
    // effect out may cost what a re-examination allows for a simpler model (REMOVE_BELOW).
    let mut kept_start = Vec::new();
    for j in data.joints() {
        let i = j.index();
        let (start, got) = (before.rmse[i], after.rmse[i]);
        let allowed = if add.removals.iter().any(|(_, r)| *r == j) {
            1.0 + REMOVE_BELOW
        } else {
            1.0
        };
        if start.is_finite() && !(got <= start * allowed) {
            fitted.joints[i] = model.joints[i].clone();
            parameters[i] = Vec::new();
            kept_start.push(KeptStart {
                joint: j,
                start_rmse: start,
                fitted_rmse: got,
            });
        }
    }
    if !kept_start.is_empty() {
        after = compare_data(&fitted, data);
    }
    Ok(FitResult {
        before,
        after,
        model: fitted,
        parameters,
        kept_start,
    })
}

/// AIC of Gaussian residuals: n·ln(RSS/n) + 2p.
pub(crate) fn aic(rss: f64, n: usize, params: usize) -> f64 {
    let n = n.max(1) as f64;
    n * (rss.max(1e-300) / n).ln() + 2.0 * params as f64
}

pub(crate) fn free_parameters(model: &JointModel) -> usize {
    2 + model
        .effects()
        .iter()
        .map(|e| e.kind().parameter_names().len())
        .sum::<usize>()
        + model
            .custom_terms()
            .iter()
            .flat_map(|t| &t.parameters)
            .filter(|p| !p.fixed)
            .count()
}

/// Refits the model as it is, every joint.
pub fn refit(model: &ActuatorModel, m: &Measurement, split: &Split) -> ActuatorModel {
    refit_data(model, &Data::one_file(m, split))
}

/// [`refit`] on any [`Data`].
pub fn refit_data(model: &ActuatorModel, data: &Data<'_>) -> ActuatorModel {
    ActuatorModel {
        joints: refit_joints_data(model, data).map(|f| f.model),
    }
}

/// Refits every joint the data holds, one thread per joint; an absent joint keeps its model.
pub(crate) fn refit_joints_data(model: &ActuatorModel, data: &Data<'_>) -> [JointFit; N_JOINTS] {
    std::thread::scope(|scope| {
        let handles = Joint::ALL.map(|j| {
            let jm = model.joint(j).clone();
            let present = data.has(j);
            scope.spawn(move || {
                if present {
                    fit_joint_data(&JointData::new(data, j), &jm)
                } else {
                    JointFit {
                        model: jm,
                        parameters: Vec::new(),
                        estimation_rss: 0.0,
                    }
                }
            })
        });
        handles.map(|h| h.join().expect("fit thread"))
    })
}

/// Adds `kind` to `base` and fits it from each starting value; the best fit wins.
pub(crate) fn add_and_fit(
    data: &JointData,
    base: &JointModel,
    kind: EffectKind,
    joint: Joint,
) -> JointFit {
    add_and_fit_from(data, base, kind, joint, false)
}

/// [`add_and_fit`] where `kind` takes the place of a look-alike (an elastic joint for a
/// position loop): the lag and gain were fitted to the effect taken out, so the guesses are
/// also tried from the joint's nominal lag and gain, as from a lag at its bound.
pub(crate) fn swap_in_and_fit(
    data: &JointData,
    base: &JointModel,
    kind: EffectKind,
    joint: Joint,
) -> JointFit {
    add_and_fit_from(data, base, kind, joint, true)
}

fn add_and_fit_from(
    data: &JointData,
    base: &JointModel,
    kind: EffectKind,
    joint: Joint,
    also_from_nominal_lag: bool,
) -> JointFit {
    let mut starts: Vec<JointModel> = initial_guesses(kind, joint, data, base)
        .into_iter()
        .map(|e| base.clone().with_effect(e))
        .collect();
    // A lag that ran to its bound (the servo made instant to soak up what the model lacks,
    // a large friction or ripple) is no start for the effect that was missing: from there a
    // ripple is guessed forty times too strong and the fit trades the two and stalls. The
    // same guesses are also tried from the joint's nominal lag and gain.
    if also_from_nominal_lag || base.tau < LAG_AT_ITS_BOUND {
        let nominal = JointModel::nominal(joint);
        let mut slow = base.clone();
        (slow.k, slow.tau) = (nominal.k, nominal.tau);
        starts.extend(
            initial_guesses(kind, joint, data, &slow)
                .into_iter()
                .map(|e| slow.clone().with_effect(e)),
        );
    }
    if kind == EffectKind::Cogging {
        let shortened = through_short_horizons(data, &starts);
        starts.extend(shortened);
    }
    best_of_starts(data, starts)
}

/// Each start fitted on the first fifth of the estimation part, then on its first half: the
/// starts of a fit over the whole part. A strong ripple of many periods makes a free run
/// chaotic (a force slightly off moves the run, which moves the ripple's phase, which moves
/// the force): over the whole part, its count must start within about a tenth of a period per
/// unit of the truth, closer than a periodogram places it; over a short run the run has
/// less time to wander, and the basin is wider.
fn through_short_horizons(data: &JointData, starts: &[JointModel]) -> Vec<JointModel> {
    let horizons: Vec<JointData> = SHORT_HORIZONS.iter().map(|&s| data.over_first(s)).collect();
    starts
        .iter()
        .map(|start| {
            horizons.iter().fold(start.clone(), |m, short| {
                fit_joint_data_for(short, &m, SCREENING_PATIENCE).model
            })
        })
        .collect()
}

/// The shares of the estimation part [`through_short_horizons`] fits on, in turn.
const SHORT_HORIZONS: [f64; 2] = [0.2, 0.5];

/// A fitted lag below this (twice its 1 ms bound) has run to the bound.
const LAG_AT_ITS_BOUND: f64 = 2.0 * STEP;
