//! Suggestions by sparse regression on a broad library, in the manner of SINDy and of
//! SysIdentPy's forward regression (FROLS): the equation error of a joint regressed on many
//! candidate functions of its state, the few that matter chosen one at a time (each step
//! adds the function that lowers the estimation part's residual most), the number of them
//! chosen on the validation data, and each group of chosen functions refitted as one custom
//! term with the rest of the joint. Forward selection, not thresholding the full least
//! squares: the library's functions are nearly collinear (x·sign(w), x³·sign(w),
//! sin(πx)·sign(w)), and the full solution's large cancelling coefficients would decide a
//! threshold.
//!
//! The library (x is the angle scaled to [-1, 1] over the estimation part's travel):
//! - the angle's low-order polynomials and Fourier terms, 1, x, x², x³, sin(πx), cos(πx),
//!   sin(2πx), cos(2πx), each times 1 (a force), times the direction of motion tanh(w/eps) (a
//!   friction) and times w (a damping), all varying along the travel;
//! - powers of the velocity, |w|·w and w³;
//! - the time and its decay over the recording, t/T and exp(-t/T), each alone and times the
//!   direction of motion (a force or a friction drifting);
//! - the command u;
//! - the other joints' angles (about their mean), velocities and commands, th_J, w_J, u_J (a
//!   coupling: a cable or a mass shared between joints).

use nalgebra_lm::{DMatrix, DVector};
use twin::actuator::{FRICTION_EPS, JointModel, ServoState};
use twin::joints::Joint;

use crate::fit::JointData;
use crate::suggest::{
    EquationError, Suggestion, equation_error, equation_error_on, fitted_suggestion,
};

/// A group's suggestion is offered only where it removes at least this share of the joint's
/// validation error.
pub const SPARSE_MIN_IMPROVEMENT: f64 = 0.25;
/// The most functions the forward selection takes.
const MAX_FUNCTIONS: usize = 8;
/// The selection stops at the fewest functions that take this share of what the best
/// number of them takes out of the validation part's equation error (parsimony).
const PARSIMONY_SHARE: f64 = 0.95;

/// What a library function means, for grouping the selection into terms.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Group {
    /// A force varying along the travel.
    Force,
    /// A dry friction whose strength varies along the travel.
    Friction,
    /// A damping whose strength varies along the travel.
    Damping,
    /// Losses growing faster than linearly with speed.
    Speed,
    /// A force or a friction drifting over the recording.
    Drift,
    Command,
    /// A force from another joint's motion.
    Coupling,
}

impl Group {
    const ALL: [Group; 7] = [
        Group::Force,
        Group::Friction,
        Group::Damping,
        Group::Speed,
        Group::Drift,
        Group::Command,
        Group::Coupling,
    ];
    fn name(self) -> &'static str {
        match self {
            Group::Force => "sparse_force",
            Group::Friction => "sparse_friction",
            Group::Damping => "sparse_damping",
            Group::Speed => "sparse_speed",
            Group::Drift => "sparse_drift",
            Group::Command => "sparse_command",
            Group::Coupling => "sparse_coupling",
        }
    }
    fn text(self) -> &'static str {
        match self {
            Group::Force => "a force that varies along the travel (a load, a spring, a cable)",
            Group::Friction => {
                "a dry friction whose strength varies along the travel (a bearing, a gear's mesh, a cable's wrap)"
            }
            Group::Damping => "a damping whose strength varies along the travel",
            Group::Speed => "losses that grow faster than linearly with the speed",
            Group::Drift => {
                "a force or a friction that changes over the recording (heating, wear-in, a protection cutting in)"
            }
            Group::Command => {
                "an acceleration in proportion to the command: the servo's gain is off"
            }
            Group::Coupling => {
                "a force from another joint's motion (a cable or a mass the joints share)"
            }
        }
    }
}

