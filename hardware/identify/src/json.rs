//! JSON forms of the results, as `rig calibrate --json` prints them.

use crate::compare::Comparison;
use crate::diagnose::Diagnosis;
use crate::fit::FitResult;
use crate::verdict::Verdict;
use twin::actuator::ActuatorModel;
use twin::joints::{Joint, JointVector, N_JOINTS};

use serde_json::{Map, Value, json};

/// Joint → value for the joints the recording holds; absent joints are left out.
fn per_joint(v: &JointVector, present: &[bool; N_JOINTS]) -> Value {
    Value::Object(
        Joint::ALL
            .iter()
            .filter(|j| present[j.index()])
            .map(|j| (j.name().to_string(), json!(v[j.index()])))
            .collect(),
    )
}

/// `tip_rmse_mm` is null when the recording lacks a joint that moves the tip; `motor_rmse`
/// holds the joints with a motor-side encoder (`qm_J`) only.
pub fn comparison(c: &Comparison) -> Value {
    json!({
        "rmse": per_joint(&c.rmse, &c.present),
        "motor_rmse": Value::Object(
            Joint::ALL
                .iter()
                .filter_map(|j| c.motor_rmse[j.index()].map(|e| (j.name().to_string(), json!(e))))
                .collect(),
        ),
        "fit_percent": per_joint(&c.fit_percent, &c.present),
        "tip_rmse_mm": c.tip_rmse_mm,
        "joints": c.joints().map(|j| j.name()).collect::<Vec<_>>(),
        "idle": Joint::ALL.iter().filter(|j| c.idle[j.index()]).map(|j| j.name()).collect::<Vec<_>>(),
    })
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
        let custom: Map<String, Value> = jm
            .custom_terms()
            .iter()
            .map(|t| {
                let params: Map<String, Value> = t
                    .parameters
                    .iter()
                    .map(|p| (p.name.clone(), json!({"value": p.value, "fixed": p.fixed})))
                    .collect();
                (
                    t.name.clone(),
                    json!({"expr": t.expression(), "params": params}),
                )
            })
            .collect();
        joints.insert(
            j.name().into(),
            json!({"k": jm.k, "tau": jm.tau, "effects": effects, "custom": custom}),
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
                "with": c.companions.iter().map(|k| k.name()).collect::<Vec<_>>(),
                "replaced": c.replaced.iter().map(|(old, simpler)| json!({"effect": old.name(), "by": simpler.name()})).collect::<Vec<_>>(),
                "joint": c.joint.name(),
                "rmse": per_joint(&c.comparison.rmse, &c.comparison.present),
                "tip_rmse_mm": c.comparison.tip_rmse_mm,
                "improvement": c.improvement,
                "significant": c.significant,
                "plausible": c.plausible(),
                "params": params,
                "std_errors": c.std_errors.iter().map(|(n, v)| (n.clone(), json!(v))).collect::<Map<String, Value>>(),
                "evidence": c.evidence,
            })
        })
        .collect();
    let suggestions: Vec<Value> = d
        .suggestions
        .iter()
        .map(|s| {
            json!({
                "joint": s.joint.name(),
                "name": s.name,
                "expr": s.expr,
                "params": s.params.iter().map(|(n, v)| (n.clone(), json!(v))).collect::<Map<String, Value>>(),
                "improvement": s.improvement,
                "text": s.text,
            })
        })
        .collect();
    let reexamined: Vec<Value> = d
        .reexamined
        .iter()
        .map(|r| {
            json!({
                "joint": r.joint.name(),
                "effect": r.effect.name(),
                "action": match (r.replacement, r.rival) {
                    (Some(_), true) => "swap",
                    (Some(_), false) => "simplify",
                    (None, _) => "remove",
                },
                "to": r.replacement.map(|k| k.name()),
                "rmse_with": r.rmse_with,
                "rmse_after": r.rmse_after,
                "offered": r.offered,
                "text": r.text,
            })
        })
        .collect();
    json!({"baseline": comparison(&d.baseline), "verdict": verdicts(&d.verdicts), "candidates": candidates, "suggestions": suggestions, "reexamined": reexamined})
}

/// `{JOINT: {"state", "rmse", "noise_floor", "gave_way", "blocked", "text"}}`; `gave_way` is
/// `null` unless the joint ran away from its goal ([`GaveWay`]); `blocked` is the effect that
/// would remove most of an unexplained joint's error but is not significant, else `null`.
pub fn verdicts(verdicts: &[Verdict]) -> Value {
    let map: Map<String, Value> = verdicts
        .iter()
        .map(|v| {
            (
                v.joint.name().to_string(),
                json!({
                    "state": v.state.name(),
                    "rmse": v.rmse,
                    "noise_floor": v.noise_floor,
                    "gave_way": v.gave_way.as_ref().map(|g| json!({
                        "start_s": g.start,
                        "duration_s": g.duration,
                        "moved": g.moved,
                        "goal_moved": g.goal_moved,
                        "gap_after": g.gap_after,
                        "held_for_s": g.held_for,
                        "until_the_end": g.until_the_end,
                    })),
                    "blocked": v.blocked.map(|k| k.name()),
                    "look_alikes": v.look_alikes.iter().map(|(held, rival)| json!({"effect": held.name(), "look_alike": rival.name()})).collect::<Vec<_>>(),
                    "text": v.text,
                }),
            )
        })
        .collect();
    Value::Object(map)
}

/// `parameters` holds, per joint the fit moved, each fitted parameter with its standard error
/// (`null` where the data did not determine it).
pub fn fit_result(f: &FitResult) -> Value {
    let parameters: Map<String, Value> = Joint::ALL
        .iter()
        .filter(|j| !f.parameters[j.index()].is_empty())
        .map(|j| {
            let list: Vec<Value> = f.parameters[j.index()]
                .iter()
                .map(|p| {
                    let se = if p.is_determined() {
                        json!(p.std_error)
                    } else {
                        Value::Null
                    };
                    json!({"name": p.name, "value": p.value, "std_error": se})
                })
                .collect();
            (j.name().to_string(), Value::Array(list))
        })
        .collect();
    let kept: Vec<Value> = f
        .kept_start
        .iter()
        .map(|k| json!({"joint": k.joint.name(), "start_rmse": k.start_rmse, "fitted_rmse": k.fitted_rmse, "text": k.to_string()}))
        .collect();
    json!({"before": comparison(&f.before), "after": comparison(&f.after), "model": model(&f.model),
           "parameters": parameters, "kept_start": kept})
}

/// `{"recordings": [PATH], "parameters": [{"joint", "name", "agreement", "sigmas", "text",
/// "fits": [{"value", "std_error"} | null]}]}`; `std_error` is null where no error can be
/// given, `sigmas` null where undetermined.
pub fn repeatability(r: &crate::Repeatability, paths: &[std::path::PathBuf]) -> Value {
    json!({
        "recordings": paths.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        "parameters": r.parameters.iter().map(|p| json!({
            "joint": p.joint.name(),
            "name": p.name,
            "agreement": p.agreement.name(),
            "sigmas": p.largest_sigmas.is_finite().then_some(p.largest_sigmas),
            "text": p.text,
            "fits": p.fits.iter().map(|f| f.as_ref().map(|f| json!({
                "value": f.value,
                "std_error": f.is_determined().then_some(f.std_error),
            }))).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
    })
}
