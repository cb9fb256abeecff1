//! What to add when no effect of the catalogue explains a joint: the equation error (the
//! measured acceleration, from a smoothing differentiator, minus the model's acceleration at
//! the measured state) regressed on families of candidate terms, the best turned into custom
//! terms an engineer can add as they are.
//!
//! The regression is a group subset selection, the sparse method that suits terms which
//! only mean something together (a periodic force is a sine *and* a cosine at one period):
//! each family is fitted to the equation error by least squares alone, and the families are
//! ranked by the error their term takes out of a free run (the measure every other error here
//! is in), not by the regression's own fit.

use crate::compare::{Data, Series};
use crate::fit::{JointData, angle_periodogram, fit_joint_data};
use nalgebra_lm::{DMatrix, DVector};
use twin::actuator::{EffectKind, JointModel};
use twin::custom_term::CustomTerm;
use twin::joints::Joint;

use twin::actuator::{ServoState, accelerations_at};

/// Half-width of the smoothing differentiator, samples: a quadratic fitted over 2·M + 1
/// samples gives the velocity and acceleration at its centre (Savitzky–Golay).
const SMOOTHING_HALF_WIDTH: usize = 5;
/// Suggestions returned per joint, best first.
pub(crate) const SUGGESTIONS_PER_JOINT: usize = 3;

/// A custom term suggested for a joint, with its starting values.
#[derive(Clone, Debug)]
pub struct Suggestion {
    pub joint: Joint,
    /// The custom term's name (for `--add-term 'JOINT:NAME=EXPR'`).
    pub name: String,
    /// An expression in the syntax of rig-model.md §3.
    pub expr: String,
    /// Starting values (the fitted values of the prediction), `NAME=VALUE` for `--param`.
    pub params: Vec<(String, f64)>,
    /// Predicted fraction of the joint's validation RMSE the term removes: the term fitted
    /// with the rest of the joint from the regression's values, as `calibrate fit
    /// --add-term` does.
    pub improvement: f64,
    /// What it means physically, in words.
    pub text: String,
}

impl Suggestion {
    /// The command that adds it.
    pub fn command(&self, data_path: &str) -> String {
        let params: Vec<String> = self
            .params
            .iter()
            .map(|(n, v)| format!("--param {n}={v:.6e}"))
            .collect();
        format!(
            "rig calibrate fit --data {data_path} --add-term '{}:{}={}' {} --out NEW.toml",
            self.joint,
            self.name,
            self.expr,
            params.join(" ")
        )
    }

    pub fn term(&self) -> CustomTerm {
        CustomTerm::new(
            &self.name,
            &self.expr,
            self.params
                .iter()
                .map(|(n, v)| twin::custom_term::TermParameter::free(n, *v))
                .collect(),
        )
        .expect("a suggestion's expression parses")
    }
}

/// The equation error of one joint on the estimation data: per sample, the measured state and
/// `measured acceleration − model acceleration`.
pub(crate) struct EquationError {
    pub(crate) states: Vec<ServoState>,
    pub(crate) error: Vec<f64>,
}

pub(crate) fn equation_error(data: &JointData, model: &JointModel) -> EquationError {
    equation_error_on(&data.estimate, data.estimate_range.clone(), model)
}

/// [`equation_error`] on the samples `range` of any series of the joint.
pub(crate) fn equation_error_on(
    series: &Series,
    range: std::ops::Range<usize>,
    model: &JointModel,
) -> EquationError {
    let q = &series.measured[range.clone()];
    let h = series.period;
    let m = SMOOTHING_HALF_WIDTH as isize;
    let ks: Vec<f64> = (-m..=m).map(|k| k as f64).collect();
    let sk2: f64 = ks.iter().map(|k| k * k).sum();
    let mean_k2 = sk2 / ks.len() as f64;
    let s_dev: f64 = ks.iter().map(|k| (k * k - mean_k2).powi(2)).sum();
    // The command as it leaves the link, `delay` samples late (to the nearest sample).
    let delay = model
        .effect(EffectKind::Delay)
        .map_or(0, |e| (e.parameters()[0] / h).round() as usize);
    let command = |i: usize| {
        let k = range.start + i;
        if k >= delay {
            series.commands[k - delay]
        } else {
            0.0
        }
    };
    let mut reference = series.reference_start();
    for k in 0..range.start {
        reference += h * if k >= delay {
            series.commands[k - delay]
        } else {
            0.0
        };
    }
    let others = series.other_joints(range.end, crate::compare::OtherJointsAt::TheSample);
    let mut states = Vec::new();
    let mut measured_acceleration = Vec::new();
    let n = q.len();
    for i in 0..n {
        if i >= SMOOTHING_HALF_WIDTH && i + SMOOTHING_HALF_WIDTH < n {
            let window = &q[i - SMOOTHING_HALF_WIDTH..=i + SMOOTHING_HALF_WIDTH];
            let velocity = ks.iter().zip(window).map(|(k, y)| k * y).sum::<f64>() / (sk2 * h);
            let acceleration = 2.0
                * ks.iter()
                    .zip(window)
                    .map(|(k, y)| (k * k - mean_k2) * y)
                    .sum::<f64>()
                / (s_dev * h * h);
            states.push(ServoState {
                th: q[i],
                w: velocity,
                u: command(i),
                // The reference at the sample's middle: the command acts over the period.
                r: reference + 0.5 * h * command(i),
                t: (range.start + i) as f64 * h,
                others: others[range.start + i],
            });
            measured_acceleration.push(acceleration);
        }
        reference += h * command(i);
    }
    let model_acceleration = accelerations_at(model, &states);
    let error = measured_acceleration
        .iter()
        .zip(&model_acceleration)
        .map(|(a, b)| a - b)
        .collect();
    EquationError { states, error }
}

