//! Model files (§5): TOML, one table per joint, one sub-table per active effect.
//!
//! ```toml
//! [joints.yaw]
//! k = 1.0
//! tau = 0.040
//! [joints.yaw.effects.coulomb]
//! c = 0.35
//! ```
//!
//! A joint the file does not name keeps its nominal model; a named joint without `k` or
//! `tau` keeps the nominal value of that parameter. Every unknown key, joint, effect or
//! parameter is refused with its line and column.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::Deserialize;
use toml::Spanned;

use crate::actuator::{ActuatorModel, EffectKind, JointModel};
use crate::error::FileError;
use crate::joints::Joint;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    joints: BTreeMap<Spanned<String>, Spanned<RawJoint>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawJoint {
    k: Option<Spanned<f64>>,
    tau: Option<Spanned<f64>>,
    #[serde(default)]
    effects: BTreeMap<Spanned<String>, Spanned<BTreeMap<Spanned<String>, Spanned<f64>>>>,
}

/// Parses a model file's text; `path` only labels errors.
pub fn parse_model(text: &str, path: &Path) -> Result<ActuatorModel, FileError> {
    let raw: RawFile = toml::from_str(text).map_err(|e| {
        let err = FileError::new(path, e.message().trim().to_string());
        match e.span() {
            Some(span) => err.at_offset(text, span.start),
            None => err,
        }
    })?;
    let at = |offset: usize, field: String, message: String| {
        FileError::new(path, message)
            .at_offset(text, offset)
            .field(field)
    };
    let mut model = ActuatorModel::nominal();
    for (name, joint_table) in &raw.joints {
        let joint = Joint::from_name(name.get_ref()).ok_or_else(|| {
            at(
                name.span().start,
                format!("joints.{}", name.get_ref()),
                "unknown joint (expected pitch, yaw, insertion or roll)".into(),
            )
        })?;
        let raw_joint = joint_table.get_ref();
        let mut jm = JointModel::nominal(joint);
        if let Some(k) = &raw_joint.k {
            jm.k = *k.get_ref();
        }
        if let Some(tau) = &raw_joint.tau {
            jm.tau = *tau.get_ref();
        }
        // Check the base with the span of the offending value.
        let base_check = JointModel::new(jm.k, jm.tau);
        if let Err(m) = base_check.validate(joint) {
            let (field, span) = if m.starts_with("k ") {
                ("k", raw_joint.k.as_ref().map(|s| s.span().start))
            } else {
                ("tau", raw_joint.tau.as_ref().map(|s| s.span().start))
            };
            return Err(at(
                span.unwrap_or(joint_table.span().start),
                format!("joints.{joint}.{field}"),
                m,
            ));
        }
        for (effect_name, params) in &raw_joint.effects {
            let field = format!("joints.{joint}.effects.{}", effect_name.get_ref());
            let kind = EffectKind::from_name(effect_name.get_ref()).ok_or_else(|| {
                let known: Vec<&str> = EffectKind::ALL.iter().map(|k| k.name()).collect();
                at(
                    effect_name.span().start,
                    field.clone(),
                    format!("unknown effect (known: {})", known.join(", ")),
                )
            })?;
            let names = kind.parameter_names();
            for (pname, pval) in params.get_ref() {
                if !names.contains(&pname.get_ref().as_str()) {
                    return Err(at(
                        pname.span().start,
                        format!("{field}.{}", pname.get_ref()),
                        format!("unknown parameter ({kind} takes {})", names.join(", ")),
                    ));
                }
                let _ = pval;
            }
            let mut values = Vec::with_capacity(names.len());
            for &n in names {
                let v = params
                    .get_ref()
                    .iter()
                    .find(|(k, _)| k.get_ref() == n)
                    .map(|(_, v)| v);
                match v {
                    Some(v) => values.push(*v.get_ref()),
                    None => {
                        return Err(at(
                            effect_name.span().start,
                            field.clone(),
                            format!("missing parameter `{n}`"),
                        ));
                    }
                }
            }
            let effect = kind.with_parameters(&values);
            if let Err(m) = effect.validate(joint) {
                // Point at the parameter the message names, else at the effect.
                let span = params
                    .get_ref()
                    .iter()
                    .find(|(k, _)| m.starts_with(&format!("{} ", k.get_ref())))
                    .map(|(_, v)| v.span().start)
                    .unwrap_or(effect_name.span().start);
                return Err(at(span, field, m));
            }
            jm.set_effect(effect);
        }
        model.joints[joint.index()] = jm;
    }
    Ok(model)
}

/// Reads and validates a model file; nothing is returned unless all of it is valid.
pub fn load_model(path: &Path) -> Result<ActuatorModel, FileError> {
    let text = crate::error::read_text(path)?;
    parse_model(&text, path)
}

