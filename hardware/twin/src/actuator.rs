//! The actuator model of §3: one velocity servo per joint, as seen from the host.
//!
//! A command `u` (desired joint velocity, constant over each sample period) goes in, a
//! measured joint position comes out. The base model is a first-order velocity loop with gain
//! `k` and time constant `tau`; on top of it sits a catalogue of named effects, each with
//! named parameters ([`EffectKind`]), and the engineer's own terms ([`CustomTerm`]). To add
//! an effect: add a variant to [`Effect`] and [`EffectKind`], give it its parameter names and
//! domains, and add its term in [`LaneParams`] and [`acceleration`]; files,
//! calibration and the CLI pick it up from the catalogue.

use crate::custom_term::{CustomTerm, NO_OTHER_JOINTS, OtherJoints, PreparedTerm};
use crate::fast_math;
use crate::joints::{Joint, JointVector, N_JOINTS};
use crate::noise::NoiseSource;

/// Integration step, seconds (§3: h = 1 ms).
pub const STEP: f64 = 0.001;
/// Longest transport delay the model takes, seconds (the ring buffer's length).
pub const MAX_DELAY: f64 = 0.5;
const DELAY_SLOTS: usize = 512;
const DELAY_MASK: usize = DELAY_SLOTS - 1;

/// Smoothing width of the friction sign, joint units per second (fixed by §3).
pub const FRICTION_EPS: f64 = 0.01;

/// The kinds of effect in the catalogue, in the order the spec lists them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum EffectKind {
    Delay,
    Saturation,
    Coulomb,
    Stribeck,
    Hysteresis,
    Gravity,
    LoadFriction,
    Drag,
    Offset,
    Cogging,
    PositionLoop,
    Backlash,
    Elastic,
    AccelLimit,
    Quantization,
}

/// The values a parameter may take.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Domain {
    /// ≥ 0 (0 is the same as the effect absent).
    NonNegative,
    /// > 0.
    Positive,
    /// Any finite number (offsets, phases).
    Any,
}

impl EffectKind {
    pub const ALL: [EffectKind; 15] = [
        EffectKind::Delay,
        EffectKind::Saturation,
        EffectKind::Coulomb,
        EffectKind::Stribeck,
        EffectKind::Hysteresis,
        EffectKind::Gravity,
        EffectKind::LoadFriction,
        EffectKind::Drag,
        EffectKind::Offset,
        EffectKind::Cogging,
        EffectKind::PositionLoop,
        EffectKind::Backlash,
        EffectKind::Elastic,
        EffectKind::AccelLimit,
        EffectKind::Quantization,
    ];

    pub fn name(self) -> &'static str {
        match self {
            EffectKind::Delay => "delay",
            EffectKind::Saturation => "saturation",
            EffectKind::Coulomb => "coulomb",
            EffectKind::Stribeck => "stribeck",
            EffectKind::Hysteresis => "hysteresis",
            EffectKind::Gravity => "gravity",
            EffectKind::LoadFriction => "load_friction",
            EffectKind::Drag => "drag",
            EffectKind::Offset => "offset",
            EffectKind::Cogging => "cogging",
            EffectKind::PositionLoop => "position_loop",
            EffectKind::Backlash => "backlash",
            EffectKind::Elastic => "elastic",
            EffectKind::AccelLimit => "accel_limit",
            EffectKind::Quantization => "quantization",
        }
    }

    pub fn from_name(name: &str) -> Option<EffectKind> {
        EffectKind::ALL.into_iter().find(|e| e.name() == name)
    }

    /// Parameter names, in the order of [`Effect::parameters`].
    pub fn parameter_names(self) -> &'static [&'static str] {
        match self {
            EffectKind::Delay => &["d"],
            EffectKind::Saturation => &["v"],
            EffectKind::Coulomb => &["c"],
            EffectKind::Stribeck => &["s", "vs"],
            EffectKind::Hysteresis => &["c", "x0"],
            EffectKind::Gravity => &["g", "p"],
            EffectKind::LoadFriction => &["mu"],
            EffectKind::Drag => &["cd"],
            EffectKind::Offset => &["o"],
            EffectKind::Cogging => &["m", "n", "p"],
            EffectKind::PositionLoop => &["kp"],
            EffectKind::Backlash => &["b"],
            EffectKind::Elastic => &["f", "zeta", "rho"],
            EffectKind::AccelLimit => &["a"],
            EffectKind::Quantization => &["r"],
        }
    }

    /// The domain of each parameter, in [`EffectKind::parameter_names`] order.
    pub fn parameter_domains(self) -> &'static [Domain] {
        use Domain::*;
        match self {
            EffectKind::Saturation | EffectKind::AccelLimit => &[Positive],
            EffectKind::Stribeck | EffectKind::Hysteresis => &[NonNegative, Positive],
            EffectKind::Elastic => &[Positive, NonNegative, NonNegative],
            EffectKind::Gravity => &[NonNegative, Any],
            EffectKind::Offset => &[Any],
            EffectKind::Cogging => &[NonNegative, Positive, Any],
            EffectKind::Delay
            | EffectKind::Coulomb
            | EffectKind::LoadFriction
            | EffectKind::Drag
            | EffectKind::PositionLoop
            | EffectKind::Backlash
            | EffectKind::Quantization => &[NonNegative],
        }
    }

    /// The value a model file may leave out (§3: gravity's angle offset defaults to 0).
    pub fn parameter_default(self, name: &str) -> Option<f64> {
        match (self, name) {
            (EffectKind::Gravity, "p") => Some(0.0),
            _ => None,
        }
    }

    /// What the effect stands for, in words, for reports and the UI.
    pub fn meaning(self) -> &'static str {
        match self {
            EffectKind::Delay => "transport delay of the command link",
            EffectKind::Saturation => "the servo's speed ceiling: the command is clipped",
            EffectKind::Coulomb => "dry friction",
            EffectKind::Stribeck => "breakaway friction decaying with speed",
            EffectKind::Hysteresis => {
                "dry friction with pre-sliding: a stiff spring just after each reversal (Dahl)"
            }
            EffectKind::Gravity => "load torque proportional to sin(angle + p)",
            EffectKind::LoadFriction => {
                "dry friction that grows with the gravity load the gears carry"
            }
            EffectKind::Drag => "damping that grows with the square of the speed",
            EffectKind::Offset => "constant bias: drive offset or constant load",
            EffectKind::Cogging => "position-periodic torque ripple",
            EffectKind::PositionLoop => {
                "stiffness toward the integrated command (a position servo)"
            }
            EffectKind::Backlash => "transmission dead band between motor and output",
            EffectKind::Elastic => {
                "a spring and damper between motor and load: resonance, ringing, lag"
            }
            EffectKind::AccelLimit => "saturation of the servo's acceleration",
            EffectKind::Quantization => "encoder resolution of the measurement",
        }
    }

    /// Builds the effect from parameters in [`EffectKind::parameter_names`] order.
    pub fn with_parameters(self, p: &[f64]) -> Effect {
        assert_eq!(
            p.len(),
            self.parameter_names().len(),
            "{} takes {:?}",
            self.name(),
            self.parameter_names()
        );
        match self {
            EffectKind::Delay => Effect::Delay { d: p[0] },
            EffectKind::Saturation => Effect::Saturation { v: p[0] },
            EffectKind::Coulomb => Effect::Coulomb { c: p[0] },
            EffectKind::Stribeck => Effect::Stribeck { s: p[0], vs: p[1] },
            EffectKind::Hysteresis => Effect::Hysteresis { c: p[0], x0: p[1] },
            EffectKind::Gravity => Effect::Gravity { g: p[0], p: p[1] },
            EffectKind::LoadFriction => Effect::LoadFriction { mu: p[0] },
            EffectKind::Drag => Effect::Drag { cd: p[0] },
            EffectKind::Offset => Effect::Offset { o: p[0] },
            EffectKind::Cogging => Effect::Cogging {
                m: p[0],
                n: p[1],
                p: p[2],
            },
            EffectKind::PositionLoop => Effect::PositionLoop { kp: p[0] },
            EffectKind::Backlash => Effect::Backlash { b: p[0] },
            EffectKind::Elastic => Effect::Elastic {
                f: p[0],
                zeta: p[1],
                rho: p[2],
            },
            EffectKind::AccelLimit => Effect::AccelLimit { a: p[0] },
            EffectKind::Quantization => Effect::Quantization { r: p[0] },
        }
    }
}

impl std::fmt::Display for EffectKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One effect of the catalogue with its parameters (units: joint units, seconds).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Effect {
    /// `u_d = u(t - d)`; `d` a multiple of 1 ms.
    Delay { d: f64 },
    /// `u_d = clamp(u_d, -v, v)`.
    Saturation { v: f64 },
    /// `- c·tanh(w/eps)`.
    Coulomb { c: f64 },
    /// `- s·exp(-(w/vs)²)·tanh(w/eps)`.
    Stribeck { s: f64, vs: f64 },
    /// `- z`, with the Dahl friction state `dz/dt = (|w|/x0)·(c·sgn(w) - z)`: `c` the sliding
    /// level, `x0` the pre-sliding displacement over which it builds up after a reversal.
    Hysteresis { c: f64, x0: f64 },
    /// `- g·sin(th + p)`.
    Gravity { g: f64, p: f64 },
    /// `- mu·|g·sin(th + p)|·tanh(w/eps)`, with the joint's gravity `g`, `p`.
    LoadFriction { mu: f64 },
    /// `- cd·w·|w|`.
    Drag { cd: f64 },
    /// `+ o`.
    Offset { o: f64 },
    /// `- m·sin(n·th + p)`.
    Cogging { m: f64, n: f64, p: f64 },
    /// `+ kp·(r - th)`.
    PositionLoop { kp: f64 },
    /// Output follows the motor with a dead band of width `b`.
    Backlash { b: f64 },
    /// A two-mass transmission: spring and damper between motor and load, resonance `f` (Hz,
    /// the load against a held motor), damping ratio `zeta`, load-to-motor inertia ratio
    /// `rho`; the encoder is on the load.
    Elastic { f: f64, zeta: f64, rho: f64 },
    /// `a = clamp(a, -A, A)`.
    AccelLimit { a: f64 },
    /// `measured = r·round(q/r)`.
    Quantization { r: f64 },
}

