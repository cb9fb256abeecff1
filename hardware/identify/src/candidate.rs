//! One candidate of a diagnosis: the model with one more effect on one joint, fitted, with
//! what it removes and the evidence for it.

use crate::compare::Comparison;
use crate::fit::{Additions, FittedParameter};
use twin::actuator::{ActuatorModel, EffectKind};
use twin::joints::Joint;

/// One candidate of [`diagnose`]: the model with one more effect on one joint.
#[derive(Clone, Debug)]
pub struct Candidate {
    pub effect: EffectKind,
    /// Effects fitted together with `effect` because neither helps without the other (see
    /// [`POSITION_SERVO_COMPANIONS`]); usually none.
    pub companions: Vec<EffectKind>,
    /// Effects of the model put in their simpler form in the same fit, `(effect, simpler)`:
    /// with the candidate in, the effect degenerated (a Stribeck term whose breakaway speed
    /// runs away once gravity takes the load it stood in for), so the candidate is judged on
    /// the plausible set. Usually none.
    pub replaced: Vec<(EffectKind, EffectKind)>,
    pub joint: Joint,
    /// The whole model with the candidate added and fitted.
    pub model: ActuatorModel,
    pub comparison: Comparison,
    /// Fraction of the joint's baseline validation RMSE removed (may be negative).
    pub improvement: f64,
    /// Change of the joint's validation AIC (negative is better).
    pub aic_change: f64,
    /// Plausible, and removes enough error for its parameters (never without plausible).
    pub significant: bool,
    /// Why the fit is not physically plausible (see [`implausibility`]); `None` when it is.
    pub implausible: Option<String>,
    pub params: Vec<(String, f64)>,
    /// The standard error of each of `params` (natural units; NaN where the fit's covariance
    /// is singular).
    pub std_errors: Vec<(String, f64)>,
    /// The whole joint's fitted parameters, with standard errors.
    pub parameters: Vec<FittedParameter>,
    pub evidence: String,
}

impl Candidate {
    pub fn plausible(&self) -> bool {
        self.implausible.is_none()
    }

    /// The change to the model this candidate was judged as: its replaced effects out, their
    /// simpler forms in, then the candidate itself, in one fit.
    pub fn additions(&self) -> Additions {
        let j = self.joint;
        Additions {
            effects: self
                .replaced
                .iter()
                .map(|&(_, simpler)| (simpler, j))
                .chain([(self.effect, j)])
                .collect(),
            terms: Vec::new(),
            removals: self.replaced.iter().map(|&(old, _)| (old, j)).collect(),
        }
    }

    /// How the change reads in a history: `+ gravity on pitch (stribeck -> coulomb)`.
    pub fn label(&self) -> String {
        let swaps: Vec<String> = self
            .replaced
            .iter()
            .map(|(old, simpler)| format!("{old} -> {simpler}"))
            .collect();
        if swaps.is_empty() {
            format!("+ {} on {}", self.effect, self.joint)
        } else {
            format!("+ {} on {} ({})", self.effect, self.joint, swaps.join(", "))
        }
    }
}
