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

use std::fmt::Write as _;
use std::path::Path;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

use crate::actuator::{ActuatorModel, EffectKind, JointModel};
use crate::custom_term::{CustomTerm, TermParameter};
use crate::error::FileError;
use crate::joints::Joint;

/// The key under `effects` that holds the custom terms (§3).
pub const CUSTOM: &str = "custom";

/// Reads the file's tables with the place of every key and value.
struct Reader<'t> {
    text: &'t str,
    path: &'t Path,
}

impl Reader<'_> {
    fn error(&self, offset: usize, field: &str, message: impl Into<String>) -> FileError {
        FileError::new(self.path, message)
            .at_offset(self.text, offset)
            .field(field)
    }

    fn table<'a, 'i>(
        &self,
        value: &'a Spanned<DeValue<'i>>,
        field: &str,
    ) -> Result<&'a DeTable<'i>, FileError> {
        match value.get_ref() {
            DeValue::Table(t) => Ok(t),
            _ => Err(self.error(value.span().start, field, "expected a table")),
        }
    }

    /// A number (TOML float or integer).
    fn number(&self, value: &Spanned<DeValue<'_>>, field: &str) -> Result<f64, FileError> {
        let parsed = match value.get_ref() {
            DeValue::Float(f) => f.as_str().parse::<f64>().ok(),
            DeValue::Integer(i) => i64::from_str_radix(i.as_str(), i.radix())
                .ok()
                .map(|i| i as f64),
            _ => None,
        };
        parsed.ok_or_else(|| self.error(value.span().start, field, "expected a number"))
    }

    /// A custom term's parameter: a number (fitted from there) or `{ value, fixed }`.
    fn term_parameter(
        &self,
        name: &str,
        value: &Spanned<DeValue<'_>>,
        field: &str,
    ) -> Result<TermParameter, FileError> {
        let shape = "expected a number or { value = NUMBER, fixed = true|false }";
        match value.get_ref() {
            DeValue::Float(_) | DeValue::Integer(_) => {
                Ok(TermParameter::free(name, self.number(value, field)?))
            }
            DeValue::Table(t) => {
                let mut number = None;
                let mut fixed = false;
                for (key, v) in t.iter() {
                    let sub = format!("{field}.{}", key.get_ref());
                    match key.get_ref().as_ref() {
                        "value" => number = Some(self.number(v, &sub)?),
                        "fixed" => match v.get_ref() {
                            DeValue::Boolean(b) => fixed = *b,
                            _ => {
                                return Err(self.error(
                                    v.span().start,
                                    &sub,
                                    "expected true or false",
                                ));
                            }
                        },
                        _ => {
                            return Err(self.error(
                                key.span().start,
                                &sub,
                                format!("unknown key ({shape})"),
                            ));
                        }
                    }
                }
                let value = number.ok_or_else(|| {
                    self.error(
                        value.span().start,
                        field,
                        format!("missing `value` ({shape})"),
                    )
                })?;
                Ok(TermParameter {
                    name: name.to_string(),
                    value,
                    fixed,
                })
            }
            _ => Err(self.error(value.span().start, field, shape)),
        }
    }
}

/// Parses a model file's text; `path` only labels errors.
pub fn parse_model(text: &str, path: &Path) -> Result<ActuatorModel, FileError> {
    let root = DeTable::parse(text).map_err(|e| {
        let err = FileError::new(path, e.message().trim().to_string());
        match e.span() {
            Some(span) => err.at_offset(text, span.start),
            None => err,
        }
    })?;
    let r = Reader { text, path };
    let mut model = ActuatorModel::nominal();
    for (key, value) in root.get_ref().iter() {
        if key.get_ref() != "joints" {
            return Err(r.error(
                key.span().start,
                key.get_ref(),
                "unknown key (a model file holds [joints.NAME] tables)",
            ));
        }
        for (name, joint_value) in r.table(value, "joints")?.iter() {
            let joint = Joint::from_name(name.get_ref()).ok_or_else(|| {
                r.error(
                    name.span().start,
                    &format!("joints.{}", name.get_ref()),
                    "unknown joint (expected pitch, yaw, insertion or roll)",
                )
            })?;
            let field = format!("joints.{joint}");
            let jm = parse_joint(
                &r,
                joint,
                r.table(joint_value, &field)?,
                joint_value.span().start,
            )?;
            model.joints[joint.index()] = jm;
        }
    }
    Ok(model)
}