impl Effect {
    pub fn kind(&self) -> EffectKind {
        match self {
            Effect::Delay { .. } => EffectKind::Delay,
            Effect::Saturation { .. } => EffectKind::Saturation,
            Effect::Coulomb { .. } => EffectKind::Coulomb,
            Effect::Stribeck { .. } => EffectKind::Stribeck,
            Effect::Hysteresis { .. } => EffectKind::Hysteresis,
            Effect::Gravity { .. } => EffectKind::Gravity,
            Effect::LoadFriction { .. } => EffectKind::LoadFriction,
            Effect::Drag { .. } => EffectKind::Drag,
            Effect::Offset { .. } => EffectKind::Offset,
            Effect::Cogging { .. } => EffectKind::Cogging,
            Effect::PositionLoop { .. } => EffectKind::PositionLoop,
            Effect::Backlash { .. } => EffectKind::Backlash,
            Effect::Elastic { .. } => EffectKind::Elastic,
            Effect::AccelLimit { .. } => EffectKind::AccelLimit,
            Effect::Quantization { .. } => EffectKind::Quantization,
        }
    }

    /// Parameters in [`EffectKind::parameter_names`] order.
    pub fn parameters(&self) -> Vec<f64> {
        match *self {
            Effect::Delay { d } => vec![d],
            Effect::Saturation { v } => vec![v],
            Effect::Coulomb { c } => vec![c],
            Effect::Stribeck { s, vs } => vec![s, vs],
            Effect::Hysteresis { c, x0 } => vec![c, x0],
            Effect::Gravity { g, p } => vec![g, p],
            Effect::LoadFriction { mu } => vec![mu],
            Effect::Drag { cd } => vec![cd],
            Effect::Offset { o } => vec![o],
            Effect::Cogging { m, n, p } => vec![m, n, p],
            Effect::PositionLoop { kp } => vec![kp],
            Effect::Backlash { b } => vec![b],
            Effect::Elastic { f, zeta, rho } => vec![f, zeta, rho],
            Effect::AccelLimit { a } => vec![a],
            Effect::Quantization { r } => vec![r],
        }
    }

    /// Checks the parameter values; the message starts with the parameter's name.
    pub fn validate(&self) -> Result<(), String> {
        let kind = self.kind();
        for ((name, v), domain) in kind
            .parameter_names()
            .iter()
            .zip(self.parameters())
            .zip(kind.parameter_domains())
        {
            let ok = v.is_finite()
                && match domain {
                    Domain::NonNegative => v >= 0.0,
                    Domain::Positive => v > 0.0,
                    Domain::Any => true,
                };
            if !ok {
                let what = match domain {
                    Domain::NonNegative => "a finite number ≥ 0",
                    Domain::Positive => "a finite number > 0",
                    Domain::Any => "a finite number",
                };
                return Err(format!("{name} must be {what}, got {v}"));
            }
        }
        match *self {
            Effect::Delay { d } if !is_whole_ms(d) => {
                Err(format!("d must be a multiple of 1 ms, got {d} s"))
            }
            Effect::Delay { d } if d > MAX_DELAY => {
                Err(format!("d must be at most {MAX_DELAY} s, got {d} s"))
            }
            Effect::Elastic { f, rho, .. } if elastic_resonance(f, rho) > MAX_ELASTIC_RESONANCE => {
                Err(format!(
                    "f·√(1 + rho) (the transmission's resonance with the motor free, {:.1} Hz) must be at most {MAX_ELASTIC_RESONANCE} Hz: the 1 ms integrator does not resolve a faster one",
                    elastic_resonance(f, rho)
                ))
            }
            _ => Ok(()),
        }
    }
}

/// The highest resonance an elastic transmission may have (motor free, Hz): about 13 steps
/// of the 1 ms integrator per period, where semi-implicit Euler keeps the frequency within
/// 1 % and the damping within a few per cent.
pub const MAX_ELASTIC_RESONANCE: f64 = 75.0;

/// The resonance of a two-mass transmission with both masses free: `f·√(1 + rho)`.
pub fn elastic_resonance(f: f64, rho: f64) -> f64 {
    f * (1.0 + rho).sqrt()
}

fn is_whole_ms(seconds: f64) -> bool {
    let ms = seconds / STEP;
    (ms - ms.round()).abs() < 1e-6
}

/// The model of one joint: the base `k`, `tau`, its active effects (at most one per kind) and
/// the engineer's custom terms (distinct names).
#[derive(Clone, Debug, PartialEq)]
pub struct JointModel {
    pub k: f64,
    pub tau: f64,
    effects: Vec<Effect>,
    custom: Vec<CustomTerm>,
}

impl JointModel {
    pub fn new(k: f64, tau: f64) -> Self {
        JointModel {
            k,
            tau,
            effects: Vec::new(),
            custom: Vec::new(),
        }
    }

    /// The nominal model of §3: k = 1, tau per joint, no effects.
    pub fn nominal(joint: Joint) -> Self {
        let tau = match joint {
            Joint::Pitch | Joint::Yaw => 0.040,
            Joint::Insertion => 0.030,
            Joint::Roll => 0.020,
        };
        JointModel::new(1.0, tau)
    }

    /// Active effects, in catalogue order.
    pub fn effects(&self) -> &[Effect] {
        &self.effects
    }

    /// The kinds of its effects, in catalogue order.
    pub fn effect_kinds(&self) -> Vec<EffectKind> {
        let mut kinds: Vec<EffectKind> = self.effects.iter().map(|e| e.kind()).collect();
        kinds.sort();
        kinds
    }

    pub fn effect(&self, kind: EffectKind) -> Option<&Effect> {
        self.effects.iter().find(|e| e.kind() == kind)
    }

    /// Adds the effect, or replaces the one of the same kind.
    pub fn set_effect(&mut self, effect: Effect) {
        self.effects.retain(|e| e.kind() != effect.kind());
        self.effects.push(effect);
        self.effects.sort_by_key(|e| e.kind());
    }

    pub fn remove_effect(&mut self, kind: EffectKind) -> Option<Effect> {
        let i = self.effects.iter().position(|e| e.kind() == kind)?;
        Some(self.effects.remove(i))
    }

    pub fn with_effect(mut self, effect: Effect) -> Self {
        self.set_effect(effect);
        self
    }

    /// Custom terms, in the order they were added.
    pub fn custom_terms(&self) -> &[CustomTerm] {
        &self.custom
    }

    pub fn custom_term(&self, name: &str) -> Option<&CustomTerm> {
        self.custom.iter().find(|t| t.name == name)
    }

    /// Adds the term, or replaces the one of the same name where it stood.
    pub fn set_custom_term(&mut self, term: CustomTerm) {
        match self.custom.iter_mut().find(|t| t.name == term.name) {
            Some(slot) => *slot = term,
            None => self.custom.push(term),
        }
    }

    pub fn remove_custom_term(&mut self, name: &str) -> Option<CustomTerm> {
        let i = self.custom.iter().position(|t| t.name == name)?;
        Some(self.custom.remove(i))
    }

    pub fn with_custom_term(mut self, term: CustomTerm) -> Self {
        self.set_custom_term(term);
        self
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.k.is_finite() && self.k > 0.0) {
            return Err(format!("k must be a finite number > 0, got {}", self.k));
        }
        if !(self.tau.is_finite() && self.tau >= STEP) {
            return Err(format!(
                "tau must be ≥ 0.001 s (the integration step), got {}",
                self.tau
            ));
        }
        for e in &self.effects {
            e.validate()
                .map_err(|m| format!("effect {}: {m}", e.kind()))?;
        }
        if self.effect(EffectKind::LoadFriction).is_some()
            && self.effect(EffectKind::Gravity).is_none()
        {
            return Err(
                "effect load_friction scales with the joint's gravity load: add gravity to the same joint"
                    .into(),
            );
        }
        Ok(())
    }
}

/// The model of the whole rig: one [`JointModel`] per joint.
#[derive(Clone, Debug, PartialEq)]
pub struct ActuatorModel {
    pub joints: [JointModel; N_JOINTS],
}

impl Default for ActuatorModel {
    fn default() -> Self {
        ActuatorModel::nominal()
    }
}

impl ActuatorModel {
    pub fn nominal() -> Self {
        ActuatorModel {
            joints: Joint::ALL.map(JointModel::nominal),
        }
    }

    pub fn joint(&self, joint: Joint) -> &JointModel {
        &self.joints[joint.index()]
    }

    pub fn joint_mut(&mut self, joint: Joint) -> &mut JointModel {
        &mut self.joints[joint.index()]
    }

    pub fn validate(&self) -> Result<(), String> {
        for j in Joint::ALL {
            self.joint(j)
                .validate()
                .map_err(|m| format!("joints.{j}: {m}"))?;
        }
        Ok(())
    }
}

/// The number of servos one [`ServoLanes`] steps side by side: the rig's four joints.
const LANES: usize = N_JOINTS;
use fast_math::lanes::{Lane, clamp_symmetric, splat};
/// The lanes as they are kept between steps: portable SIMD.
type Lanes = wide::f64x4;

/// Joint models flattened for the inner loop, one lane each: absent effects become neutral
/// values (0, or no limit), so every lane runs the same arithmetic.
#[derive(Clone, Copy, Debug)]
struct LaneParams<L> {
    k: L,
    inv_tau: L,
    delay_steps: [usize; LANES],
    saturation: L,
    coulomb: L,
    stribeck: L,
    inv_vs: L,
    hysteresis: L,
    step_over_x0: L,
    gravity: L,
    gravity_phase: L,
    load_friction: L,
    drag: L,
    offset: L,
    cogging: L,
    cogging_periods: L,
    cogging_phase: L,
    position_gain: L,
    half_backlash: L,
    elastic_stiffness: L,
    elastic_damping: L,
    elastic_rho: L,
    accel_limit: L,
    resolution: [f64; LANES],
    /// Whether any lane has the effect: a term no lane has is skipped (the nominal twin
    /// skips them all). These branches never change during a run, so they cost nothing.
    any_delay: bool,
    any_friction: bool,
    any_stribeck: bool,
    any_hysteresis: bool,
    any_drag: bool,
    any_gravity: bool,
    any_cogging: bool,
    any_loads: bool,
    any_elastic: bool,
    /// Every lane's transmission is elastic: the plain backlash update is not needed.
    all_elastic: bool,
}

/// Flat per-lane values while the models are read.
#[derive(Default)]
struct LaneValues {
    k: [f64; LANES],
    inv_tau: [f64; LANES],
    saturation: [f64; LANES],
    coulomb: [f64; LANES],
    stribeck: [f64; LANES],
    inv_vs: [f64; LANES],
    hysteresis: [f64; LANES],
    step_over_x0: [f64; LANES],
    gravity: [f64; LANES],
    gravity_phase: [f64; LANES],
    load_friction: [f64; LANES],
    drag: [f64; LANES],
    offset: [f64; LANES],
    cogging: [f64; LANES],
    cogging_periods: [f64; LANES],
    cogging_phase: [f64; LANES],
    position_gain: [f64; LANES],
    half_backlash: [f64; LANES],
    elastic_stiffness: [f64; LANES],
    elastic_damping: [f64; LANES],
    elastic_rho: [f64; LANES],
    accel_limit: [f64; LANES],
}