/// One library function: its values at the states, and how to write it in a custom term.
struct Function {
    group: Group,
    expr: String,
    eval: Box<dyn Fn(&ServoState) -> f64>,
}

/// The library over the estimation part's states of `joint` (see the module's list).
fn library(ee: &EquationError, joint: Joint) -> Vec<Function> {
    let s = &ee.states;
    let (lo, hi) = s
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x.th), b.max(x.th))
        });
    let centre = 0.5 * (lo + hi);
    let half = (0.5 * (hi - lo)).max(1e-9);
    let (t0, t1) = (
        s.first().map_or(0.0, |x| x.t),
        s.last().map_or(1.0, |x| x.t),
    );
    let decay = ((t1 - t0) / 3.0).max(1e-3);
    let x_expr = format!("((th{:+.6})/{half:.6})", -centre);
    let sign_expr = format!("tanh(w/{FRICTION_EPS})");
    let mut out: Vec<Function> = Vec::new();
    // (expression in x, value of x)
    type Shape = (String, fn(f64) -> f64);
    let shapes: Vec<Shape> = vec![
        ("1".into(), |_| 1.0),
        ("X".into(), |x| x),
        ("X*X".into(), |x| x * x),
        ("X*X*X".into(), |x| x * x * x),
        ("sin(3.141593*X)".into(), |x| {
            (std::f64::consts::PI * x).sin()
        }),
        ("cos(3.141593*X)".into(), |x| {
            (std::f64::consts::PI * x).cos()
        }),
        ("sin(6.283185*X)".into(), |x| {
            (std::f64::consts::TAU * x).sin()
        }),
        ("cos(6.283185*X)".into(), |x| {
            (std::f64::consts::TAU * x).cos()
        }),
    ];
    for (shape, f) in &shapes {
        let shape_expr = shape.replace('X', &x_expr);
        let f = *f;
        let x_of = move |st: &ServoState| (st.th - centre) / half;
        out.push(Function {
            group: Group::Force,
            expr: shape_expr.clone(),
            eval: Box::new(move |st| f(x_of(st))),
        });
        out.push(Function {
            group: Group::Friction,
            expr: format!("{shape_expr}*{sign_expr}"),
            eval: Box::new(move |st| f(x_of(st)) * (st.w / FRICTION_EPS).tanh()),
        });
        out.push(Function {
            group: Group::Damping,
            expr: format!("{shape_expr}*w"),
            eval: Box::new(move |st| f(x_of(st)) * st.w),
        });
    }
    out.push(Function {
        group: Group::Speed,
        expr: "abs(w)*w".into(),
        eval: Box::new(|st| st.w.abs() * st.w),
    });
    out.push(Function {
        group: Group::Speed,
        expr: "w*w*w".into(),
        eval: Box::new(|st| st.w.powi(3)),
    });
    let time_expr = format!("(t/{decay:.4})");
    let fade_expr = format!("exp(-t/{decay:.4})");
    out.push(Function {
        group: Group::Drift,
        expr: time_expr.clone(),
        eval: Box::new(move |st| st.t / decay),
    });
    out.push(Function {
        group: Group::Drift,
        expr: fade_expr.clone(),
        eval: Box::new(move |st| (-st.t / decay).exp()),
    });
    out.push(Function {
        group: Group::Drift,
        expr: format!("{time_expr}*{sign_expr}"),
        eval: Box::new(move |st| st.t / decay * (st.w / FRICTION_EPS).tanh()),
    });
    out.push(Function {
        group: Group::Drift,
        expr: format!("{fade_expr}*{sign_expr}"),
        eval: Box::new(move |st| (-st.t / decay).exp() * (st.w / FRICTION_EPS).tanh()),
    });
    out.push(Function {
        group: Group::Command,
        expr: "u".into(),
        eval: Box::new(|st| st.u),
    });
    // Another joint's angle about its mean, so that a joint standing still (or absent, at
    // zero) is no stand-in for a constant force.
    for other in Joint::ALL.into_iter().filter(|&k| k != joint) {
        let k = other.index();
        let mean = s.iter().map(|x| x.others[k][0]).sum::<f64>() / s.len().max(1) as f64;
        let name = other.name();
        out.push(Function {
            group: Group::Coupling,
            expr: format!("(th_{name}{:+.6})", -mean),
            eval: Box::new(move |st| st.others[k][0] - mean),
        });
        out.push(Function {
            group: Group::Coupling,
            expr: format!("w_{name}"),
            eval: Box::new(move |st| st.others[k][1]),
        });
        out.push(Function {
            group: Group::Coupling,
            expr: format!("u_{name}"),
            eval: Box::new(move |st| st.others[k][2]),
        });
    }
    out
}