fn parse_joint(
    r: &Reader<'_>,
    joint: Joint,
    table: &DeTable<'_>,
    table_start: usize,
) -> Result<JointModel, FileError> {
    let mut jm = JointModel::nominal(joint);
    let mut k_at = None;
    let mut tau_at = None;
    let mut effects = None;
    for (key, value) in table.iter() {
        let field = format!("joints.{joint}.{}", key.get_ref());
        match key.get_ref().as_ref() {
            "k" => {
                jm.k = r.number(value, &field)?;
                k_at = Some(value.span().start);
            }
            "tau" => {
                jm.tau = r.number(value, &field)?;
                tau_at = Some(value.span().start);
            }
            "effects" => effects = Some(r.table(value, &field)?),
            _ => {
                return Err(r.error(
                    key.span().start,
                    &field,
                    "unknown key (a joint has k, tau and effects)",
                ));
            }
        }
    }
    // Check the base with the place of the offending value.
    if let Err(m) = JointModel::new(jm.k, jm.tau).validate() {
        let (name, at) = if m.starts_with("k ") {
            ("k", k_at)
        } else {
            ("tau", tau_at)
        };
        return Err(r.error(
            at.unwrap_or(table_start),
            &format!("joints.{joint}.{name}"),
            m,
        ));
    }
    for (effect_name, params) in effects.into_iter().flat_map(|t| t.iter()) {
        let field = format!("joints.{joint}.effects.{}", effect_name.get_ref());
        if effect_name.get_ref() == CUSTOM {
            for (term_name, term) in r.table(params, &field)?.iter() {
                let term_field = format!("{field}.{}", term_name.get_ref());
                let term = parse_custom_term(
                    r,
                    joint,
                    term_name,
                    r.table(term, &term_field)?,
                    &term_field,
                )?;
                jm.set_custom_term(term);
            }
            continue;
        }
        let kind = EffectKind::from_name(effect_name.get_ref()).ok_or_else(|| {
            let known: Vec<&str> = EffectKind::ALL.iter().map(|k| k.name()).collect();
            r.error(
                effect_name.span().start,
                &field,
                format!(
                    "unknown effect (known: {}, and custom terms under {CUSTOM})",
                    known.join(", ")
                ),
            )
        })?;
        let names = kind.parameter_names();
        let table = r.table(params, &field)?;
        let mut values: Vec<Option<(f64, usize)>> = vec![None; names.len()];
        for (pname, pval) in table.iter() {
            let pfield = format!("{field}.{}", pname.get_ref());
            let Some(i) = names.iter().position(|n| *n == pname.get_ref()) else {
                return Err(r.error(
                    pname.span().start,
                    &pfield,
                    format!("unknown parameter ({kind} takes {})", names.join(", ")),
                ));
            };
            values[i] = Some((r.number(pval, &pfield)?, pval.span().start));
        }
        let mut numbers = Vec::with_capacity(names.len());
        for (&n, v) in names.iter().zip(&values) {
            match v.map(|(v, _)| v).or_else(|| kind.parameter_default(n)) {
                Some(v) => numbers.push(v),
                None => {
                    return Err(r.error(
                        effect_name.span().start,
                        &field,
                        format!("missing parameter `{n}`"),
                    ));
                }
            }
        }
        let effect = kind.with_parameters(&numbers);
        if let Err(m) = effect.validate() {
            // Point at the parameter the message names, else at the effect.
            let at = names
                .iter()
                .zip(&values)
                .find(|(n, _)| m.starts_with(&format!("{n} ")))
                .and_then(|(_, v)| v.map(|(_, at)| at))
                .unwrap_or(effect_name.span().start);
            return Err(r.error(at, &field, m));
        }
        jm.set_effect(effect);
    }
    Ok(jm)
}