impl<L: Lane> LaneParams<L> {
    /// The same values in another lane type.
    #[inline(always)]
    fn to<M: Lane>(&self) -> LaneParams<M> {
        let c = |x: L| M::new(x.to_array());
        LaneParams {
            k: c(self.k),
            inv_tau: c(self.inv_tau),
            delay_steps: self.delay_steps,
            saturation: c(self.saturation),
            coulomb: c(self.coulomb),
            stribeck: c(self.stribeck),
            inv_vs: c(self.inv_vs),
            hysteresis: c(self.hysteresis),
            step_over_x0: c(self.step_over_x0),
            gravity: c(self.gravity),
            gravity_phase: c(self.gravity_phase),
            load_friction: c(self.load_friction),
            drag: c(self.drag),
            offset: c(self.offset),
            cogging: c(self.cogging),
            cogging_periods: c(self.cogging_periods),
            cogging_phase: c(self.cogging_phase),
            position_gain: c(self.position_gain),
            half_backlash: c(self.half_backlash),
            elastic_stiffness: c(self.elastic_stiffness),
            elastic_damping: c(self.elastic_damping),
            elastic_rho: c(self.elastic_rho),
            accel_limit: c(self.accel_limit),
            resolution: self.resolution,
            any_delay: self.any_delay,
            any_friction: self.any_friction,
            any_stribeck: self.any_stribeck,
            any_hysteresis: self.any_hysteresis,
            any_drag: self.any_drag,
            any_gravity: self.any_gravity,
            any_cogging: self.any_cogging,
            any_loads: self.any_loads,
            any_elastic: self.any_elastic,
            all_elastic: self.all_elastic,
        }
    }
}

impl LaneParams<Lanes> {
    /// Lane `i` runs `models[i]`.
    fn from_models(models: [&JointModel; LANES]) -> Self {
        let mut v = LaneValues {
            saturation: [f64::INFINITY; LANES],
            accel_limit: [f64::INFINITY; LANES],
            ..Default::default()
        };
        let mut delay_steps = [0; LANES];
        let mut resolution = [0.0; LANES];
        for (i, m) in models.into_iter().enumerate() {
            v.k[i] = m.k;
            v.inv_tau[i] = 1.0 / m.tau;
            for e in m.effects() {
                match *e {
                    Effect::Delay { d } => delay_steps[i] = (d / STEP).round() as usize,
                    Effect::Saturation { v: s } => v.saturation[i] = s,
                    Effect::Coulomb { c } => v.coulomb[i] = c,
                    Effect::Stribeck { s, vs } => {
                        v.stribeck[i] = s;
                        v.inv_vs[i] = 1.0 / vs;
                    }
                    Effect::Hysteresis { c, x0 } => {
                        v.hysteresis[i] = c;
                        v.step_over_x0[i] = STEP / x0;
                    }
                    Effect::Gravity { g, p } => {
                        v.gravity[i] = g;
                        v.gravity_phase[i] = p;
                    }
                    Effect::LoadFriction { mu } => v.load_friction[i] = mu,
                    Effect::Drag { cd } => v.drag[i] = cd,
                    Effect::Offset { o } => v.offset[i] = o,
                    Effect::Cogging { m, n, p } => {
                        v.cogging[i] = m;
                        v.cogging_periods[i] = n;
                        v.cogging_phase[i] = p;
                    }
                    Effect::PositionLoop { kp } => v.position_gain[i] = kp,
                    Effect::Backlash { b } => v.half_backlash[i] = b / 2.0,
                    Effect::Elastic { f, zeta, rho } => {
                        let omega = 2.0 * std::f64::consts::PI * f;
                        v.elastic_stiffness[i] = omega * omega;
                        v.elastic_damping[i] = 2.0 * zeta * omega;
                        v.elastic_rho[i] = rho;
                    }
                    Effect::AccelLimit { a } => v.accel_limit[i] = a,
                    Effect::Quantization { r } => resolution[i] = r,
                }
            }
            // Load friction without gravity has no load to scale (validation refuses it).
            if v.gravity[i] == 0.0 {
                v.load_friction[i] = 0.0;
            }
        }
        let any = |xs: &[f64; LANES]| xs.iter().any(|&x| x != 0.0);
        let any_stribeck = any(&v.stribeck);
        let any_gravity = any(&v.gravity);
        let any_cogging = any(&v.cogging);
        let l = <Lanes as Lane>::new;
        LaneParams {
            k: l(v.k),
            inv_tau: l(v.inv_tau),
            delay_steps,
            saturation: l(v.saturation),
            coulomb: l(v.coulomb),
            stribeck: l(v.stribeck),
            inv_vs: l(v.inv_vs),
            hysteresis: l(v.hysteresis),
            step_over_x0: l(v.step_over_x0),
            gravity: l(v.gravity),
            gravity_phase: l(v.gravity_phase),
            load_friction: l(v.load_friction),
            drag: l(v.drag),
            offset: l(v.offset),
            cogging: l(v.cogging),
            cogging_periods: l(v.cogging_periods),
            cogging_phase: l(v.cogging_phase),
            position_gain: l(v.position_gain),
            half_backlash: l(v.half_backlash),
            elastic_stiffness: l(v.elastic_stiffness),
            elastic_damping: l(v.elastic_damping),
            elastic_rho: l(v.elastic_rho),
            accel_limit: l(v.accel_limit),
            resolution,
            any_delay: delay_steps.iter().any(|&d| d > 0),
            any_friction: any(&v.coulomb) || any_stribeck || any(&v.load_friction),
            any_stribeck,
            any_hysteresis: any(&v.hysteresis),
            any_drag: any(&v.drag),
            any_gravity,
            any_cogging,
            any_loads: any_gravity || any_cogging || any(&v.offset) || any(&v.position_gain),
            any_elastic: any(&v.elastic_stiffness),
            all_elastic: v.elastic_stiffness.iter().all(|&x| x > 0.0),
        }
    }
}

/// The motion of the lanes: motor velocity `w`, motor position `th`, output `q`, the
/// reference `r` the commands integrate to, the load's velocity `v` (an elastic
/// transmission's; elsewhere the motor's) and the Dahl friction state `z` (hysteresis).
#[derive(Clone, Copy, Debug)]
struct Motion<L> {
    w: L,
    th: L,
    q: L,
    r: L,
    v: L,
    z: L,
}

impl<L: Lane> Motion<L> {
    #[inline(always)]
    fn to<M: Lane>(self) -> Motion<M> {
        let c = |x: L| M::new(x.to_array());
        Motion {
            w: c(self.w),
            th: c(self.th),
            q: c(self.q),
            r: c(self.r),
            v: c(self.v),
            z: c(self.z),
        }
    }
}

/// What a step keeps besides the motion: the commands in flight and the custom terms.
#[derive(Clone, Debug)]
struct Memory {
    /// Integration steps taken, counted only when there are custom terms (their `t` is
    /// `steps·h`).
    steps: u64,
    /// Ring buffer of past commands (present when a lane has a delay): the commands of step
    /// `n` are at `n & DELAY_MASK`, so `u(t - d)` is `delay_steps` slots behind the head.
    delay_line: Option<Box<[[f64; LANES]; DELAY_SLOTS]>>,
    delay_head: usize,
    /// The engineer's terms, per lane.
    custom: [Option<Box<[PreparedTerm]>>; LANES],
    any_custom: bool,
    /// What the terms read of the other joints (`th_J, w_J, u_J`): where the lanes are the
    /// rig's joints, the lanes themselves at the start of the step; where they are models of
    /// one joint, what the caller gives ([`JointServo::set_other_joints`]).
    other_joints: OtherJointsFrom,
}

#[derive(Clone, Copy, Debug)]
enum OtherJointsFrom {
    /// Lane `i` is joint `Joint::ALL[i]` (the whole rig).
    Lanes,
    /// Held at these values (one joint simulated alone, the others measured).
    Given(OtherJoints),
}

impl Memory {
    /// The other joints as lane `i`'s terms read them now, for every lane.
    #[inline]
    fn other_joints(&self, q: [f64; LANES], w: [f64; LANES], u: &[f64; LANES]) -> OtherJoints {
        match self.other_joints {
            OtherJointsFrom::Lanes => std::array::from_fn(|k| [q[k], w[k], u[k]]),
            OtherJointsFrom::Given(given) => given,
        }
    }
}

/// Up to four servos stepped side by side, each in its own lane, by the one integrator of §3
/// ([`step_1ms`]). The lanes never mix, but for a custom term across joints where the lanes
/// are the rig's joints: lane `i` gives the same bits it would alone, and the same on every
/// machine (AVX2 where the CPU has it, portable SIMD elsewhere: tested equal).
#[derive(Clone, Debug)]
struct ServoLanes {
    params: LaneParams<Lanes>,
    motion: Motion<Lanes>,
    memory: Memory,
}

impl ServoLanes {
    /// Lane `i` runs `models[i]` from rest at `q0[i]`; the lanes in `custom_lanes` evaluate
    /// their model's custom terms (a lane whose output nobody reads need not pay for them).
    fn new(
        models: [&JointModel; LANES],
        q0: [f64; LANES],
        custom_lanes: [bool; LANES],
        other_joints: OtherJointsFrom,
    ) -> Self {
        let params = LaneParams::from_models(models);
        let custom: [Option<Box<[PreparedTerm]>>; LANES] = std::array::from_fn(|i| {
            (custom_lanes[i] && !models[i].custom_terms().is_empty()).then(|| {
                models[i]
                    .custom_terms()
                    .iter()
                    .map(CustomTerm::prepare)
                    .collect()
            })
        });
        let q0 = <Lanes as Lane>::new(q0);
        ServoLanes {
            params,
            motion: Motion {
                w: splat(0.0),
                th: q0,
                q: q0,
                r: q0,
                v: splat(0.0),
                z: splat(0.0),
            },
            memory: Memory {
                steps: 0,
                delay_line: params
                    .any_delay
                    .then(|| Box::new([[0.0; LANES]; DELAY_SLOTS])),
                delay_head: 0,
                any_custom: custom.iter().any(Option::is_some),
                custom,
                other_joints,
            },
        }
    }

    /// Stops the motors where they are and forgets commands in flight (a brake). The
    /// references move to the motors, so a position loop holds the braked pose.
    fn brake(&mut self) {
        self.motion.w = splat(0.0);
        self.motion.v = splat(0.0);
        self.motion.r = self.motion.th;
        if let Some(line) = &mut self.memory.delay_line {
            line.fill([0.0; LANES]);
        }
    }