/// One family of candidate terms: columns evaluated at the measured states, and how to write
/// the fitted sum as a custom term.
struct Family {
    name: &'static str,
    columns: Vec<Vec<f64>>,
    /// The expression with one parameter per column, `a`, `b`, ...
    expr: String,
    text: String,
}

const PARAMETER_NAMES: [&str; 4] = ["a", "b", "c", "d"];

fn families(ee: &EquationError, joint: Joint) -> Vec<Family> {
    let s = &ee.states;
    let col = |f: &dyn Fn(&ServoState) -> f64| s.iter().map(f).collect::<Vec<f64>>();
    let sign = |x: &ServoState| (x.w / twin::actuator::FRICTION_EPS).tanh();
    let unit = joint.unit();
    let mut out = vec![
        Family {
            name: "friction",
            columns: vec![col(&|x| sign(x))],
            expr: "a*tanh(w/0.01)".into(),
            text: "a dry friction the model lacks (a force against the motion, of constant size)"
                .into(),
        },
        Family {
            name: "damping",
            columns: vec![col(&|x| x.w), col(&|x| x.w.abs() * x.w)],
            expr: "a*w+b*abs(w)*w".into(),
            text:
                "a damping the model lacks (a force growing with the speed: viscous and quadratic)"
                    .into(),
        },
        Family {
            name: "gain",
            columns: vec![col(&|x| x.u)],
            expr: "a*u".into(),
            text: "an acceleration in proportion to the command: the servo's gain is off".into(),
        },
        Family {
            name: "bias",
            columns: vec![col(&|_| 1.0)],
            expr: "a".into(),
            text: "a constant force (a drive offset or a constant load)".into(),
        },
        Family {
            name: "load",
            columns: vec![col(&|x| x.th.sin()), col(&|x| x.th.cos())],
            expr: "a*sin(th)+b*cos(th)".into(),
            text: "a force that varies once per turn of the angle (a load off the axis)".into(),
        },
    ];
    // Periodic terms at the periods the equation error shows against the angle: a force
    // periodic in the angle from the error itself, a friction periodic in the angle from the
    // error times the direction of motion (the friction's sign flips with it, so the plain
    // error averages it away).
    let angle: Vec<f64> = s.iter().map(|x| x.th).collect();
    let strongest = |y: &[f64]| -> Vec<f64> {
        let mut periods: Vec<f64> = Vec::new();
        for (n, _) in angle_periodogram(&angle, y) {
            if periods.len() == 2 {
                break;
            }
            if n > 1.5 && periods.iter().all(|p| (p - n).abs() > 0.5) {
                periods.push(n);
            }
        }
        periods
    };
    // The periodogram's peaks are as wide as 2π over the angle's span; each is refined by
    // the family's own least squares on a fine grid across its peak.
    let (lo, hi) = angle
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    let width = std::f64::consts::TAU / (hi - lo).max(1e-9);
    let refine = |n0: f64, with_sign: bool| -> f64 {
        let explained = |n: f64| {
            let columns: Vec<Vec<f64>> = [f64::sin, f64::cos]
                .iter()
                .map(|f| {
                    s.iter()
                        .map(|x| f(n * x.th) * if with_sign { sign(x) } else { 1.0 })
                        .collect()
                })
                .collect();
            least_squares_fit(&columns, &ee.error).map_or(0.0, |c| {
                let fitted: f64 = (0..ee.error.len())
                    .map(|i| (c[0] * columns[0][i] + c[1] * columns[1][i]).powi(2))
                    .sum();
                fitted
            })
        };
        (0..=40)
            .map(|k| n0 + width * (k as f64 / 20.0 - 1.0))
            .filter(|n| *n > 0.0)
            .max_by(|a, b| explained(*a).total_cmp(&explained(*b)))
            .unwrap_or(n0)
    };
    let signed: Vec<f64> = ee.error.iter().zip(s).map(|(e, x)| e * sign(x)).collect();
    for n in strongest(&ee.error).into_iter().map(|n| refine(n, false)) {
        out.push(Family {
            name: "ripple",
            columns: vec![col(&|x| (n * x.th).sin()), col(&|x| (n * x.th).cos())],
            expr: format!("a*sin({n:.4}*th)+b*cos({n:.4}*th)"),
            text: format!(
                "a force periodic in the angle, {n:.2} periods per {unit} (a ripple: cogging or a tooth pattern)"
            ),
        });
    }
    for n in strongest(&signed).into_iter().map(|n| refine(n, true)) {
        out.push(Family {
            name: "angle_friction",
            columns: vec![
                col(&|x| sign(x) * (n * x.th).sin()),
                col(&|x| sign(x) * (n * x.th).cos()),
            ],
            expr: format!("(a*sin({n:.4}*th)+b*cos({n:.4}*th))*tanh(w/0.01)"),
            text: format!(
                "a friction whose strength varies with the angle, {n:.2} periods per {unit} (a bearing or gear fault)"
            ),
        });
    }
    out
}