/// The model as TOML, naming only the joints that differ from nominal.
pub fn model_to_toml(model: &ActuatorModel) -> String {
    let mut out = String::new();
    for joint in Joint::ALL {
        let jm = model.joint(joint);
        if *jm == JointModel::nominal(joint) {
            continue;
        }
        if !out.is_empty() {
            out.push('\n');
        }
        // `{:?}` prints the shortest text that reads back to the same f64, always with a
        // decimal point or exponent, which is valid TOML.
        let _ = writeln!(out, "[joints.{joint}]\nk = {:?}\ntau = {:?}", jm.k, jm.tau);
        for e in jm.effects() {
            let _ = writeln!(out, "[joints.{joint}.effects.{}]", e.kind());
            for (name, v) in e.kind().parameter_names().iter().zip(e.parameters()) {
                let _ = writeln!(out, "{name} = {v:?}");
            }
        }
    }
    if out.is_empty() {
        out.push_str("# nominal model: every joint as in rig-model.md §3\n");
    }
    out
}

/// Writes the model atomically.
pub fn save_model(model: &ActuatorModel, path: &Path) -> Result<(), FileError> {
    crate::error::write_text(path, &model_to_toml(model))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::actuator::Effect;

    fn parse(text: &str) -> Result<ActuatorModel, FileError> {
        parse_model(text, Path::new("m.toml"))
    }

    #[test]
    fn spec_example_parses() {
        let m =
            parse("[joints.yaw]\nk = 1.0\ntau = 0.040\n[joints.yaw.effects.coulomb]\nc = 0.35\n")
                .unwrap();
        assert_eq!(
            m.joint(Joint::Yaw).effect(EffectKind::Coulomb),
            Some(&Effect::Coulomb { c: 0.35 })
        );
        assert_eq!(m.joint(Joint::Pitch), &JointModel::nominal(Joint::Pitch));
        assert_eq!(parse("").unwrap(), ActuatorModel::nominal());
    }

    #[test]
    fn round_trip_is_exact_and_names_only_changed_joints() {
        let mut m = ActuatorModel::nominal();
        m.joint_mut(Joint::Roll).k = 0.9731234567891;
        let yaw = m.joint_mut(Joint::Yaw);
        yaw.tau = 0.0412;
        yaw.set_effect(Effect::Stribeck { s: 0.2, vs: 1e-5 });
        yaw.set_effect(Effect::Delay { d: 0.012 });
        yaw.set_effect(Effect::Gravity { g: 1.5 });
        let text = model_to_toml(&m);
        assert!(
            !text.contains("pitch") && !text.contains("insertion"),
            "{text}"
        );
        assert_eq!(parse(&text).unwrap(), m);
    }

    #[test]
    fn each_kind_of_bad_file_is_refused_with_its_place() {
        let cases = [
            (
                "[joints.elbow]\nk = 1.0\n",
                1,
                "joints.elbow",
                "unknown joint",
            ),
            (
                "[joints.yaw]\nk = 1.0\n[joints.yaw.effects.magic]\nx = 1.0\n",
                3,
                "joints.yaw.effects.magic",
                "unknown effect",
            ),
            (
                "[joints.yaw.effects.coulomb]\nq = 1.0\n",
                2,
                "joints.yaw.effects.coulomb.q",
                "unknown parameter",
            ),
            (
                "[joints.yaw.effects.stribeck]\ns = 1.0\n",
                1,
                "joints.yaw.effects.stribeck",
                "missing parameter `vs`",
            ),
            (
                "[joints.yaw.effects.coulomb]\nc = -0.5\n",
                2,
                "joints.yaw.effects.coulomb",
                "c must be",
            ),
            (
                "[joints.insertion.effects.gravity]\ng = 1.0\n",
                1,
                "joints.insertion.effects.gravity",
                "does not apply",
            ),
            (
                "[joints.pitch.effects.delay]\nd = 0.0015\n",
                2,
                "joints.pitch.effects.delay",
                "multiple of 1 ms",
            ),
            (
                "[joints.pitch]\ntau = 0.0\n",
                2,
                "joints.pitch.tau",
                "tau must be",
            ),
            (
                "[joints.pitch]\nk = nan\n",
                2,
                "joints.pitch.k",
                "k must be",
            ),
        ];
        for (text, line, field, message) in cases {
            let e = parse(text).unwrap_err();
            assert_eq!(e.line, Some(line), "{text}: {e}");
            assert_eq!(e.field.as_deref(), Some(field), "{text}: {e}");
            assert!(e.message.contains(message), "{text}: {e}");
        }
        // Syntax errors and unknown top-level keys come from the TOML reader, with a place.
        for text in [
            "[joints.yaw\nk = 1",
            "[joints.yaw]\nk = \"one\"\n",
            "[joint.yaw]\nk = 1.0\n",
            "[joints.yaw]\nspeed = 2.0\n",
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.line.is_some(), "{text}: {e}");
        }
    }
}