    /// One step of §3 for every lane.
    fn step_1ms(&mut self, u: &[f64; LANES]) {
        step_1ms(&mut self.motion, &self.params, &mut self.memory, u);
    }

    /// `ms` steps with the commands held, on the best vector unit the CPU has.
    #[inline]
    fn advance(&mut self, u: &[f64; LANES], ms: usize) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2.
            unsafe { self.advance_avx2(u, ms) };
            return;
        }
        for _ in 0..ms {
            step_1ms(&mut self.motion, &self.params, &mut self.memory, u);
        }
    }

    /// The same loop in AVX registers, four lanes in one. No FMA: fused and unfused
    /// arithmetic round differently, and the twin gives the same bits everywhere.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn advance_avx2(&mut self, u: &[f64; LANES], ms: usize) {
        use fast_math::lanes::avx::Avx;
        let params = self.params.to::<Avx>();
        let mut motion = self.motion.to::<Avx>();
        for _ in 0..ms {
            step_1ms(&mut motion, &params, &mut self.memory, u);
        }
        self.motion = motion.to::<Lanes>();
    }

    /// The measured position of lane `i`: quantised to the encoder resolution, without noise.
    #[inline]
    fn measure(&self, i: usize) -> f64 {
        let r = self.params.resolution[i];
        let q = self.motion.q.to_array()[i];
        if r > 0.0 { r * (q / r).round() } else { q }
    }
}

/// One 1 ms step of semi-implicit Euler, in the order of §3, for every lane: the one
/// integrator.
#[inline(always)]
fn step_1ms<L: Lane>(m: &mut Motion<L>, p: &LaneParams<L>, memory: &mut Memory, u: &[f64; LANES]) {
    // delay: u_d = u(t - d); 0 before the first sample (the line starts full of zeros).
    let u_d = match &mut memory.delay_line {
        None => L::new(*u),
        Some(line) => {
            let head = memory.delay_head;
            line[head & DELAY_MASK] = *u;
            memory.delay_head = head.wrapping_add(1);
            L::new(std::array::from_fn(|i| {
                line[head.wrapping_sub(p.delay_steps[i]) & DELAY_MASK][i]
            }))
        }
    };
    // saturation: the servo's speed ceiling.
    let u_d = clamp_symmetric(u_d, p.saturation);
    // The reference position the command integrates to.
    m.r += splat::<L>(STEP) * u_d;
    let (w, th) = (m.w, m.th);
    let (custom_time, others) = if memory.any_custom {
        // Only the terms read the time and the other joints.
        let t = memory.steps as f64 * STEP;
        memory.steps += 1;
        let others = memory.other_joints(m.q.to_array(), w.to_array(), u);
        ([t; LANES], [others; LANES])
    } else {
        ([0.0; LANES], [NO_OTHER_JOINTS; LANES])
    };
    let h = splat::<L>(STEP);
    let mut a = acceleration(p, u_d, w, th, m.r, m.z, memory, custom_time, &others);
    // elastic: the spring and damper between motor and load, at the start of the step; with
    // backlash in the same transmission the spring acts only beyond the dead band. `force`
    // is the load's acceleration; the motor feels it `rho` times.
    let force = if p.any_elastic {
        let gap = th - m.q;
        let half = p.half_backlash;
        let stretch = gap - clamp_symmetric(gap, half);
        let engaged = half.le(gap.abs());
        let force = L::select(
            engaged,
            p.elastic_stiffness * stretch + p.elastic_damping * (w - m.v),
            splat(0.0),
        );
        a -= p.elastic_rho * force;
        force
    } else {
        splat(0.0)
    };
    m.w = w + h * a;
    m.th = th + h * m.w;
    // hysteresis: the Dahl state over the step at the new speed, integrated exactly
    // (z relaxes toward c·sgn(w) over a distance x0), so a stiff pre-sliding spring is stable
    // at any speed.
    if p.any_hysteresis {
        let target = fast_math::lanes::copysign(p.hysteresis, m.w);
        let decay = fast_math::lanes::decay(m.w.abs() * p.step_over_x0);
        m.z = target + (m.z - target) * decay;
    }
    if p.all_elastic {
        // Every load moves by its own velocity (the backlash is inside the spring).
        m.v += h * force;
        m.q += h * m.v;
        return;
    }
    // backlash: the output follows the motor with a dead band of width b.
    let half = p.half_backlash;
    let gap = m.th - m.q;
    let q = L::select(gap.lt(-half), m.th + half, m.q);
    let q = L::select(gap.gt(half), m.th - half, q);
    if p.any_elastic {
        // The elastic lanes' load moves by its own velocity; the others' as backlash says.
        let elastic = p.elastic_stiffness.gt(splat(0.0));
        let v = m.v + h * force;
        m.q = L::select(elastic, m.q + h * v, q);
        m.v = L::select(elastic, v, m.w);
    } else {
        m.q = q;
        m.v = m.w;
    }
}

/// The acceleration of §3 at a state, for every lane: the sum of the terms and its clamp.
/// `u_d` is the command after delay and saturation, `t` each lane's time for custom terms,
/// `others` what each lane's terms read of the other joints.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn acceleration<L: Lane>(
    p: &LaneParams<L>,
    u_d: L,
    w: L,
    th: L,
    r: L,
    z: L,
    memory: &Memory,
    t: [f64; LANES],
    others: &[OtherJoints; LANES],
) -> L {
    // base: first-order velocity loop.
    let mut a = (p.k * u_d - w) * p.inv_tau;
    // The friction's direction, shared by the three friction effects: tanh(w/eps).
    let sign = if p.any_friction {
        fast_math::lanes::tanh(w * splat(1.0 / FRICTION_EPS))
    } else {
        splat(0.0)
    };
    if p.any_friction {
        // coulomb: dry friction.
        a -= p.coulomb * sign;
        // stribeck: extra breakaway friction at low speed.
        if p.any_stribeck {
            let x = w * p.inv_vs;
            a -= p.stribeck * fast_math::lanes::exp(-(x * x)) * sign;
        }
    }
    // hysteresis: the Dahl friction state (zero in the lanes without it).
    if p.any_hysteresis {
        a -= z;
    }
    // drag: damping that grows with the square of the speed.
    if p.any_drag {
        a -= p.drag * w * w.abs();
    }
    if p.any_loads {
        if p.any_gravity {
            // gravity: load torque about the joint axis, offset angle p.
            let load = p.gravity * fast_math::lanes::sin(th + p.gravity_phase);
            a -= load;
            // load_friction: gear friction in proportion to the load they carry.
            a -= p.load_friction * load.abs() * sign;
        }
        // offset: constant bias.
        a += p.offset;
        // cogging: torque ripple with n periods per joint unit.
        if p.any_cogging {
            a -= p.cogging * fast_math::lanes::sin(p.cogging_periods * th + p.cogging_phase);
        }
        // position_loop: a servo that also pulls back to its reference.
        a += p.position_gain * (r - th);
    }
    // custom terms: the engineer's own, over th, w, u (after delay and saturation), r, t
    // and the other joints' th_J, w_J, u_J.
    if memory.any_custom {
        let (th, w, u_d, r) = (th.to_array(), w.to_array(), u_d.to_array(), r.to_array());
        let mut sum = a.to_array();
        for (i, terms) in memory.custom.iter().enumerate() {
            if let Some(terms) = terms {
                let vars = [th[i], w[i], u_d[i], r[i], t[i]];
                for term in terms.iter() {
                    sum[i] += term.eval(vars, &others[i]);
                }
            }
        }
        a = L::new(sum);
    }
    // accel_limit: torque saturation.
    clamp_symmetric(a, p.accel_limit)
}

/// A state of one joint's servo: motor position, motor velocity, the command as it leaves the
/// link (before the saturation; the caller applies the delay), the reference, the time, and
/// the other joints as custom terms read them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServoState {
    pub th: f64,
    pub w: f64,
    pub u: f64,
    pub r: f64,
    pub t: f64,
    pub others: OtherJoints,
}

/// The model's acceleration at each state, by the integrator's own terms (for equation-error
/// diagnostics: what the model says the servo does at a measured state). A state does not
/// hold the integrator's memory: hysteresis is taken as fully slid (`c·tanh(w/eps)`), and an
/// elastic transmission's spring, which needs the load's state, is left out.
pub fn accelerations_at(model: &JointModel, states: &[ServoState]) -> Vec<f64> {
    let lanes = ServoLanes::new(
        [model; LANES],
        [0.0; LANES],
        [true; LANES],
        OtherJointsFrom::Given(NO_OTHER_JOINTS),
    );
    let mut out = Vec::with_capacity(states.len());
    for group in states.chunks(LANES) {
        let get = |f: fn(&ServoState) -> f64| -> Lanes {
            <Lanes as Lane>::new(std::array::from_fn(|i| group.get(i).map_or(0.0, f)))
        };
        let u_d = clamp_symmetric(get(|s| s.u), lanes.params.saturation);
        let t = std::array::from_fn(|i| group.get(i).map_or(0.0, |s| s.t));
        let others = std::array::from_fn(|i| group.get(i).map_or(NO_OTHER_JOINTS, |s| s.others));
        let w = get(|s| s.w);
        let slid = if lanes.params.any_hysteresis {
            lanes.params.hysteresis * fast_math::lanes::tanh(w * splat::<Lanes>(1.0 / FRICTION_EPS))
        } else {
            splat(0.0)
        };
        let a = acceleration(
            &lanes.params,
            u_d,
            w,
            get(|s| s.th),
            get(|s| s.r),
            slid,
            &lanes.memory,
            t,
            &others,
        );
        out.extend(a.to_array().into_iter().take(group.len()));
    }
    out
}

/// One joint's servo on its own (the fits simulate joints one at a time): lane 0 of a
/// [`ServoLanes`] whose other lanes rest.
#[derive(Clone, Debug)]
pub struct JointServo {
    lanes: ServoLanes,
}

impl JointServo {
    /// At rest at position `q0` (`w = 0`, `th = q = r = q0`, no command in flight).
    pub fn new(model: &JointModel, q0: f64) -> Self {
        // The idle lanes run the base model alone with no command, so they stay at rest and
        // never switch on a term lane 0 does not need.
        let idle = JointModel::new(model.k, model.tau);
        JointServo {
            lanes: ServoLanes::new(
                [model, &idle, &idle, &idle],
                [q0, 0.0, 0.0, 0.0],
                [true, false, false, false],
                OtherJointsFrom::Given(NO_OTHER_JOINTS),
            ),
        }
    }

