//! Fitting a joint's parameters: Levenberg–Marquardt in a bounded, transformed space, the delay
//! on the 1 ms grid, the encoder resolution read off the data.

use super::*;

/// One joint's series, as the fits see it.
pub(crate) struct JointData<'a> {
    commands: Vec<f64>,
    measured: Vec<f64>,
    period: f64,
    split: &'a Split,
}

impl<'a> JointData<'a> {
    pub(crate) fn new(m: &Measurement, joint: Joint, split: &'a Split) -> Self {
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
    pub(crate) fn validation_rss(&self, model: &JointModel) -> f64 {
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
pub(crate) enum Slot {
    K,
    Tau,
    Effect(EffectKind, usize),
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
    s
}

/// Natural value → unbounded coordinate. tau > 1 ms, everything else > 0.
pub(crate) fn to_theta(slot: Slot, v: f64) -> f64 {
    match slot {
        Slot::Tau => (v - STEP).max(1e-12).ln(),
        _ => v.max(1e-12).ln(),
    }
}

pub(crate) fn from_theta(slot: Slot, t: f64) -> f64 {
    match slot {
        Slot::Tau => STEP + t.exp(),
        _ => t.exp(),
    }
}

pub(crate) fn get(model: &JointModel, slot: Slot) -> f64 {
    match slot {
        Slot::K => model.k,
        Slot::Tau => model.tau,
        Slot::Effect(kind, i) => model
            .effect(kind)
            .expect("slot of a present effect")
            .parameters()[i],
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
        }
    }
    m
}

pub(crate) struct Problem<'a, 'b> {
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

pub(crate) fn slot_name(slot: Slot) -> String {
    match slot {
        Slot::K => "k".into(),
        Slot::Tau => "tau".into(),
        Slot::Effect(kind, i) => format!("{}.{}", kind, kind.parameter_names()[i]),
    }
}

pub(crate) fn sum_sq(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum()
}

/// LM from the template's current values; the template's searched effects stay as they are.
pub(crate) fn least_squares(data: &JointData<'_>, template: &JointModel) -> JointFit {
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
pub(crate) fn initial_guesses(kind: EffectKind, joint: Joint, data: &JointData<'_>) -> Vec<Effect> {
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

/// The encoder resolution the data shows: the largest step `r` such that the sample-to-sample
/// changes lie on its multiples (|mean of e^{2πiΔq/r}| high). Changes, not values, because
/// they are small multiples of `r`, so the test is not thrown off by a slightly wrong `r`.
/// Searched below a third of the changes' spread (above it every `r` looks coherent).
/// Returns a tiny step when there is nothing to find.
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
pub(crate) fn fit_joint_data(data: &JointData<'_>, template: &JointModel) -> JointFit {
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