/// Least squares on the chosen columns of the standardized library (a tiny ridge keeps
/// nearly collinear columns solvable); the coefficients of the others are zero.
fn solve(columns: &[Vec<f64>], y: &[f64], chosen: &[usize]) -> Vec<f64> {
    let mut xi = vec![0.0; columns.len()];
    if chosen.is_empty() {
        return xi;
    }
    let n = y.len();
    let a = DMatrix::from_fn(n, chosen.len(), |i, k| columns[chosen[k]][i]);
    let mut ata = a.transpose() * &a;
    let ridge = 1e-9 * n as f64;
    for k in 0..chosen.len() {
        ata[(k, k)] += ridge;
    }
    let atb = a.transpose() * DVector::from_column_slice(y);
    if let Some(c) = ata.cholesky().map(|ch| ch.solve(&atb)) {
        for (k, &j) in chosen.iter().enumerate() {
            xi[j] = c[k];
        }
    }
    xi
}

/// The residual sum of squares of `y` on the chosen columns.
fn rss(columns: &[Vec<f64>], y: &[f64], chosen: &[usize]) -> f64 {
    let xi = solve(columns, y, chosen);
    (0..y.len())
        .map(|i| {
            let fitted: f64 = chosen.iter().map(|&j| xi[j] * columns[j][i]).sum();
            (y[i] - fitted).powi(2)
        })
        .sum()
}