    /// The same, with the reference starting at `r0` (a position-commanded servo whose goal
    /// is not where it rests, §3–§4).
    pub fn with_reference(mut self, r0: f64) -> Self {
        self.lanes.motion.r = <Lanes as Lane>::new([r0, 0.0, 0.0, 0.0]);
        self
    }

    /// Stops the motor where it is and forgets commands in flight (a brake). The reference
    /// moves to the motor, so a position loop holds the braked pose.
    pub fn brake(&mut self) {
        self.lanes.brake();
    }

    /// What the joint's custom terms read of the other joints from now on (`th_J, w_J, u_J`;
    /// at rest at zero until set).
    pub fn set_other_joints(&mut self, others: OtherJoints) {
        self.lanes.memory.other_joints = OtherJointsFrom::Given(others);
    }

    /// One 1 ms step of §3.
    pub fn step_1ms(&mut self, u: f64) {
        self.lanes.step_1ms(&[u, 0.0, 0.0, 0.0]);
    }

    /// `ms` steps of §3 with the command held.
    pub fn advance(&mut self, u: f64, ms: usize) {
        self.lanes.advance(&[u, 0.0, 0.0, 0.0], ms);
    }

    /// Motor velocity.
    pub fn w(&self) -> f64 {
        self.lanes.motion.w.to_array()[0]
    }

    /// Motor position.
    pub fn th(&self) -> f64 {
        self.lanes.motion.th.to_array()[0]
    }

    /// Output position (before quantisation).
    pub fn q(&self) -> f64 {
        self.lanes.motion.q.to_array()[0]
    }

    /// Load velocity: an elastic transmission's load, elsewhere the motor's velocity.
    pub fn v(&self) -> f64 {
        self.lanes.motion.v.to_array()[0]
    }

    /// The hysteresis' friction state `z` (0 without it).
    pub fn friction_state(&self) -> f64 {
        self.lanes.motion.z.to_array()[0]
    }

    /// The reference the commands integrate to.
    pub fn r(&self) -> f64 {
        self.lanes.motion.r.to_array()[0]
    }

    /// The measured position: quantised to the encoder resolution, without noise.
    pub fn measure(&self) -> f64 {
        self.lanes.measure(0)
    }
}

/// Gaussian measurement noise per joint (standard deviations in joint units) with its seed.
/// Noise is a property of the sensor, not of the servo model, so it is not in the catalogue.
#[derive(Clone, Debug, PartialEq)]
pub struct MeasurementNoise {
    pub std: JointVector,
    pub seed: u64,
}

/// The four joints of the rig, stepped together, one lane each. This is the twin the
/// environment, the simulated device and the calibration all run.
#[derive(Clone, Debug)]
pub struct Twin {
    lanes: ServoLanes,
    noise: Option<(JointVector, NoiseSource)>,
}

impl Twin {
    pub fn new(model: &ActuatorModel, q0: JointVector) -> Self {
        Twin {
            lanes: ServoLanes::new(
                std::array::from_fn(|i| &model.joints[i]),
                q0,
                [true; LANES],
                OtherJointsFrom::Lanes,
            ),
            noise: None,
        }
    }

    /// The references start at `r0` instead of at `q0` (see [`JointServo::with_reference`]).
    pub fn with_reference(mut self, r0: JointVector) -> Self {
        self.lanes.motion.r = <Lanes as Lane>::new(r0);
        self
    }

    pub fn with_noise(mut self, noise: &MeasurementNoise) -> Self {
        self.noise = Some((noise.std, NoiseSource::new(noise.seed)));
        self
    }

    /// Applies the command `u` for `ms` integration steps.
    #[inline]
    pub fn advance(&mut self, u: &JointVector, ms: usize) {
        self.lanes.advance(u, ms);
    }

    /// True output positions (no quantisation, no noise).
    pub fn output(&self) -> JointVector {
        self.lanes.motion.q.to_array()
    }

    /// Motor velocities.
    pub fn velocity(&self) -> JointVector {
        self.lanes.motion.w.to_array()
    }

    /// Motor positions (the motor side of each transmission, before quantisation).
    pub fn motor(&self) -> JointVector {
        self.lanes.motion.th.to_array()
    }

    /// What the encoders report now: quantised, plus noise if the twin has any.
    pub fn measure(&mut self) -> JointVector {
        let mut m: JointVector = std::array::from_fn(|i| self.lanes.measure(i));
        if let Some((std, rng)) = &mut self.noise {
            for (x, s) in m.iter_mut().zip(std.iter()) {
                if *s > 0.0 {
                    *x += s * rng.gaussian();
                }
            }
        }
        m
    }

    pub fn brake(&mut self) {
        self.lanes.brake();
    }
}

/// Period of a command sequence in whole integration steps.
pub fn period_steps(period: f64) -> Result<usize, String> {
    if !(period.is_finite() && period > 0.0) || !is_whole_ms(period) || period < STEP * 0.5 {
        return Err(format!(
            "the sample period must be a positive multiple of 1 ms, got {period} s"
        ));
    }
    Ok((period / STEP).round() as usize)
}

/// Free-run simulation of one joint: `commands[i]` acts over `[t_i, t_i+1)`, and the result
/// holds the measured position at each `t_i`, *before* `commands[i]` is applied (§3).
pub fn simulate_joint(model: &JointModel, q0: f64, commands: &[f64], period: f64) -> Vec<f64> {
    simulate_joint_from(model, q0, q0, commands, period)
}

/// [`simulate_joint`] with the reference starting at `r0`.
pub fn simulate_joint_from(
    model: &JointModel,
    q0: f64,
    r0: f64,
    commands: &[f64],
    period: f64,
) -> Vec<f64> {
    simulate_joints_from(&[model], &[q0], &[r0], commands, None, period)
        .pop()
        .expect("one run")
}

/// How many joint models [`simulate_joints_from`] runs side by side at the cost of one.
pub const SIMULATION_LANES: usize = LANES;

/// [`simulate_joint_from`] for up to [`SIMULATION_LANES`] models of one joint side by side,
/// on the same commands: model `i` from `q0[i]`, `r0[i]`. Each run is the same, bit for bit,
/// as it would be alone (the fits compare parameter sets this way). `others[i]`, where given,
/// is what custom terms read of the other joints over sample `i` (held over the sample, as
/// the command is); without it they read the other joints at rest at zero.
pub fn simulate_joints_from(
    models: &[&JointModel],
    q0: &[f64],
    r0: &[f64],
    commands: &[f64],
    others: Option<&[OtherJoints]>,
    period: f64,
) -> Vec<Vec<f64>> {
    simulate_joints_sides_from(models, q0, r0, commands, others, period, false).0
}

/// [`simulate_joints_from`] with, where `with_motor` asks for it, each run's motor side too:
/// `(load, motor)`, the motor position `th` at each sample time (no encoder rounding: the
/// catalogue's quantization is the load encoder's); without it, `motor` is empty.
pub fn simulate_joints_sides_from(
    models: &[&JointModel],
    q0: &[f64],
    r0: &[f64],
    commands: &[f64],
    others: Option<&[OtherJoints]>,
    period: f64,
    with_motor: bool,
) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let n = models.len();
    assert!(
        (1..=LANES).contains(&n) && q0.len() == n && r0.len() == n,
        "1 to {LANES} models, each with its start"
    );
    assert!(
        others.is_none_or(|o| o.len() >= commands.len()),
        "the other joints over every sample"
    );
    let steps = period_steps(period).expect("valid period");
    // Unused lanes run the first model's base alone, at rest with no command.
    let idle = JointModel::new(models[0].k, models[0].tau);
    let lane_models: [&JointModel; LANES] =
        std::array::from_fn(|i| models.get(i).copied().unwrap_or(&idle));
    let start =
        |xs: &[f64]| -> [f64; LANES] { std::array::from_fn(|i| xs.get(i).copied().unwrap_or(0.0)) };
    let mut lanes = ServoLanes::new(
        lane_models,
        start(q0),
        std::array::from_fn(|i| i < n),
        OtherJointsFrom::Given(NO_OTHER_JOINTS),
    );
    lanes.motion.r = <Lanes as Lane>::new(start(r0));
    let mut out: Vec<Vec<f64>> = (0..n).map(|_| Vec::with_capacity(commands.len())).collect();
    let mut motor: Vec<Vec<f64>> = (0..if with_motor { n } else { 0 })
        .map(|_| Vec::with_capacity(commands.len()))
        .collect();
    for (k, &u) in commands.iter().enumerate() {
        for (i, run) in out.iter_mut().enumerate() {
            run.push(lanes.measure(i));
        }
        if with_motor {
            let th = lanes.motion.th.to_array();
            for (i, run) in motor.iter_mut().enumerate() {
                run.push(th[i]);
            }
        }
        if let Some(others) = others {
            lanes.memory.other_joints = OtherJointsFrom::Given(others[k]);
        }
        let u: [f64; LANES] = std::array::from_fn(|i| if i < n { u } else { 0.0 });
        lanes.advance(&u, steps);
    }
    (out, motor)
}

/// Free-run simulation of all joints; see [`simulate_joint`]. Noise is added when given.
pub fn simulate(
    model: &ActuatorModel,
    q0: JointVector,
    commands: &[JointVector],
    period: f64,
    noise: Option<&MeasurementNoise>,
) -> Vec<JointVector> {
    simulate_from(model, q0, q0, commands, period, noise)
}

/// [`simulate`] with the references starting at `r0`.
pub fn simulate_from(
    model: &ActuatorModel,
    q0: JointVector,
    r0: JointVector,
    commands: &[JointVector],
    period: f64,
    noise: Option<&MeasurementNoise>,
) -> Vec<JointVector> {
    simulate_both_sides_from(model, q0, r0, commands, period, noise).0
}

/// [`simulate_from`] with what a motor-side encoder reads too: `(load, motor)`. The motor
/// encoder has its own noise (the same standard deviations, another stream of the seed) and
/// no rounding.
pub fn simulate_both_sides_from(
    model: &ActuatorModel,
    q0: JointVector,
    r0: JointVector,
    commands: &[JointVector],
    period: f64,
    noise: Option<&MeasurementNoise>,
) -> (Vec<JointVector>, Vec<JointVector>) {
    let steps = period_steps(period).expect("valid period");
    let mut twin = Twin::new(model, q0).with_reference(r0);
    let mut motor_noise = None;
    if let Some(n) = noise {
        twin = twin.with_noise(n);
        motor_noise = Some((n.std, NoiseSource::new(n.seed ^ MOTOR_NOISE_SEED)));
    }
    let mut motor = Vec::with_capacity(commands.len());
    let load = commands
        .iter()
        .map(|u| {
            let measured = twin.measure();
            let mut th = twin.motor();
            if let Some((std, rng)) = &mut motor_noise {
                for (x, s) in th.iter_mut().zip(std.iter()) {
                    if *s > 0.0 {
                        *x += s * rng.gaussian();
                    }
                }
            }
            motor.push(th);
            twin.advance(u, steps);
            measured
        })
        .collect();
    (load, motor)
}

