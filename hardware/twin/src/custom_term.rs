//! Custom terms (rig-model.md §3): a physical effect the catalogue lacks, written by the
//! engineer as an acceleration term over its joint's `th, w, u, r, t`, the other joints'
//! `th_J, w_J, u_J` (a coupling) and named parameters.
//!
//! The expression is parsed and compiled once by `exmex` (a flat, pre-ordered form that is
//! evaluated without re-parsing); the servo's inner loop only fills in the variables.
//! The operator set is our own, not exmex's default: exactly the functions the spec lists,
//! and no named constants, so that `e` or `E` can be the engineer's parameters.

use std::sync::Arc;

use exmex::{BinOp, Express, FlatEx, MakeOperators, Operator, ops_factory};

use crate::joints::{Joint, N_JOINTS};

/// The variables of a term's own joint, in the order [`CustomTerm::eval`] takes them.
pub const VARIABLES: [&str; 5] = ["th", "w", "u", "r", "t"];
/// What a term may read of another joint `J`, as `th_J, w_J, u_J`: its output position, its
/// velocity and its command as the link sends it (§3, "custom terms across joints").
pub const OTHER_JOINT_VARIABLES: [&str; 3] = ["th", "w", "u"];
/// Every joint's `[th, w, u]` as a term reads them through `th_J, w_J, u_J`, in
/// [`Joint::ALL`](crate::joints::Joint::ALL) order.
pub type OtherJoints = [[f64; 3]; N_JOINTS];
/// The other joints at rest at zero (a term that reads none of them).
pub const NO_OTHER_JOINTS: OtherJoints = [[0.0; 3]; N_JOINTS];
/// Variable slots: the own joint's five, then three per joint.
const SLOTS: usize = 5 + 3 * N_JOINTS;

/// The slot of a variable name: `th` … `t`, or `th_J`, `w_J`, `u_J`.
fn variable_slot(name: &str) -> Option<usize> {
    if let Some(k) = VARIABLES.iter().position(|v| *v == name) {
        return Some(k);
    }
    let (v, j) = name.split_once('_')?;
    let k = OTHER_JOINT_VARIABLES.iter().position(|x| *x == v)?;
    let joint = crate::joints::Joint::from_name(j)?;
    Some(5 + 3 * joint.index() + k)
}

/// Whether `name` is a variable a term can read.
pub fn is_variable(name: &str) -> bool {
    variable_slot(name).is_some()
}
/// The functions a term may call.
pub const FUNCTIONS: [&str; 12] = [
    "sin", "cos", "tan", "exp", "ln", "sqrt", "abs", "tanh", "sign", "min", "max", "pow",
];
/// Variables and parameters of one term together (a bound for the evaluation buffer).
pub const MAX_NAMES: usize = 16;

fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

ops_factory!(
    TermOps,
    f64,
    Operator::make_bin(
        "^",
        BinOp {
            apply: |a, b| a.powf(b),
            prio: 4,
            is_commutative: false,
        }
    ),
    Operator::make_bin(
        "*",
        BinOp {
            apply: |a, b| a * b,
            prio: 2,
            is_commutative: true,
        }
    ),
    Operator::make_bin(
        "/",
        BinOp {
            apply: |a, b| a / b,
            prio: 3,
            is_commutative: false,
        }
    ),
    Operator::make_bin_unary(
        "+",
        BinOp {
            apply: |a, b| a + b,
            prio: 0,
            is_commutative: true,
        },
        |a| a
    ),
    Operator::make_bin_unary(
        "-",
        BinOp {
            apply: |a, b| a - b,
            prio: 1,
            is_commutative: false,
        },
        |a| -a
    ),
    Operator::make_bin(
        "min",
        BinOp {
            apply: |a, b| a.min(b),
            prio: 0,
            is_commutative: true,
        }
    ),
    Operator::make_bin(
        "max",
        BinOp {
            apply: |a, b| a.max(b),
            prio: 0,
            is_commutative: true,
        }
    ),
    Operator::make_bin(
        "pow",
        BinOp {
            apply: |a, b| a.powf(b),
            prio: 0,
            is_commutative: false,
        }
    ),
    Operator::make_unary("sin", |a| a.sin()),
    Operator::make_unary("cos", |a| a.cos()),
    Operator::make_unary("tan", |a| a.tan()),
    Operator::make_unary("exp", |a| a.exp()),
    Operator::make_unary("ln", |a| a.ln()),
    Operator::make_unary("sqrt", |a| a.sqrt()),
    Operator::make_unary("abs", |a| a.abs()),
    Operator::make_unary("tanh", |a| a.tanh()),
    Operator::make_unary("sign", sign)
);

