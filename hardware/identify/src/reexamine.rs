//! Whether the effects a model already has still earn their place. An effect added early (a
//! Stribeck term fitted while gravity was still missing) can stop earning it once the true
//! cause is in the model; each is tested again by taking it out, or by putting its simpler
//! form in its place, and refitting. So the workbench's loop ends on the physics, not on the
//! order in which it found them. An effect that has a look-alike (a position loop or a delay
//! for an elastic joint's lag) is also tried against it: the look-alike taken in its place
//! where that fits clearly better, so the loop's first reading of a lag is not its last.

use crate::compare::{Comparison, Data, compare_data};
use crate::fit::{JointData, add_and_fit, fit_joint_data, swap_in_and_fit};
use crate::{MIN_IMPROVEMENT, REMOVE_BELOW};
use twin::actuator::{ActuatorModel, EffectKind};
use twin::joints::Joint;

/// One effect of the model tested again.
#[derive(Clone, Debug)]
pub struct Reexamination {
    pub joint: Joint,
    pub effect: EffectKind,
    /// `Some(other)`: the effect replaced by `other` (its simpler form, or its rival where
    /// [`Reexamination::rival`]); `None`: the effect removed.
    pub replacement: Option<EffectKind>,
    /// The replacement is a rival, not a simpler form: one with as many parameters or more is
    /// offered only where it lowers the error by [`MIN_IMPROVEMENT`] or more.
    pub rival: bool,
    /// The whole model with the change, the joint refitted.
    pub model: ActuatorModel,
    pub comparison: Comparison,
    /// The joint's validation RMSE with the effect, and after the change.
    pub rmse_with: f64,
    pub rmse_after: f64,
    /// The change raises the error by less than [`REMOVE_BELOW`] (a rival with as many
    /// parameters or more: lowers it by [`MIN_IMPROVEMENT`] or more): the effect no longer
    /// earns its place, and the change is offered.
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

/// The effects that may stand in for `kind` on a recording that cannot tell them apart: an
/// elastic joint's `rho·tau` lag looks like a position loop's stiffness or a delay where the
/// excitation is too smooth to ring, and the loop may have taken the look-alike first.
pub fn rival_forms(kind: EffectKind) -> &'static [EffectKind] {
    match kind {
        EffectKind::PositionLoop | EffectKind::Delay => &[EffectKind::Elastic],
        EffectKind::Elastic => &[EffectKind::PositionLoop, EffectKind::Delay],
        _ => &[],
    }
}

/// Every effect of `model` on the joints the data holds, tested again: removed, and (where
/// there is one) replaced by its simpler form, and replaced by each of its rivals. Offered
/// changes are those that cost less than [`REMOVE_BELOW`] of the joint's validation error,
/// except rivals with as many parameters or more, which must lower it by [`MIN_IMPROVEMENT`].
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
        let mut changes = vec![(None, false, fit_joint_data(&jd, &without))];
        if let Some(simpler) = simpler_form(effect).filter(|k| without.effect(*k).is_none()) {
            changes.push((
                Some(simpler),
                false,
                add_and_fit(&jd, &without, simpler, joint),
            ));
        }
        for &rival in rival_forms(effect)
            .iter()
            .filter(|k| without.effect(**k).is_none())
        {
            changes.push((
                Some(rival),
                true,
                swap_in_and_fit(&jd, &without, rival, joint),
            ));
        }
        for (replacement, rival, fit) in changes {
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
                replacement,
                rival,
                model: whole,
                comparison,
                rmse_with,
                rmse_after,
                offered: false,
                text: String::new(),
            };
            let cost = r.cost();
            // A rival with as many parameters or more must fit clearly better, by the margin a
            // candidate needs to enter; one with fewer is judged as a simpler form is.
            let more_parameters = replacement
                .is_some_and(|k| k.parameter_names().len() >= effect.parameter_names().len());
            let bar = if rival && more_parameters {
                -MIN_IMPROVEMENT
            } else {
                REMOVE_BELOW
            };
            r.offered = rmse_after.is_finite() && cost < bar;
            let unit = joint.unit();
            let change = match replacement {
                Some(k) => format!("with {k} in its place"),
                None => "without it".to_string(),
            };
            let numbers = format!(
                "{change} the {joint} validation RMSE goes from {rmse_with:.3e} to {rmse_after:.3e} {unit} ({:+.1} %)",
                100.0 * cost
            );
            r.text = match (r.offered, replacement) {
                (true, Some(k)) if rival => format!(
                    "{k} fits {joint} better than {effect}, its look-alike: {numbers}; swap them"
                ),
                (false, Some(k)) if rival && cost < REMOVE_BELOW => format!(
                    "{effect} on {joint} and its look-alike {k} fit as well: {numbers}; this recording cannot tell them apart"
                ),
                (false, Some(k)) if rival => {
                    format!("{effect} on {joint} fits better than its look-alike {k}: {numbers}")
                }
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