/// Mixed into a noise seed for the motor-side encoder's own stream.
const MOTOR_NOISE_SEED: u64 = 0x6d6f_746f_725f_656e;

#[cfg(test)]
mod tests {
    use super::*;

    fn steady_velocity(model: &JointModel, u: f64) -> f64 {
        let mut s = JointServo::new(model, 0.0);
        for _ in 0..3000 {
            s.step_1ms(u);
        }
        s.w()
    }

    #[test]
    fn base_model_is_a_first_order_lag() {
        // w(t) = k·u·(1 - (1 - h/tau)^n) for the discrete loop; after n = 40 steps with
        // tau = 40 ms that is k·u·(1 - 0.975^40).
        let m = JointModel::new(2.0, 0.040);
        let mut s = JointServo::new(&m, 0.0);
        for _ in 0..40 {
            s.step_1ms(0.5);
        }
        let expected = 2.0 * 0.5 * (1.0 - 0.975f64.powi(40));
        assert!(
            (s.w() - expected).abs() < 1e-12,
            "{} vs {}",
            s.w(),
            expected
        );
        assert!((steady_velocity(&m, 0.5) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn coulomb_dead_band() {
        // Outside the band the steady velocity is k·u - c·tau (tanh saturated); inside,
        // |k·u| < c·tau, the motor only creeps at k·u/(1 + c·tau/eps) (tanh linear), below eps.
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Coulomb { c: 2.0 });
        let c_tau = 2.0 * 0.040;
        assert!((steady_velocity(&m, 0.5) - (0.5 - c_tau)).abs() < 1e-9);
        let u = 0.02; // < c·tau = 0.08
        let creep = u / (1.0 + c_tau / FRICTION_EPS);
        let w = steady_velocity(&m, u);
        assert!(w.abs() < FRICTION_EPS && w.abs() < 0.12 * u, "w = {w}");
        assert!(
            (w - creep).abs() < 0.03 * creep,
            "w = {w}, linearised {creep}"
        );
        // Exactly, the steady state balances the loop against friction: k·u - w = c·tau·tanh(w/eps).
        assert!((u - w - c_tau * (w / FRICTION_EPS).tanh()).abs() < 1e-9);
        // Negative commands mirror.
        assert!((steady_velocity(&m, -u) + w).abs() < 1e-15);
    }

    #[test]
    fn stribeck_adds_breakaway_friction_that_fades_with_speed() {
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Stribeck { s: 1.0, vs: 0.05 });
        // Fast: exp(-(0.5/0.05)²) = e^-100, no effect; the steady velocity equals the command.
        assert!((steady_velocity(&m, 0.5) - 0.5).abs() < 1e-12);
        // At w = vs the extra friction is s·e^-1·tanh(5): steady state k·u - w = tau·that.
        let w = steady_velocity(&m, 0.2);
        let residual =
            0.2 - w - 0.040 * 1.0 * (-(w / 0.05f64).powi(2)).exp() * (w / FRICTION_EPS).tanh();
        assert!(residual.abs() < 1e-9 && w < 0.2);
    }

    #[test]
    fn gravity_pulls_towards_zero_angle() {
        // No command, starting at 0.3 rad: the initial acceleration is -g·sin(0.3).
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Gravity { g: 2.0, p: 0.0 });
        let mut s = JointServo::new(&m, 0.3);
        s.step_1ms(0.0);
        assert!((s.w() - STEP * (-2.0 * 0.3f64.sin())).abs() < 1e-15);
        assert!(s.th() < 0.3);
    }

