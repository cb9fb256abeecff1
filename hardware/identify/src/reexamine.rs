//! Whether the effects a model already has still earn their place. An effect added early (a
//! Stribeck term fitted while gravity was still missing) can stop earning it once the true
//! cause is in the model; each is tested again by taking it out, or by putting its simpler
//! form in its place, and refitting. So the workbench's loop ends on the physics, not on the
//! order in which it found them.

use crate::REMOVE_BELOW;
use crate::compare::{Comparison, Data, compare_data};
use crate::fit::{JointData, add_and_fit, fit_joint_data};
use twin::actuator::{ActuatorModel, EffectKind};
use twin::joints::Joint;

/// One effect of the model tested again.
#[derive(Clone, Debug)]
pub struct Reexamination {
    pub joint: Joint,
    pub effect: EffectKind,
    /// `Some(simpler)`: the effect replaced by its simpler form; `None`: the effect removed.
    pub simpler: Option<EffectKind>,
    /// The whole model with the change, the joint refitted.
    pub model: ActuatorModel,
    pub comparison: Comparison,
    /// The joint's validation RMSE with the effect, and after the change.
    pub rmse_with: f64,
    pub rmse_after: f64,
    /// The change raises the error by less than [`REMOVE_BELOW`]: the effect no longer earns
    /// its place, and the change is offered.
    pub offered: bool,
    pub text: String,
}

impl Reexamination {
    /// The fraction by which the change raises the joint's error (negative: it lowers it).
    pub fn cost(&self) -> f64 {
        if self.rmse_with > 0.0 {
            self.rmse_after / self.rmse_with - 1.0
        } else {
            0.0
        }
    }
}

/// The simpler effect that may do the work of `kind`: breakaway, load-dependent and
/// pre-sliding friction are dry friction with a parameter more.
pub fn simpler_form(kind: EffectKind) -> Option<EffectKind> {
    match kind {
        EffectKind::Stribeck | EffectKind::LoadFriction | EffectKind::Hysteresis => {
            Some(EffectKind::Coulomb)
        }
        _ => None,
    }
}

/// Every effect of `model` on the joints the data holds, tested again: removed, and (where
/// there is one) replaced by its simpler form. Offered changes are those that cost less than
/// [`REMOVE_BELOW`] of the joint's validation error.
pub fn reexamine_data(model: &ActuatorModel, data: &Data<'_>) -> Vec<Reexamination> {
    reexamine_against(model, &compare_data(model, data), data)
}

/// [`reexamine_data`] against a comparison of `model` already made.
pub(crate) fn reexamine_against(
    model: &ActuatorModel,
    with: &Comparison,
    data: &Data<'_>,
) -> Vec<Reexamination> {
    std::thread::scope(|scope| {
        let handles: Vec<_> = data
            .joints()
            .map(|joint| scope.spawn(move || reexamine_joint(model, with, data, joint)))
            .collect();
        handles
            .into_iter()
            .flat_map(|h| h.join().expect("re-examination thread"))
            .collect()
    })
}

fn reexamine_joint(
    model: &ActuatorModel,
    with: &Comparison,
    data: &Data<'_>,
    joint: Joint,
) -> Vec<Reexamination> {
    let j = joint.index();
    let base = model.joint(joint);
    let jd = JointData::new(data, joint);
    let rmse_with = with.rmse[j];
    let mut out = Vec::new();
    for effect in base.effects().iter().map(|e| e.kind()) {
        // The encoder's grid is read off the data, not a force the fit could do without; and
        // load friction scales gravity's load, so gravity goes only with it.
        if effect == EffectKind::Quantization
            || (effect == EffectKind::Gravity && base.effect(EffectKind::LoadFriction).is_some())
        {
            continue;
        }
        let mut without = base.clone();
        without.remove_effect(effect);
        let mut changes = vec![(None, fit_joint_data(&jd, &without))];
        if let Some(simpler) = simpler_form(effect).filter(|k| without.effect(*k).is_none()) {
            changes.push((Some(simpler), add_and_fit(&jd, &without, simpler, joint)));
        }
        for (simpler, fit) in changes {
            if fit.model.validate().is_err() {
                continue;
            }
            let mut whole = model.clone();
            whole.joints[j] = fit.model;
            let comparison = compare_data(&whole, data);
            let rmse_after = comparison.rmse[j];
            let mut r = Reexamination {
                joint,
                effect,
                simpler,
                model: whole,
                comparison,
                rmse_with,
                rmse_after,
                offered: false,
                text: String::new(),
            };
            let cost = r.cost();
            r.offered = rmse_after.is_finite() && cost < REMOVE_BELOW;
            let unit = joint.unit();
            let change = match simpler {
                Some(k) => format!("with {k} in its place"),
                None => "without it".to_string(),
            };
            let numbers = format!(
                "{change} the {joint} validation RMSE goes from {rmse_with:.3e} to {rmse_after:.3e} {unit} ({:+.1} %)",
                100.0 * cost
            );
            r.text = match (r.offered, simpler) {
                (true, Some(k)) => format!(
                    "{effect} on {joint} does no more than the simpler {k}: {numbers}; replace it"
                ),
                (true, None) => {
                    format!("{effect} on {joint} no longer earns its place: {numbers}; remove it")
                }
                (false, _) => format!("{effect} on {joint} earns its place: {numbers}"),
            };
            out.push(r);
        }
    }
    out
}