/// The error for an expression exmex refuses. exmex reads a two-argument function nested as
/// the first argument of another but not as the second, and says only "parentheses
/// mismatch" then: the message names the way round that works.
fn cannot_read(expression: &str, e: impl std::fmt::Display) -> String {
    let nested_second = ["min(", "max(", "pow("].iter().any(|f| {
        expression
            .match_indices(f)
            .any(|(i, _)| expression[..i].trim_end().ends_with(','))
    });
    let hint = if nested_second {
        "; a two-argument function (min, max, pow) cannot be the second argument of another: \
         write `max(min(s, x), -s)`, not `max(-s, min(s, x))`"
    } else {
        ""
    };
    format!("cannot read the expression `{expression}`: {e}{hint}")
}

/// The names in `expression` that are not variables: what its parameters must be called.
pub fn parameter_names(expression: &str) -> Result<Vec<String>, String> {
    let flat = FlatEx::<f64, TermOps>::parse(expression).map_err(|e| cannot_read(expression, e))?;
    Ok(flat
        .var_names()
        .iter()
        .filter(|v| !is_variable(v))
        .cloned()
        .collect())
}

/// A term as an engineer types it on the command line or in the station:
/// `JOINT:NAME=EXPRESSION`, e.g. `yaw:ripple=-m*sin(24*th+p)`.
#[derive(Clone, Debug, PartialEq)]
pub struct TermSpec {
    pub joint: crate::joints::Joint,
    pub name: String,
    pub expression: String,
}

impl std::str::FromStr for TermSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let shape = "expected JOINT:NAME=EXPRESSION, e.g. yaw:ripple=-m*sin(24*th+p)";
        let (head, expression) = s.split_once('=').ok_or_else(|| format!("`{s}`: {shape}"))?;
        let (joint, name) = head
            .split_once(':')
            .ok_or_else(|| format!("`{s}`: {shape}"))?;
        let joint: crate::joints::Joint = joint.trim().parse()?;
        // The syntax now; the names once the parameters are known.
        parameter_names(expression)?;
        Ok(TermSpec {
            joint,
            name: name.trim().to_string(),
            expression: expression.trim().to_string(),
        })
    }
}

impl TermSpec {
    /// The term. As in a model file's table (§3), every parameter is declared: a name of the
    /// expression that is neither a variable nor a function must have a starting value in
    /// `starts` (fitted) or be named by `hold` (held at its start, else at 1). Any other name
    /// is refused with where it stands, so that a misspelt variable never becomes a fitted
    /// parameter of its own.
    pub fn build(&self, starts: &[(String, f64)], hold: &[String]) -> Result<CustomTerm, String> {
        own_joint_by_name(self.joint, &self.expression)?;
        let mut parameters = Vec::new();
        for n in parameter_names(&self.expression)? {
            let start = starts.iter().rev().find(|(p, _)| *p == n).map(|(_, v)| *v);
            if start.is_none() && !hold.contains(&n) {
                return Err(unknown_name(&self.expression, &n));
            }
            parameters.push(TermParameter {
                value: start.unwrap_or(1.0),
                fixed: hold.contains(&n),
                name: n,
            });
        }
        CustomTerm::new(&self.name, &self.expression, parameters)
    }
}

/// The column (1-based, in characters) where the name `name` first stands in `expression`
/// as a whole word.
fn column_of(expression: &str, name: &str) -> Option<usize> {
    let is_word = |c: char| c.is_ascii_alphanumeric() || c == '_';
    expression.match_indices(name).find_map(|(i, _)| {
        let before = expression[..i].chars().next_back();
        let after = expression[i + name.len()..].chars().next();
        (!before.is_some_and(is_word) && !after.is_some_and(is_word))
            .then(|| expression[..i].chars().count() + 1)
    })
}