    #[test]
    fn accel_limit_saturates_the_response() {
        // A = 5: from rest, w grows by exactly h·A per step until the loop's demand falls below.
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::AccelLimit { a: 5.0 });
        let mut s = JointServo::new(&m, 0.0);
        for n in 1..=10 {
            s.step_1ms(0.8); // demand (0.8 - w)/0.04 ≈ 20 > 5
            assert!((s.w() - n as f64 * 0.005).abs() < 1e-12);
        }
    }

    #[test]
    fn backlash_output_waits_for_the_motor_to_cross_the_band() {
        let b = 0.01;
        let m = JointModel::new(1.0, 0.020).with_effect(Effect::Backlash { b });
        let mut s = JointServo::new(&m, 0.0);
        // Forward: the output stays put for the first b/2 of motor travel, then trails by b/2.
        while s.th() < b / 2.0 - 1e-9 {
            s.step_1ms(0.2);
            if s.th() < b / 2.0 {
                assert_eq!(s.q(), 0.0);
            }
        }
        for _ in 0..200 {
            s.step_1ms(0.2);
        }
        assert!((s.th() - s.q() - b / 2.0).abs() < 1e-15);
        // Reverse: the motor decelerates past its peak, then the output holds until the motor
        // has come back from that peak by the full band b.
        while s.w() > 0.0 {
            s.step_1ms(-0.2);
        }
        // At the peak the motor led the output by exactly b/2.
        let q_hold = s.q();
        let th_peak = q_hold + b / 2.0;
        assert!(s.th() <= th_peak);
        loop {
            s.step_1ms(-0.2);
            if th_peak - s.th() < b - 1e-9 {
                assert_eq!(
                    s.q(),
                    q_hold,
                    "moved after {} of motor travel",
                    th_peak - s.th()
                );
            } else {
                break;
            }
        }
        for _ in 0..50 {
            s.step_1ms(-0.2);
        }
        assert!(s.q() < q_hold);
        assert!((s.q() - s.th() - b / 2.0).abs() < 1e-15);
    }

    #[test]
    fn delay_shifts_the_response_by_exactly_d() {
        let base = JointModel::new(1.0, 0.030);
        let delayed = base.clone().with_effect(Effect::Delay { d: 0.020 });
        let commands: Vec<f64> = (0..300).map(|i| ((i as f64) * 0.05).sin() * 0.5).collect();
        let a = simulate_joint(&base, 0.1, &commands, STEP);
        let b = simulate_joint(&delayed, 0.1, &commands, STEP);
        for i in 0..=20 {
            assert_eq!(b[i], 0.1);
        }
        for i in 0..280 {
            assert_eq!(b[i + 20], a[i], "sample {i}");
        }
    }

    #[test]
    fn quantization_rounds_to_the_resolution() {
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Quantization { r: 0.001 });
        let s = JointServo::new(&m, 0.01234);
        assert!((s.measure() - 0.012).abs() < 1e-15);
        let s = JointServo::new(&m, -0.0125);
        assert!((s.measure() + 0.013).abs() < 1e-15); // round half away from zero
    }

    #[test]
    fn a_sample_is_taken_before_its_command_acts() {
        let m = ActuatorModel::nominal();
        let out = simulate(
            &m,
            [0.0, 0.0, 0.28, 0.0],
            &[[0.5, 0.0, 0.0, 0.0]; 3],
            0.05,
            None,
        );
        assert_eq!(out[0], [0.0, 0.0, 0.28, 0.0]);
        assert!(out[1][0] > 0.0 && out[2][0] > out[1][0]);
    }

    #[test]
    fn simulation_is_deterministic_with_noise() {
        let mut m = ActuatorModel::nominal();
        m.joint_mut(Joint::Yaw)
            .set_effect(Effect::Coulomb { c: 0.3 });
        let noise = MeasurementNoise {
            std: [1e-4; 4],
            seed: 11,
        };
        let cmds: Vec<JointVector> = (0..100)
            .map(|i| [0.1 * (i as f64 * 0.3).sin(); 4])
            .collect();
        let a = simulate(&m, [0.0, 0.0, 0.28, 0.0], &cmds, 0.01, Some(&noise));
        let b = simulate(&m, [0.0, 0.0, 0.28, 0.0], &cmds, 0.01, Some(&noise));
        assert_eq!(a, b);
    }

    #[test]
    fn saturation_caps_the_commanded_speed() {
        let m = JointModel::new(1.0, 0.020).with_effect(Effect::Saturation { v: 0.3 });
        assert!((steady_velocity(&m, 0.8) - 0.3).abs() < 1e-9);
        assert!((steady_velocity(&m, -0.8) + 0.3).abs() < 1e-9);
        assert!((steady_velocity(&m, 0.2) - 0.2).abs() < 1e-9);
        // The reference integrates the clipped command.
        let mut s = JointServo::new(&m, 0.0);
        for _ in 0..1000 {
            s.step_1ms(0.8);
        }
        assert!((s.r() - 0.3).abs() < 1e-12);
    }

    #[test]
    fn drag_settles_where_the_loop_balances_the_square_of_the_speed() {
        // (k·u - w)/tau = cd·w·|w|: with k = 1, tau = 0.05, cd = 4, u = 2 that is
        // 0.2·w² + w - 2 = 0, w = (-1 + sqrt(2.6))/0.4 ≈ 1.531; drag is odd in the speed.
        let m = JointModel::new(1.0, 0.050).with_effect(Effect::Drag { cd: 4.0 });
        let expected = (-1.0 + 2.6f64.sqrt()) / 0.4;
        assert!((steady_velocity(&m, 2.0) - expected).abs() < 1e-6);
        assert!((steady_velocity(&m, -2.0) + expected).abs() < 1e-6);
        // At a tenth of the command the loss is a tenth as large in proportion:
        // 0.2·w² + w - 0.2 = 0, w ≈ 0.1926 (4 % below the command, against 23 % at u = 2).
        let slow_expected = (-1.0 + 1.16f64.sqrt()) / 0.4;
        assert!((steady_velocity(&m, 0.2) - slow_expected).abs() < 1e-6);
    }

    #[test]
    fn offset_shifts_the_steady_velocity_by_o_tau() {
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Offset { o: -2.0 });
        assert!((steady_velocity(&m, 0.5) - (0.5 - 2.0 * 0.040)).abs() < 1e-9);
    }

    #[test]
    fn load_friction_holds_a_load_that_coulomb_friction_of_the_same_size_at_rest_would_not() {
        // A hanging arm held out at 60° by nothing but friction: gravity pulls with
        // g·sin(60°) ≈ 8.7; friction in proportion to that load holds it (mu = 2), while the
        // same friction as a constant (sized for the arm hanging at 10°) lets it fall. (The
        // smooth sign lets a held load creep at about eps·atanh(1/mu).)
        let gravity = Effect::Gravity { g: 10.0, p: 0.0 };
        let start = std::f64::consts::FRAC_PI_3;
        let after_2s = |m: &JointModel| {
            let mut s = JointServo::new(m, start);
            for _ in 0..2000 {
                s.step_1ms(0.0);
            }
            s.th()
        };
        let held = JointModel::new(1.0, 0.040)
            .with_effect(gravity)
            .with_effect(Effect::LoadFriction { mu: 2.0 });
        assert!(
            (after_2s(&held) - start).abs() < 0.02,
            "{}",
            after_2s(&held)
        );
        let coulomb = JointModel::new(1.0, 0.040)
            .with_effect(gravity)
            .with_effect(Effect::Coulomb {
                c: 2.0 * 10.0 * 10f64.to_radians().sin(),
            });
        assert!(after_2s(&coulomb) < start - 0.3, "{}", after_2s(&coulomb));
        // Without gravity there is no load to scale: refused.
        let err = JointModel::new(1.0, 0.040)
            .with_effect(Effect::LoadFriction { mu: 1.0 })
            .validate()
            .unwrap_err();
        assert!(err.contains("add gravity"), "{err}");
    }

    #[test]
    fn side_by_side_runs_are_the_runs_alone_bit_for_bit() {
        // Every effect on some lane, each lane different, a custom term on one: a term one
        // lane switches on must leave the others' bits alone.
        let ripple = CustomTerm::new(
            "ripple",
            "-m * sin(12 * th)",
            vec![crate::custom_term::TermParameter::free("m", 0.2)],
        )
        .unwrap();
        let models = [
            JointModel::new(1.0, 0.040)
                .with_effect(Effect::Coulomb { c: 0.3 })
                .with_effect(Effect::Delay { d: 0.010 })
                .with_custom_term(ripple),
            JointModel::new(0.9, 0.030)
                .with_effect(Effect::Gravity { g: 2.0, p: 0.1 })
                .with_effect(Effect::LoadFriction { mu: 0.4 })
                .with_effect(Effect::Stribeck { s: 0.2, vs: 0.05 })
                .with_effect(Effect::Hysteresis { c: 0.3, x0: 0.001 }),
            JointModel::new(1.1, 0.020)
                .with_effect(Effect::Cogging {
                    m: 1.0,
                    n: 24.0,
                    p: 0.3,
                })
                .with_effect(Effect::PositionLoop { kp: 30.0 })
                .with_effect(Effect::Backlash { b: 0.002 })
                .with_effect(Effect::Elastic {
                    f: 18.0,
                    zeta: 0.1,
                    rho: 0.5,
                }),
            JointModel::new(1.0, 0.050)
                .with_effect(Effect::Saturation { v: 0.5 })
                .with_effect(Effect::AccelLimit { a: 5.0 })
                .with_effect(Effect::Offset { o: 0.1 })
                .with_effect(Effect::Quantization { r: 0.001 }),
        ];
        let commands: Vec<f64> = (0..800).map(|i| 0.8 * (i as f64 * 0.021).sin()).collect();
        let (q0, r0) = ([0.1, 0.2, 0.3, 0.4], [0.1, 0.25, 0.3, 0.4]);
        let refs: Vec<&JointModel> = models.iter().collect();
        let together = simulate_joints_from(&refs, &q0, &r0, &commands, None, 0.01);
        for i in 0..4 {
            let alone = simulate_joint_from(&models[i], q0[i], r0[i], &commands, 0.01);
            let bits = |xs: &[f64]| xs.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&together[i]), bits(&alone), "lane {i}");
        }
        // The twin's joints are the same lanes.
        let rig = ActuatorModel {
            joints: models.clone(),
        };
        let cmds: Vec<JointVector> = commands.iter().map(|&u| [u; 4]).collect();
        let twin_run = simulate_from(&rig, q0, r0, &cmds, 0.01, None);
        for (i, run) in together.iter().enumerate() {
            assert!(
                twin_run
                    .iter()
                    .zip(run)
                    .all(|(t, x)| t[i].to_bits() == x.to_bits())
            );
        }
    }

    #[test]
    fn the_acceleration_at_a_state_is_the_sum_of_the_terms() {
        let m = JointModel::new(1.2, 0.040)
            .with_effect(Effect::Coulomb { c: 0.3 })
            .with_effect(Effect::Gravity { g: 2.0, p: 0.1 })
            .with_effect(Effect::Saturation { v: 0.5 });
        let s = ServoState {
            th: 0.4,
            w: 0.2,
            u: 0.9,
            r: 0.0,
            t: 0.0,
            others: NO_OTHER_JOINTS,
        };
        let a = accelerations_at(&m, &[s, s, s, s, s])[4];
        let want =
            (1.2 * 0.5 - 0.2) / 0.040 - 0.3 * (0.2f64 / FRICTION_EPS).tanh() - 2.0 * 0.5f64.sin();
        assert!((a - want).abs() < 1e-12, "{a} vs {want}");
    }

    #[test]
    fn gravity_has_its_angle_offset() {
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Gravity { g: 2.0, p: 0.1 });
        let mut s = JointServo::new(&m, 0.3);
        s.step_1ms(0.0);
        assert!((s.w() - STEP * (-2.0 * 0.4f64.sin())).abs() < 1e-15);
    }

    #[test]
    fn cogging_is_periodic_in_the_motor_angle() {
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Cogging {
            m: 3.0,
            n: 24.0,
            p: 0.5,
        });
        let first_accel = |th0: f64| {
            let mut s = JointServo::new(&m, th0);
            s.step_1ms(0.0);
            s.w() / STEP
        };
        let th = 0.2;
        assert!((first_accel(th) + 3.0 * (24.0 * th + 0.5f64).sin()).abs() < 1e-12);
        let period = std::f64::consts::TAU / 24.0;
        assert!((first_accel(th) - first_accel(th + period)).abs() < 1e-9);
    }

    #[test]
    fn a_position_loop_pulls_back_to_the_reference() {
        // Pushed by a constant load, a pure velocity loop drifts for ever; with a position
        // loop it settles where kp·(r - th) balances the load.
        let load = Effect::Offset { o: 1.0 };
        let velocity_only = JointModel::new(1.0, 0.040).with_effect(load);
        let with_loop = velocity_only
            .clone()
            .with_effect(Effect::PositionLoop { kp: 50.0 });
        let run = |m: &JointModel| {
            let mut s = JointServo::new(m, 0.0);
            for _ in 0..5000 {
                s.step_1ms(0.0);
            }
            s.th()
        };
        assert!(run(&velocity_only) > 0.15);
        assert!((run(&with_loop) - 1.0 / 50.0).abs() < 1e-6);
        // A reference that starts away from the pose is pulled towards.
        let mut s = JointServo::new(
            &JointModel::new(1.0, 0.04).with_effect(Effect::PositionLoop { kp: 50.0 }),
            0.0,
        )
        .with_reference(0.1);
        for _ in 0..5000 {
            s.step_1ms(0.0);
        }
        assert!((s.th() - 0.1).abs() < 1e-5, "{}", s.th());
    }

    #[test]
    fn a_custom_term_equal_to_coulomb_simulates_the_same() {
        use crate::custom_term::{CustomTerm, TermParameter};
        let catalogue = JointModel::new(1.0, 0.040).with_effect(Effect::Coulomb { c: 0.35 });
        let custom = JointModel::new(1.0, 0.040).with_custom_term(
            CustomTerm::new(
                "dry",
                "-c * tanh(w / 0.01)",
                vec![TermParameter::free("c", 0.35)],
            )
            .unwrap(),
        );
        let commands: Vec<f64> = (0..400).map(|i| 0.3 * (i as f64 * 0.05).sin()).collect();
        let a = simulate_joint(&catalogue, 0.0, &commands, 0.01);
        let b = simulate_joint(&custom, 0.0, &commands, 0.01);
        // The catalogue uses the inlined tanh, the term libm's: a few ulps per step.
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-9, "{x} vs {y}");
        }
        assert!(a.iter().any(|x| x.abs() > 0.01));
    }

    #[test]
    fn a_custom_term_sees_time_and_the_reference() {
        use crate::custom_term::{CustomTerm, TermParameter};
        // a = k·(t - r) from rest with u = 0 and r = 0: w(t) ≈ k·t²/2.
        let m = JointModel::new(1.0, 1000.0).with_custom_term(
            CustomTerm::new("ramp", "k * (t - r)", vec![TermParameter::free("k", 2.0)]).unwrap(),
        );
        let mut s = JointServo::new(&m, 0.0);
        for _ in 0..1000 {
            s.step_1ms(0.0);
        }
        assert!((s.w() - 1.0).abs() < 0.01, "{}", s.w());
    }

    #[test]
    fn a_term_across_joints_reads_the_other_lane_and_a_joint_alone_reads_it_given() {
        use crate::custom_term::{CustomTerm, TermParameter};
        // Yaw is dragged by roll's motion: a = … - c·w_roll. With yaw uncommanded and roll
        // turning steadily, yaw settles at w = -c·w_roll·tau (the velocity loop's balance).
        let (c, tau) = (0.5, 0.04);
        let mut model = ActuatorModel::default();
        model.joints[Joint::Yaw.index()] = JointModel::new(1.0, tau).with_custom_term(
            CustomTerm::new(
                "drag_by_roll",
                "-c * w_roll",
                vec![TermParameter::free("c", c)],
            )
            .unwrap(),
        );
        let mut u = [0.0; LANES];
        u[Joint::Roll.index()] = 1.0;
        let mut twin = Twin::new(&model, [0.0; LANES]);
        // Every 1 ms: what the twin's roll lane is, and yaw's output.
        let mut roll_seen = Vec::new();
        let mut yaw_out = Vec::new();
        for _ in 0..1000 {
            let mut others = NO_OTHER_JOINTS;
            for (k, o) in others.iter_mut().enumerate() {
                *o = [twin.output()[k], twin.velocity()[k], u[k]];
            }
            roll_seen.push(others);
            yaw_out.push(twin.output()[Joint::Yaw.index()]);
            twin.advance(&u, 1);
        }
        let w_roll = twin.velocity()[Joint::Roll.index()];
        let w_yaw = twin.velocity()[Joint::Yaw.index()];
        assert!(w_roll > 0.9, "{w_roll}");
        assert!(
            (w_yaw + c * w_roll * tau).abs() < 1e-3,
            "{w_yaw} vs {}",
            -c * w_roll * tau
        );
        // Yaw alone, told each millisecond what roll did, runs the same bits.
        let yaw = &model.joints[Joint::Yaw.index()];
        let alone = simulate_joints_from(
            &[yaw],
            &[0.0],
            &[0.0],
            &[0.0; 1000],
            Some(&roll_seen),
            0.001,
        )
        .pop()
        .unwrap();
        let bits = |xs: &[f64]| xs.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&alone), bits(&yaw_out));
        // Without the other joints given, it reads roll at rest: yaw does not move.
        let still = simulate_joint(yaw, 0.0, &[0.0; 1000], 0.001);
        assert!(still.iter().all(|&q| q == 0.0));
    }

    #[test]
    fn validation_names_the_parameter() {
        // Every effect may sit on every joint (§3): gravity on insertion is a model.
        let m =
            JointModel::nominal(Joint::Insertion).with_effect(Effect::Gravity { g: 1.0, p: 0.0 });
        assert!(m.validate().is_ok());
        let m = JointModel::nominal(Joint::Yaw).with_effect(Effect::Saturation { v: 0.0 });
        assert!(
            m.validate()
                .unwrap_err()
                .contains("v must be a finite number > 0")
        );
        let m = JointModel::nominal(Joint::Yaw).with_effect(Effect::Delay { d: 0.0105 });
        assert!(m.validate().unwrap_err().contains("multiple of 1 ms"));
        let m = JointModel::nominal(Joint::Yaw).with_effect(Effect::Coulomb { c: -1.0 });
        assert!(m.validate().unwrap_err().contains("c must be"));
        let m = JointModel::nominal(Joint::Yaw).with_effect(Effect::Hysteresis { c: 0.3, x0: 0.0 });
        assert!(
            m.validate()
                .unwrap_err()
                .contains("x0 must be a finite number > 0")
        );
        // An elastic transmission the 1 ms step cannot resolve is refused; one just inside is not.
        let elastic = |f| {
            JointModel::nominal(Joint::Yaw).with_effect(Effect::Elastic {
                f,
                zeta: 0.1,
                rho: 3.0,
            })
        };
        let err = elastic(40.0).validate().unwrap_err();
        assert!(
            err.contains("f·√(1 + rho)") && err.contains("80.0 Hz"),
            "{err}"
        );
        assert!(elastic(37.0).validate().is_ok());
    }

    /// The deflection `th - q` of an elastic transmission: one sample per step.
    fn deflection_after_a_stop(model: &JointModel) -> (Vec<f64>, Vec<f64>) {
        let mut s = JointServo::new(model, 0.0);
        for _ in 0..300 {
            s.step_1ms(0.5);
        }
        let (mut gap, mut motor_w) = (Vec::new(), Vec::new());
        for _ in 0..1500 {
            s.step_1ms(0.0);
            gap.push(s.th() - s.q());
            motor_w.push(s.w());
        }
        (gap, motor_w)
    }

    #[test]
    fn an_elastic_transmission_rings_at_its_frequency_and_decays_by_its_damping() {
        // rho = 0: the motor feels nothing of the load, so once the servo has stopped the
        // motor (tau = 40 ms, 0.3 s is 7.5 tau) the load rings freely on its spring:
        // f·√(1 - zeta²), with a decrement of 2π·zeta/√(1 - zeta²) per period.
        let (f, zeta) = (20.0, 0.05);
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Elastic { f, zeta, rho: 0.0 });
        let (gap, _) = deflection_after_a_stop(&m);
        let free = &gap[300..];
        let crossings: Vec<f64> = free
            .windows(2)
            .enumerate()
            .filter(|(_, w)| w[0] > 0.0 && w[1] <= 0.0)
            .map(|(i, w)| i as f64 + w[0] / (w[0] - w[1]))
            .collect();
        assert!(crossings.len() >= 10, "{} crossings", crossings.len());
        let periods = crossings.len() - 1;
        let period_ms = (crossings[periods] - crossings[0]) / periods as f64;
        let damped = f * (1.0 - zeta * zeta).sqrt();
        let measured = 1000.0 / period_ms;
        assert!(
            (measured - damped).abs() < 0.01 * damped,
            "rings at {measured} Hz, expected {damped}"
        );
        // The decrement from the peaks between crossings.
        let peak = |k: usize| {
            let (a, b) = (crossings[k] as usize, crossings[k + 1] as usize);
            free[a..b].iter().fold(0.0f64, |m, x| m.max(x.abs()))
        };
        let decrement = (peak(0) / peak(periods - 1)).ln() / (periods - 1) as f64;
        let expected = 2.0 * std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt();
        assert!(
            (decrement - expected).abs() < 0.05 * expected,
            "decrement {decrement}, expected {expected}"
        );
        // Without the motor's reaction its motion is the rigid model's, bit for bit.
        let rigid = JointModel::new(1.0, 0.040);
        let (rigid_gap, rigid_w) = deflection_after_a_stop(&rigid);
        let (_, elastic_w) = deflection_after_a_stop(&m);
        assert!(rigid_gap.iter().all(|&g| g == 0.0));
        assert!(
            rigid_w
                .iter()
                .zip(&elastic_w)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
    }

    #[test]
    fn an_elastic_load_pulls_back_on_the_motor_in_proportion_to_rho() {
        let elastic = |rho| {
            JointModel::new(1.0, 0.040).with_effect(Effect::Elastic {
                f: 15.0,
                zeta: 0.05,
                rho,
            })
        };
        let (_, rigid_w) = deflection_after_a_stop(&JointModel::new(1.0, 0.040));
        let swing = |rho| {
            let (_, w) = deflection_after_a_stop(&elastic(rho));
            w.iter()
                .zip(&rigid_w)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
        };
        let (light, heavy) = (swing(0.5), swing(2.0));
        assert!(light > 1e-3, "the motor never felt the load: {light}");
        assert!(
            heavy > 1.5 * light,
            "rho 2 moved the motor {heavy}, rho 0.5 {light}"
        );
    }

    #[test]
    fn backlash_in_an_elastic_transmission_leaves_the_load_until_the_band_is_crossed() {
        let b = 0.004;
        let m = JointModel::new(1.0, 0.040)
            .with_effect(Effect::Backlash { b })
            .with_effect(Effect::Elastic {
                f: 30.0,
                zeta: 0.3,
                rho: 0.2,
            });
        let mut s = JointServo::new(&m, 0.0);
        while s.th() < b / 2.0 {
            assert_eq!(
                s.q(),
                0.0,
                "the load moved inside the band at th = {}",
                s.th()
            );
            s.step_1ms(0.1);
        }
        for _ in 0..2000 {
            s.step_1ms(0.1);
        }
        // Sliding steadily, the damped spring has settled at the edge of the band.
        assert!(
            (s.th() - s.q() - b / 2.0).abs() < 1e-6,
            "gap {}",
            s.th() - s.q()
        );
        assert!((s.v() - s.w()).abs() < 1e-6);
    }

    #[test]
    fn an_undamped_transmission_at_the_highest_resonance_stays_bounded() {
        let rho = 1.0;
        let m = JointModel::new(1.0, 0.020).with_effect(Effect::Elastic {
            f: MAX_ELASTIC_RESONANCE / (1.0f64 + rho).sqrt(),
            zeta: 0.0,
            rho,
        });
        assert!(m.validate().is_ok());
        let mut s = JointServo::new(&m, 0.0);
        let mut worst = 0.0f64;
        for i in 0..20_000 {
            s.step_1ms(if (i / 250) % 2 == 0 { 0.8 } else { -0.8 });
            worst = worst.max((s.th() - s.q()).abs());
        }
        assert!(
            worst.is_finite() && worst < 0.01,
            "deflection reached {worst}"
        );
    }

    #[test]
    fn hysteresis_slides_like_coulomb_and_builds_up_over_x0_after_a_reversal() {
        let (c, x0) = (2.0, 0.002);
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Hysteresis { c, x0 });
        // Sliding: the state has reached c, and the steady velocity is Coulomb's, k·u - c·tau.
        assert!((steady_velocity(&m, 0.5) - (0.5 - c * 0.040)).abs() < 1e-9);
        let mut s = JointServo::new(&m, 0.0);
        for _ in 0..1000 {
            s.step_1ms(0.5);
        }
        assert!((s.friction_state() - c).abs() < 1e-12);
        // Reverse: once the motor turns back, the state relaxes toward -c as exp(-Δ/x0) of the
        // distance Δ travelled since the turn (exact: each step's decay is its own distance).
        while s.w() > 0.0 {
            s.step_1ms(-0.5);
        }
        let (th_turn, z_turn) = (s.th(), s.friction_state());
        let mut checked = 0;
        while s.w() < 0.0 && th_turn - s.th() < 5.0 * x0 {
            let travelled = th_turn - s.th();
            let expected = -c + (z_turn + c) * (-travelled / x0).exp();
            assert!(
                (s.friction_state() - expected).abs() < 1e-9,
                "after {travelled}: z {} vs {expected}",
                s.friction_state()
            );
            checked += 1;
            s.step_1ms(-0.5);
        }
        assert!(checked > 5, "only {checked} steps within 5 x0");
        // Sliding again, the other way: the state has reached -c.
        for _ in 0..1000 {
            s.step_1ms(-0.5);
        }
        assert!((s.friction_state() + c).abs() < 1e-12);
    }

    #[test]
    fn the_new_effects_give_the_same_bits_portable_and_vectorised() {
        let models = [
            JointModel::new(1.0, 0.040).with_effect(Effect::Hysteresis { c: 0.5, x0: 0.001 }),
            JointModel::new(1.0, 0.030).with_effect(Effect::Elastic {
                f: 12.0,
                zeta: 0.08,
                rho: 0.7,
            }),
            JointModel::new(0.9, 0.020)
                .with_effect(Effect::Backlash { b: 0.002 })
                .with_effect(Effect::Elastic {
                    f: 25.0,
                    zeta: 0.2,
                    rho: 0.3,
                })
                .with_effect(Effect::Hysteresis { c: 0.2, x0: 0.0005 }),
            JointModel::new(1.0, 0.040),
        ];
        let u: Vec<[f64; LANES]> = (0..3000)
            .map(|i| std::array::from_fn(|j| 0.7 * ((i as f64) * 0.013 + j as f64).sin()))
            .collect();
        let refs = std::array::from_fn(|i| &models[i]);
        let new = || ServoLanes::new(refs, [0.0; 4], [true; 4], OtherJointsFrom::Lanes);
        let (mut portable, mut best) = (new(), new());
        for ui in &u {
            portable.step_1ms(ui);
            best.advance(ui, 1);
        }
        let bits = |l: &ServoLanes| {
            let m = l.motion;
            [m.w, m.th, m.q, m.v, m.z].map(|x| x.to_array().map(f64::to_bits))
        };
        assert_eq!(bits(&portable), bits(&best));
        assert!(portable.motion.z.to_array()[0] != 0.0 && portable.motion.v.to_array()[1] != 0.0);
    }
}
