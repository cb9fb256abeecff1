//! Repeatability: one model fitted to each of several recordings alone (days of one rig), its
//! parameters compared across them with their standard errors. Where two fits differ by
//! more than their errors allow, the rig changed between the recordings, or the model lacks
//! an effect the recordings excite differently; where a recording leaves a parameter open,
//! nothing can be said of it.

use crate::compare::{Data, Split};
use crate::fit::{FittedParameter, JointFit, refit_joints_data};
use twin::actuator::{ActuatorModel, Domain, EffectKind};
use twin::joints::Joint;
use twin::joints::N_JOINTS;
use twin::measurement::Measurement;

/// Two fits of a parameter disagree where they differ by more than this many standard errors
/// of their difference, and by more than [`REPEAT_TOLERANCE`]. Under the fits' own error
/// model (white encoder noise) the first happens by chance once in 16 000 comparisons.
pub const DISAGREE_SIGMAS: f64 = 4.0;

/// ... and by more than this fraction of the parameter's size. A fit's standard errors count
/// the encoder's white noise only, not the error of its estimated start nor any model error,
/// so on their own they call a difference of a few tenths of a per cent significant
/// (measured: two recordings of one twin, a gravity joint's `tau` 0.5 % apart at 5 errors).
pub const REPEAT_TOLERANCE: f64 = 0.02;

/// An agreeing parameter whose loosest recording pins it to worse than this fraction of its
/// value is said to be loose in the verdict's words.
pub const LOOSE_RELATIVE_ERROR: f64 = 0.1;

/// What the recordings say of one parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Agreement {
    /// Every pair of fits within [`DISAGREE_SIGMAS`] of each other.
    Agree,
    /// Some pair further apart than that.
    Disagree,
    /// Some recording does not determine it (no error can be given, or the parameter's error
    /// is as large as its value), so no comparison is made.
    Undetermined,
}

impl Agreement {
    pub fn name(self) -> &'static str {
        match self {
            Agreement::Agree => "agree",
            Agreement::Disagree => "disagree",
            Agreement::Undetermined => "undetermined",
        }
    }
}

/// One parameter of one joint across the recordings.
#[derive(Clone, Debug)]
pub struct ParameterAcross {
    pub joint: Joint,
    /// As the fit names it: `k`, `tau`, `coulomb.c`, `custom.ripple.m`.
    pub name: String,
    /// Per recording, in the order given; `None` where that recording's fit of the joint
    /// has no such parameter.
    pub fits: Vec<Option<FittedParameter>>,
    pub agreement: Agreement,
    /// The largest difference between two recordings' values in standard errors of the
    /// difference (NaN where undetermined).
    pub largest_sigmas: f64,
    /// The verdict in words.
    pub text: String,
}

/// The repeatability check of a model over several recordings.
#[derive(Clone, Debug)]
pub struct Repeatability {
    /// Per joint that every recording holds, each of its fitted parameters.
    pub parameters: Vec<ParameterAcross>,
    /// Each recording's own fit of every joint (on its first 70 %), in the order given.
    pub fits: Vec<[JointFit; N_JOINTS]>,
}

impl Repeatability {
    pub fn disagreeing(&self) -> impl Iterator<Item = &ParameterAcross> {
        self.parameters
            .iter()
            .filter(|p| p.agreement == Agreement::Disagree)
    }
}

/// Fits `model` as it is to each recording alone and compares the parameters. Recordings
/// must be at least two; a joint is compared where every recording holds it and moves.
/// Each fit is the refit's own, also where it ends a hair worse on its validation part than
/// the model given (a fit that would set it aside): its parameters are still what that
/// recording says.
pub fn repeatability(
    model: &ActuatorModel,
    recordings: &[&Measurement],
) -> Result<Repeatability, String> {
    if recordings.len() < 2 {
        return Err(format!(
            "a repeatability check needs two recordings or more, got {}",
            recordings.len()
        ));
    }
    model.validate()?;
    let splits: Vec<Split> = recordings
        .iter()
        .map(|m| Split::default_for(m.len()))
        .collect();
    let data: Vec<Data> = recordings
        .iter()
        .zip(&splits)
        .map(|(m, split)| Data::one_file(m, split))
        .collect();
    let fits: Vec<[JointFit; N_JOINTS]> =
        data.iter().map(|d| refit_joints_data(model, d)).collect();
    let mut parameters = Vec::new();
    for joint in Joint::ALL {
        if !data.iter().all(|d| d.has(joint)) {
            continue;
        }
        // Every name any recording's fit has, in the order they come.
        let mut names: Vec<String> = Vec::new();
        for f in &fits {
            for p in &f[joint.index()].parameters {
                if !names.contains(&p.name) {
                    names.push(p.name.clone());
                }
            }
        }
        for name in names {
            let per: Vec<Option<FittedParameter>> = fits
                .iter()
                .map(|f| {
                    f[joint.index()]
                        .parameters
                        .iter()
                        .find(|p| p.name == name)
                        .cloned()
                })
                .collect();
            parameters.push(judge(joint, name, per));
        }
    }
    Ok(Repeatability { parameters, fits })
}