/// The error for a name of a term that is not a variable, a function or a declared
/// parameter, with its column and what was meant where that can be guessed.
fn unknown_name(expression: &str, name: &str) -> String {
    let place = column_of(expression, name)
        .map(|c| format!(" at column {c}"))
        .unwrap_or_default();
    // `r_roll`, `t_pitch`: a variable of another joint that a term cannot read.
    let other_joint = name
        .split_once('_')
        .filter(|(v, j)| VARIABLES.contains(v) && Joint::from_name(j).is_some());
    let hint = match other_joint {
        Some((v, j)) => format!(
            "; of another joint ({j}) a term reads {}, not `{v}`",
            OTHER_JOINT_VARIABLES.map(|x| format!("{x}_{j}")).join(", ")
        ),
        None => String::new(),
    };
    format!(
        "unknown name `{name}`{place} of `{expression}`: not a variable ({}; of another joint J: {}), a function ({}) or a parameter given a starting value (--param {name}=VALUE) or held (--hold {name}){hint}",
        VARIABLES.join(", "),
        OTHER_JOINT_VARIABLES.map(|x| format!("{x}_J")).join(", "),
        FUNCTIONS.join(", ")
    )
}

/// A term of joint `joint` that names its own joint as another (`th_yaw` in a yaw term) is
/// refused: its own variables are `th, w, u`, which the twin and the fits read alike.
pub fn own_joint_by_name(joint: Joint, expression: &str) -> Result<(), String> {
    let names =
        FlatEx::<f64, TermOps>::parse(expression).map_err(|e| cannot_read(expression, e))?;
    for n in names.var_names() {
        if let Some((v, j)) = n.split_once('_')
            && OTHER_JOINT_VARIABLES.contains(&v)
            && Joint::from_name(j) == Some(joint)
        {
            let place = column_of(expression, n)
                .map(|c| format!(" at column {c}"))
                .unwrap_or_default();
            return Err(format!(
                "`{n}`{place} of `{expression}` names the term's own joint ({joint}): write `{v}`"
            ));
        }
    }
    Ok(())
}

/// `NAME=VALUE`, a parameter's starting value.
pub fn parse_assignment(s: &str) -> Result<(String, f64), String> {
    let (name, value) = s
        .split_once('=')
        .ok_or_else(|| format!("`{s}`: expected NAME=VALUE, e.g. m=1.0"))?;
    let v: f64 = value
        .trim()
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite())
        .ok_or_else(|| format!("`{s}`: `{}` is not a finite number", value.trim()))?;
    Ok((name.trim().to_string(), v))
}

/// One named parameter of a custom term.
#[derive(Clone, Debug, PartialEq)]
pub struct TermParameter {
    pub name: String,
    pub value: f64,
    /// Held at `value` by the fits.
    pub fixed: bool,
}

impl TermParameter {
    pub fn free(name: &str, value: f64) -> Self {
        TermParameter {
            name: name.to_string(),
            value,
            fixed: false,
        }
    }

    pub fn fixed(name: &str, value: f64) -> Self {
        TermParameter {
            fixed: true,
            ..TermParameter::free(name, value)
        }
    }
}

/// Where each of the compiled expression's names takes its value from.
#[derive(Clone, Copy, Debug)]
enum Source {
    Variable(usize),
    Parameter(usize),
}

#[derive(Debug)]
struct Compiled {
    flat: FlatEx<f64, TermOps>,
    /// One per name of `flat`, in exmex's order (alphabetical).
    sources: Vec<Source>,
}

/// A term `a += expr(th, w, u, r, t; parameters)`, in joint units per second squared.
#[derive(Clone)]
pub struct CustomTerm {
    pub name: String,
    expression: String,
    pub parameters: Vec<TermParameter>,
    compiled: Arc<Compiled>,
}

impl std::fmt::Debug for CustomTerm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CustomTerm")
            .field("name", &self.name)
            .field("expression", &self.expression)
            .field("parameters", &self.parameters)
            .finish()
    }
}