/// Forward selection: the functions in the order they were taken, each the one that
/// lowered the residual most given those before it.
fn forward_selection(columns: &[Vec<f64>], y: &[f64], usable: &[bool]) -> Vec<usize> {
    let mut chosen: Vec<usize> = Vec::new();
    while chosen.len() < MAX_FUNCTIONS {
        let best = (0..columns.len())
            .filter(|j| usable[*j] && !chosen.contains(j))
            .map(|j| {
                let mut with = chosen.clone();
                with.push(j);
                (j, rss(columns, y, &with))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match best {
            Some((j, _)) => chosen.push(j),
            None => break,
        }
    }
    chosen
}

fn evaluate(functions: &[Function], ee: &EquationError) -> Vec<Vec<f64>> {
    functions
        .iter()
        .map(|f| ee.states.iter().map(|s| (f.eval)(s)).collect())
        .collect()
}

/// The sparse regression's suggestions for `joint` under `base`: one custom term per group of
/// the functions selected (and all groups together, where there are several), each fitted
/// with the rest of the joint; only those removing [`SPARSE_MIN_IMPROVEMENT`] of the
/// validation error.
pub(crate) fn sparse_suggestions(
    jd: &JointData,
    base: &JointModel,
    joint: Joint,
    baseline_rmse: f64,
    n_validate: f64,
) -> Vec<Suggestion> {
    let estimate = equation_error(jd, base);
    let validate = equation_error_on(&jd.validate, jd.validate_range.clone(), base);
    if estimate.error.len() < 50 || validate.error.len() < 20 || !(baseline_rmse > 0.0) {
        return Vec::new();
    }
    let functions = library(&estimate, joint);
    let raw = evaluate(&functions, &estimate);
    let raw_validate = evaluate(&functions, &validate);
    // Standardized columns: a threshold then means the same for every function. A column
    // that does not vary (x on a joint that barely moves) is left out.
    let scales: Vec<f64> = raw
        .iter()
        .map(|c| (c.iter().map(|v| v * v).sum::<f64>() / c.len() as f64).sqrt())
        .collect();
    let usable: Vec<bool> = scales.iter().map(|s| s.is_finite() && *s > 1e-12).collect();
    let standardized: Vec<Vec<f64>> = raw
        .iter()
        .zip(&scales)
        .zip(&usable)
        .map(|((c, s), ok)| {
            if *ok {
                c.iter().map(|v| v / s).collect()
            } else {
                vec![0.0; c.len()]
            }
        })
        .collect();
    let order = forward_selection(&standardized, &estimate.error, &usable);
    let validation_mse = |xi: &[f64]| -> f64 {
        let n = validate.error.len();
        (0..n)
            .map(|i| {
                let predicted: f64 = xi
                    .iter()
                    .enumerate()
                    .filter(|(j, x)| **x != 0.0 && usable[*j])
                    .map(|(j, x)| x / scales[j] * raw_validate[j][i])
                    .sum();
                (validate.error[i] - predicted).powi(2)
            })
            .sum::<f64>()
            / n as f64
    };
    let unexplained = validation_mse(&vec![0.0; functions.len()]);
    // The first k functions of the order, for every k, judged on the validation part.
    let supports: Vec<(Vec<f64>, f64)> = (1..=order.len())
        .map(|k| {
            let xi = solve(&standardized, &estimate.error, &order[..k]);
            let taken = unexplained - validation_mse(&xi);
            (xi, taken)
        })
        .collect();
    let best = supports.iter().map(|(_, t)| *t).fold(0.0, f64::max);
    if !(best > 0.0) {
        return Vec::new();
    }
    let Some((xi, _)) = supports.iter().find(|(_, t)| *t >= PARSIMONY_SHARE * best) else {
        return Vec::new();
    };
    let term_of = |groups: &[Group], name: &str, text: String| -> Option<Suggestion> {
        let picked: Vec<usize> = (0..functions.len())
            .filter(|&j| xi[j] != 0.0 && groups.contains(&functions[j].group))
            .collect();
        if picked.is_empty() {
            return None;
        }
        let params: Vec<(String, f64)> = picked
            .iter()
            .enumerate()
            .map(|(k, &j)| (format!("c{}", k + 1), xi[j] / scales[j]))
            .collect();
        let expr = picked
            .iter()
            .enumerate()
            .map(|(k, &j)| format!("c{}*{}", k + 1, functions[j].expr))
            .collect::<Vec<_>>()
            .join("+");
        let mut name = name.to_string();
        while base.custom_term(&name).is_some() {
            name.push('_');
        }
        let start = Suggestion {
            joint,
            name,
            expr,
            params,
            improvement: 0.0,
            text,
        };
        fitted_suggestion(jd, base, start, baseline_rmse, n_validate)
            .filter(|s| s.improvement >= SPARSE_MIN_IMPROVEMENT)
    };
    let selected: Vec<Group> = Group::ALL
        .into_iter()
        .filter(|g| (0..functions.len()).any(|j| xi[j] != 0.0 && functions[j].group == *g))
        .collect();
    let mut out: Vec<Suggestion> = selected
        .iter()
        .filter_map(|&g| {
            term_of(
                &[g],
                g.name(),
                format!("{} (sparse regression on a library of terms)", g.text()),
            )
        })
        .collect();
    if selected.len() > 1 {
        let names: Vec<&str> = selected.iter().map(|g| g.text()).collect();
        out.extend(term_of(
            &selected,
            "sparse",
            format!(
                "together: {} (sparse regression on a library of terms)",
                names.join("; ")
            ),
        ));
    }
    out
}