fn parse_custom_term(
    r: &Reader<'_>,
    joint: Joint,
    name: &Spanned<std::borrow::Cow<'_, str>>,
    table: &DeTable<'_>,
    field: &str,
) -> Result<CustomTerm, FileError> {
    let mut expression = None;
    let mut parameters = Vec::new();
    for (key, value) in table.iter() {
        let sub = format!("{field}.{}", key.get_ref());
        if key.get_ref() == "expr" {
            match value.get_ref() {
                DeValue::String(s) => expression = Some((s.to_string(), value.span().start)),
                _ => {
                    return Err(r.error(
                        value.span().start,
                        &sub,
                        "expected the expression as a string",
                    ));
                }
            }
        } else {
            parameters.push(r.term_parameter(key.get_ref(), value, &sub)?);
        }
    }
    let (expression, at) = expression.ok_or_else(|| {
        r.error(
            name.span().start,
            field,
            "missing `expr` (the term's expression)",
        )
    })?;
    crate::custom_term::own_joint_by_name(joint, &expression).map_err(|m| r.error(at, field, m))?;
    CustomTerm::new(name.get_ref(), &expression, parameters).map_err(|m| r.error(at, field, m))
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
        for t in jm.custom_terms() {
            let _ = writeln!(out, "[joints.{joint}.effects.{CUSTOM}.{}]", t.name);
            // A TOML basic string: the expression's characters need only `\` and `"` escaped.
            let expr = t.expression().replace('\\', "\\\\").replace('"', "\\\"");
            let _ = writeln!(out, "expr = \"{expr}\"");
            for p in &t.parameters {
                if p.fixed {
                    let _ = writeln!(
                        out,
                        "{} = {{ value = {:?}, fixed = true }}",
                        p.name, p.value
                    );
                } else {
                    let _ = writeln!(out, "{} = {:?}", p.name, p.value);
                }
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
    use crate::custom_term::{CustomTerm, TermParameter};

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
        // Gravity's angle offset may be left out (§3: default 0); integers are numbers.
        let m = parse("[joints.roll.effects.gravity]\ng = 80\n").unwrap();
        assert_eq!(
            m.joint(Joint::Roll).effect(EffectKind::Gravity),
            Some(&Effect::Gravity { g: 80.0, p: 0.0 })
        );
    }

    #[test]
    fn round_trip_is_exact_and_names_only_changed_joints() {
        let mut m = ActuatorModel::nominal();
        m.joint_mut(Joint::Roll).k = 0.9731234567891;
        let yaw = m.joint_mut(Joint::Yaw);
        yaw.tau = 0.0412;
        yaw.set_effect(Effect::Stribeck { s: 0.2, vs: 1e-5 });
        yaw.set_effect(Effect::Delay { d: 0.012 });
        yaw.set_effect(Effect::Gravity { g: 1.5, p: -0.126 });
        yaw.set_effect(Effect::Cogging {
            m: 0.3,
            n: 24.0,
            p: 1.0,
        });
        yaw.set_effect(Effect::Offset { o: -0.02 });
        yaw.set_effect(Effect::Hysteresis { c: 0.3, x0: 0.0007 });
        m.joint_mut(Joint::Roll)
            .set_effect(Effect::PositionLoop { kp: 40.0 });
        m.joint_mut(Joint::Roll).set_effect(Effect::Elastic {
            f: 12.5,
            zeta: 0.08,
            rho: 0.4,
        });
        m.joint_mut(Joint::Pitch).set_custom_term(
            CustomTerm::new(
                "ripple",
                "-m * sin(n * th + p) * (1 + e * tanh(w / 0.01))",
                vec![
                    TermParameter::free("m", 1.0),
                    TermParameter::free("p", 0.0),
                    TermParameter::free("e", 0.25),
                    TermParameter::fixed("n", 24.0),
                ],
            )
            .unwrap(),
        );
        let text = model_to_toml(&m);
        assert!(!text.contains("insertion"), "{text}");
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
                "[joints.yaw.effects.custom.ripple]\nexpr = \"-m * sin(24 * th + q)\"\nm = 1.0\n",
                2,
                "joints.yaw.effects.custom.ripple",
                "unknown name `q`",
            ),
            (
                "[joints.yaw.effects.custom.cpl]\nexpr = \"-k * w_yaw\"\nk = 1.0\n",
                2,
                "joints.yaw.effects.custom.cpl",
                "names the term's own joint (yaw): write `w`",
            ),
            (
                "[joints.yaw.effects.custom.ripple]\nexpr = \"-m * sin(24 * th)\"\nm = \"one\"\n",
                3,
                "joints.yaw.effects.custom.ripple.m",
                "expected a number or { value",
            ),
            (
                "[joints.yaw.effects.custom.ripple]\nexpr = \"-m * sin(24 * th)\"\nm = { value = 1.0, held = true }\n",
                3,
                "joints.yaw.effects.custom.ripple.m.held",
                "unknown key",
            ),
            (
                "[joints.yaw.effects.custom.ripple]\nm = 1.0\n",
                1,
                "joints.yaw.effects.custom.ripple",
                "missing `expr`",
            ),
            (
                "[joints.pitch.effects.delay]\nd = 0.0015\n",
                2,
                "joints.pitch.effects.delay",
                "multiple of 1 ms",
            ),
            (
                "[joints.roll.effects.elastic]\nf = 60.0\nzeta = 0.1\nrho = 1.0\n",
                1,
                "joints.roll.effects.elastic",
                "the 1 ms integrator does not resolve",
            ),
            (
                "[joints.roll.effects.hysteresis]\nc = 0.3\n",
                1,
                "joints.roll.effects.hysteresis",
                "missing parameter `x0`",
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