/// Whether a recording's fit tells the parameter at all: for one that may take any sign (a
/// phase, an offset), a finite error; for a positive one, an error below its value.
fn tells(p: &FittedParameter) -> bool {
    if domain_of(&p.name) == Domain::Any {
        p.is_determined()
    } else {
        p.is_resolved()
    }
}

/// The domain of a fitted parameter by its name (custom terms' parameters take any sign).
fn domain_of(name: &str) -> Domain {
    let Some((effect, parameter)) = name.split_once('.') else {
        return Domain::Positive; // k, tau
    };
    EffectKind::from_name(effect)
        .and_then(|kind| {
            let i = kind
                .parameter_names()
                .iter()
                .position(|n| *n == parameter)?;
            Some(kind.parameter_domains()[i])
        })
        .unwrap_or(Domain::Any)
}

fn judge(joint: Joint, name: String, fits: Vec<Option<FittedParameter>>) -> ParameterAcross {
    let open: Vec<usize> = fits
        .iter()
        .enumerate()
        .filter(|(_, f)| !f.as_ref().is_some_and(tells))
        .map(|(i, _)| i + 1)
        .collect();
    if !open.is_empty() {
        let which: Vec<String> = open.iter().map(|i| format!("#{i}")).collect();
        return ParameterAcross {
            text: format!(
                "{joint} {name}: undetermined: recording {} does not determine it (its error is as large as its value, or no error can be given)",
                which.join(", ")
            ),
            joint,
            name,
            fits,
            agreement: Agreement::Undetermined,
            largest_sigmas: f64::NAN,
        };
    }
    let values: Vec<&FittedParameter> = fits.iter().flatten().collect();
    // The largest separation among pairs further apart than the tolerance, and among all.
    let (mut largest, mut largest_any, mut pair) = (0.0f64, 0.0f64, (1, 2));
    for a in 0..values.len() {
        for b in a + 1..values.len() {
            let (x, y) = (values[a], values[b]);
            let difference = (x.value - y.value).abs();
            let sigmas = difference / (x.std_error.powi(2) + y.std_error.powi(2)).sqrt();
            let size = 0.5 * (x.value.abs() + y.value.abs());
            if difference > REPEAT_TOLERANCE * size && sigmas > largest {
                largest = sigmas;
                pair = (a + 1, b + 1);
            }
            largest_any = largest_any.max(sigmas);
        }
    }
    let (agreement, text) = if largest > DISAGREE_SIGMAS {
        let (x, y) = (values[pair.0 - 1], values[pair.1 - 1]);
        (
            Agreement::Disagree,
            format!(
                "{joint} {name}: disagree: recording #{} gives {:.5} ± {:.1e}, #{} gives {:.5} ± {:.1e}, {largest:.1} standard errors apart: the rig changed between them, or the model lacks an effect they excite differently",
                pair.0, x.value, x.std_error, pair.1, y.value, y.std_error
            ),
        )
    } else {
        // Agreeing within a loose error is no evidence of change, not evidence of sameness:
        // say how loose the loosest recording is.
        let (loosest, relative) = values
            .iter()
            .enumerate()
            .map(|(i, p)| (i + 1, p.std_error / p.value.abs().max(f64::MIN_POSITIVE)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((1, 0.0));
        let loose = if relative > LOOSE_RELATIVE_ERROR && domain_of(&name) != Domain::Any {
            format!(
                "; recording #{loosest} pins it only to ±{:.0} %",
                100.0 * relative
            )
        } else {
            String::new()
        };
        (
            Agreement::Agree,
            format!(
                "{joint} {name}: agree: within {largest_any:.1} standard errors, or {:.0} % of its size (the limits: {DISAGREE_SIGMAS} and {:.0} %){loose}",
                100.0 * REPEAT_TOLERANCE,
                100.0 * REPEAT_TOLERANCE
            ),
        )
    };
    ParameterAcross {
        joint,
        name,
        fits,
        agreement,
        largest_sigmas: largest.max(largest_any),
        text,
    }
}