/// Least squares of `y` on the columns (normal equations; the families are small).
fn least_squares_fit(columns: &[Vec<f64>], y: &[f64]) -> Option<Vec<f64>> {
    let p = columns.len();
    let a = DMatrix::from_fn(y.len(), p, |i, j| columns[j][i]);
    let b = DVector::from_column_slice(y);
    let ata = a.transpose() * &a;
    let atb = a.transpose() * b;
    ata.try_inverse()
        .map(|inv| (inv * atb).iter().copied().collect())
}

/// A suggestion started from its regression's values, fitted with the rest of the joint as
/// `calibrate fit --add-term` would: its parameters those of the fit, its improvement the
/// share of the joint's validation error the fit removes (the prediction). `None` where the
/// fit loses the term.
pub(crate) fn fitted_suggestion(
    jd: &JointData,
    base: &JointModel,
    start: Suggestion,
    baseline_rmse: f64,
    n_validate: f64,
) -> Option<Suggestion> {
    let fit = fit_joint_data(jd, &base.clone().with_custom_term(start.term()));
    let rmse = (jd.validation_rss(&fit.model) / n_validate).sqrt();
    let improvement = if baseline_rmse > 0.0 && rmse.is_finite() {
        1.0 - rmse / baseline_rmse
    } else {
        0.0
    };
    let fitted = fit.model.custom_term(&start.name)?;
    let params = fitted
        .parameters
        .iter()
        .map(|p| (p.name.clone(), p.value))
        .collect();
    Some(Suggestion {
        improvement,
        params,
        ..start
    })
}

/// Suggestions for `joint` under `model` (the model as the diagnosis has it), best first; only
/// those that lower the joint's validation error.
pub(crate) fn suggest_for_joint(
    data: &Data<'_>,
    jd: &JointData,
    base: &JointModel,
    joint: Joint,
    baseline_rmse: f64,
) -> Vec<Suggestion> {
    let ee = equation_error(jd, base);
    if ee.error.len() < 20 {
        return Vec::new();
    }
    let taken: Vec<&str> = base
        .custom_terms()
        .iter()
        .map(|t| t.name.as_str())
        .collect();
    let n_validate = data.validate_range.len().max(1) as f64;
    let mut seen: Vec<String> = Vec::new();
    let mut out: Vec<Suggestion> = families(&ee, joint)
        .into_iter()
        .filter(|f| {
            let new = !seen.contains(&f.expr);
            seen.push(f.expr.clone());
            new
        })
        .filter_map(|f| {
            let coefficients = least_squares_fit(&f.columns, &ee.error)?;
            if !coefficients.iter().all(|c| c.is_finite()) {
                return None;
            }
            let mut name = f.name.to_string();
            while taken.contains(&name.as_str()) {
                name.push('_');
            }
            let start = Suggestion {
                joint,
                name,
                expr: f.expr,
                params: PARAMETER_NAMES
                    .iter()
                    .zip(&coefficients)
                    .map(|(n, c)| (n.to_string(), *c))
                    .collect(),
                improvement: 0.0,
                text: f.text,
            };
            fitted_suggestion(jd, base, start, baseline_rmse, n_validate)
                .filter(|s| s.improvement > 0.0)
        })
        .collect();
    out.sort_by(|a, b| b.improvement.total_cmp(&a.improvement));
    out.truncate(SUGGESTIONS_PER_JOINT);
    out
}