impl PartialEq for CustomTerm {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
            && self.expression == other.expression
            && self.parameters == other.parameters
    }
}

fn is_identifier(s: &str) -> bool {
    let mut chars = s.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

impl CustomTerm {
    /// Compiles `expression`. The error names the offending name (an unknown one, a
    /// parameter that shadows a variable or function, or one the expression never uses).
    /// Parameters are kept sorted by name (the order a model file reads back in).
    pub fn new(
        name: &str,
        expression: &str,
        mut parameters: Vec<TermParameter>,
    ) -> Result<CustomTerm, String> {
        parameters.sort_by(|a, b| a.name.cmp(&b.name));
        if !is_identifier(name) {
            return Err(format!(
                "`{name}` is not a term name (letters, digits and _)"
            ));
        }
        for (i, p) in parameters.iter().enumerate() {
            if !is_identifier(&p.name) {
                return Err(format!("`{}` is not a parameter name", p.name));
            }
            if is_variable(&p.name) || FUNCTIONS.contains(&p.name.as_str()) {
                return Err(format!(
                    "parameter `{}` has the name of a variable or function",
                    p.name
                ));
            }
            if parameters[..i].iter().any(|q| q.name == p.name) {
                return Err(format!("parameter `{}` is given twice", p.name));
            }
            if !p.value.is_finite() {
                return Err(format!(
                    "parameter `{}` must be a finite number, got {}",
                    p.name, p.value
                ));
            }
        }
        let flat =
            FlatEx::<f64, TermOps>::parse(expression).map_err(|e| cannot_read(expression, e))?;
        let mut sources = Vec::new();
        for var in flat.var_names() {
            let source = if let Some(k) = variable_slot(var) {
                Source::Variable(k)
            } else if let Some(i) = parameters.iter().position(|p| &p.name == var) {
                Source::Parameter(i)
            } else {
                return Err(format!(
                    "unknown name `{var}` in `{expression}` (variables: {}, and of another joint J {}; functions: {}; parameters: {})",
                    VARIABLES.join(", "),
                    OTHER_JOINT_VARIABLES.map(|x| format!("{x}_J")).join(", "),
                    FUNCTIONS.join(", "),
                    if parameters.is_empty() {
                        "none".to_string()
                    } else {
                        parameters
                            .iter()
                            .map(|p| p.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    }
                ));
            };
            sources.push(source);
        }
        if let Some(unused) = parameters
            .iter()
            .find(|p| !flat.var_names().iter().any(|v| v == &p.name))
        {
            return Err(format!(
                "parameter `{}` does not appear in `{expression}`",
                unused.name
            ));
        }
        if sources.len() > MAX_NAMES {
            return Err(format!(
                "`{expression}` uses {} names; a term takes at most {MAX_NAMES}",
                sources.len()
            ));
        }
        Ok(CustomTerm {
            name: name.to_string(),
            expression: expression.to_string(),
            parameters,
            compiled: Arc::new(Compiled { flat, sources }),
        })
    }

    /// Whether the expression uses the variable `name` (one of [`VARIABLES`], or `th_J`,
    /// `w_J`, `u_J`).
    pub fn uses(&self, name: &str) -> bool {
        variable_slot(name).is_some_and(|k| {
            self.compiled
                .sources
                .iter()
                .any(|s| matches!(s, Source::Variable(i) if *i == k))
        })
    }

    /// The other joints the expression reads (`th_J`, `w_J`, `u_J`).
    pub fn other_joints(&self) -> Vec<Joint> {
        Joint::ALL
            .into_iter()
            .filter(|j| {
                OTHER_JOINT_VARIABLES
                    .iter()
                    .any(|v| self.uses(&format!("{v}_{}", j.name())))
            })
            .collect()
    }

    pub fn expression(&self) -> &str {
        &self.expression
    }

    pub fn parameter(&self, name: &str) -> Option<&TermParameter> {
        self.parameters.iter().find(|p| p.name == name)
    }

    /// The same term with parameter `i` set to `value` (no recompilation).
    pub fn with_value(&self, i: usize, value: f64) -> CustomTerm {
        let mut t = self.clone();
        t.parameters[i].value = value;
        t
    }

    /// The term prepared for the inner loop with its current parameter values.
    pub fn prepare(&self) -> PreparedTerm {
        let mut values = [0.0; MAX_NAMES];
        let mut variable_slots = [usize::MAX; SLOTS];
        for (slot, source) in self.compiled.sources.iter().enumerate() {
            match *source {
                Source::Variable(k) => variable_slots[k] = slot,
                Source::Parameter(i) => values[slot] = self.parameters[i].value,
            }
        }
        PreparedTerm {
            compiled: Arc::clone(&self.compiled),
            values,
            variable_slots,
        }
    }

    /// The term's value at its own joint's `[th, w, u, r, t]` and the other joints' state.
    pub fn eval(&self, own: [f64; 5], others: &OtherJoints) -> f64 {
        self.prepare().eval(own, others)
    }
}

/// A compiled term with its parameter values filled in.
#[derive(Clone, Debug)]
pub struct PreparedTerm {
    compiled: Arc<Compiled>,
    values: [f64; MAX_NAMES],
    /// Where each of `th, w, u, r, t` and then every joint's `th, w, u` goes in `values`;
    /// `usize::MAX` when unused.
    variable_slots: [usize; SLOTS],
}

impl PreparedTerm {
    /// The value at the own joint's `[th, w, u, r, t]` and the other joints' `[th, w, u]`;
    /// NaN if the expression cannot be evaluated.
    #[inline]
    pub fn eval(&self, own: [f64; 5], others: &OtherJoints) -> f64 {
        let mut values = self.values;
        for (k, &slot) in self.variable_slots.iter().enumerate() {
            if slot != usize::MAX {
                values[slot] = if k < 5 {
                    own[k]
                } else {
                    others[(k - 5) / 3][(k - 5) % 3]
                };
            }
        }
        let n = self.compiled.sources.len();
        self.compiled.flat.eval(&values[..n]).unwrap_or(f64::NAN)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spec_example_evaluates() {
        let t = CustomTerm::new(
            "ripple",
            "-m * sin(n * th + p) * (1 + e * tanh(w / 0.01))",
            vec![
                TermParameter::free("m", 1.5),
                TermParameter::free("p", 0.2),
                TermParameter::free("e", 0.1),
                TermParameter::fixed("n", 24.0),
            ],
        )
        .unwrap();
        let (th, w) = (0.3, -0.004);
        let want = -1.5 * (24.0 * th + 0.2f64).sin() * (1.0 + 0.1 * (w / 0.01f64).tanh());
        assert!((t.eval([th, w, 0.0, 0.0, 0.0], &NO_OTHER_JOINTS) - want).abs() < 1e-14);
    }

    #[test]
    fn every_listed_function_is_known_and_sign_is_zero_at_zero() {
        let t = CustomTerm::new(
            "all",
            "sin(th)+cos(th)+tan(th)+exp(w)+ln(2+u)+sqrt(4+r)+abs(t)+tanh(w)+sign(u)+min(th,w)+max(th,w)+pow(2,th)+th^2",
            vec![],
        )
        .unwrap();
        let [th, w, u, r, tt] = [0.5f64, -0.25, 0.0, 1.0, -2.0];
        let want = th.sin()
            + th.cos()
            + th.tan()
            + w.exp()
            + (2.0 + u).ln()
            + (4.0 + r).sqrt()
            + tt.abs()
            + w.tanh()
            + 0.0
            + th.min(w)
            + th.max(w)
            + 2f64.powf(th)
            + th * th;
        assert!((t.eval([th, w, u, r, tt], &NO_OTHER_JOINTS) - want).abs() < 1e-12);
    }

    #[test]
    fn a_spec_from_the_command_line_builds_its_term() {
        let spec: TermSpec = "yaw:ripple=-m*sin(24*th+p)".parse().unwrap();
        assert_eq!(spec.joint, crate::joints::Joint::Yaw);
        let t = spec
            .build(
                &[
                    parse_assignment("p=0.5").unwrap(),
                    parse_assignment("m=2").unwrap(),
                ],
                &["p".into()],
            )
            .unwrap();
        assert_eq!(t.parameter("m"), Some(&TermParameter::free("m", 2.0)));
        assert_eq!(t.parameter("p"), Some(&TermParameter::fixed("p", 0.5)));
        // A held parameter without a value is held at 1.
        let t = spec
            .build(&[parse_assignment("m=2").unwrap()], &["p".into()])
            .unwrap();
        assert_eq!(t.parameter("p"), Some(&TermParameter::fixed("p", 1.0)));
        // A name that is not declared is refused with where it stands.
        let e = spec
            .build(&[parse_assignment("m=2").unwrap()], &[])
            .unwrap_err();
        assert!(
            e.contains("unknown name `p` at column 14 of `-m*sin(24*th+p)`"),
            "{e}"
        );
        // Another joint's velocity is a variable; its reference is not, nor the own joint
        // by name.
        let coupled: TermSpec = "yaw:cpl=-kc*w_roll".parse().unwrap();
        let t = coupled
            .build(&[parse_assignment("kc=0.5").unwrap()], &[])
            .unwrap();
        assert_eq!(t.other_joints(), vec![Joint::Roll]);
        let mut others = NO_OTHER_JOINTS;
        others[Joint::Roll.index()] = [0.1, 2.0, 0.3];
        assert_eq!(t.eval([0.0; 5], &others), -1.0);
        let e = "yaw:cpl=-kc*r_roll"
            .parse::<TermSpec>()
            .unwrap()
            .build(&[parse_assignment("kc=0.5").unwrap()], &[])
            .unwrap_err();
        assert!(
            e.contains("unknown name `r_roll` at column 5")
                && e.contains("of another joint (roll) a term reads th_roll, w_roll, u_roll"),
            "{e}"
        );
        let e = "yaw:cpl=-kc*th_yaw"
            .parse::<TermSpec>()
            .unwrap()
            .build(&[parse_assignment("kc=0.5").unwrap()], &[])
            .unwrap_err();
        assert!(
            e.contains("`th_yaw` at column 5") && e.contains("write `th`"),
            "{e}"
        );
        assert!("yaw-ripple".parse::<TermSpec>().is_err());
        assert!("elbow:x=th".parse::<TermSpec>().is_err());
        assert!(parse_assignment("m=abc").is_err());
    }

    #[test]
    fn a_clamp_nests_min_and_max() {
        // exmex reads a two-argument function nested as the first argument of another, not as
        // the second: `max(min(s, x), -s)` clamps, `max(-s, min(s, x))` is refused.
        let t = CustomTerm::new(
            "duty",
            "max(min(s, r - th), -s)",
            vec![TermParameter::free("s", 0.4)],
        )
        .unwrap();
        let at = |th: f64| t.eval([th, 0.0, 0.0, 0.0, 0.0], &NO_OTHER_JOINTS);
        assert_eq!((at(1.0), at(-1.0), at(0.1)), (-0.4, 0.4, -0.1));
        let refused = CustomTerm::new(
            "duty",
            "max(-s, min(s, r - th))",
            vec![TermParameter::free("s", 0.4)],
        )
        .unwrap_err();
        assert!(refused.contains("write `max(min(s, x), -s)`"), "{refused}");
        // Other mistakes get no such advice.
        let other = CustomTerm::new("duty", "max(s, r - th", vec![TermParameter::free("s", 0.4)])
            .unwrap_err();
        assert!(!other.contains("write `max"), "{other}");
    }

    #[test]
    fn bad_names_are_named() {
        let e = CustomTerm::new(
            "x",
            "-c * tanh(v / 0.01)",
            vec![TermParameter::free("c", 1.0)],
        )
        .unwrap_err();
        assert!(e.contains("unknown name `v`"), "{e}");
        let e = CustomTerm::new(
            "x",
            "-c * th",
            vec![TermParameter::free("c", 1.0), TermParameter::free("k", 1.0)],
        )
        .unwrap_err();
        assert!(e.contains("`k` does not appear"), "{e}");
        let e = CustomTerm::new("x", "w * th", vec![TermParameter::free("w", 1.0)]).unwrap_err();
        assert!(e.contains("name of a variable"), "{e}");
        assert!(CustomTerm::new("x", "sin(", vec![]).is_err());
    }
}
