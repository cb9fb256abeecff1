//! The actuator model of §3: one velocity servo per joint, as seen from the host.
//!
//! A command `u` (desired joint velocity, constant over each sample period) goes in, a
//! measured joint position comes out. The base model is a first-order velocity loop with gain
//! `k` and time constant `tau`; on top of it sits a catalogue of named effects, each with
//! named parameters ([`EffectKind`]), and the engineer's own terms ([`CustomTerm`]). To add
//! an effect: add a variant to [`Effect`] and [`EffectKind`], give it its parameter names and
//! domains, and add its term in [`ServoParams`] and [`JointServo::step_1ms`]; files,
//! calibration and the CLI pick it up from the catalogue.

use crate::custom_term::{CustomTerm, PreparedTerm};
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
    Gravity,
    Offset,
    Cogging,
    PositionLoop,
    Backlash,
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
    pub const ALL: [EffectKind; 11] = [
        EffectKind::Delay,
        EffectKind::Saturation,
        EffectKind::Coulomb,
        EffectKind::Stribeck,
        EffectKind::Gravity,
        EffectKind::Offset,
        EffectKind::Cogging,
        EffectKind::PositionLoop,
        EffectKind::Backlash,
        EffectKind::AccelLimit,
        EffectKind::Quantization,
    ];

    pub fn name(self) -> &'static str {
        match self {
            EffectKind::Delay => "delay",
            EffectKind::Saturation => "saturation",
            EffectKind::Coulomb => "coulomb",
            EffectKind::Stribeck => "stribeck",
            EffectKind::Gravity => "gravity",
            EffectKind::Offset => "offset",
            EffectKind::Cogging => "cogging",
            EffectKind::PositionLoop => "position_loop",
            EffectKind::Backlash => "backlash",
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
            EffectKind::Gravity => &["g", "p"],
            EffectKind::Offset => &["o"],
            EffectKind::Cogging => &["m", "n", "p"],
            EffectKind::PositionLoop => &["kp"],
            EffectKind::Backlash => &["b"],
            EffectKind::AccelLimit => &["a"],
            EffectKind::Quantization => &["r"],
        }
    }

    /// The domain of each parameter, in [`EffectKind::parameter_names`] order.
    pub fn parameter_domains(self) -> &'static [Domain] {
        use Domain::*;
        match self {
            EffectKind::Saturation | EffectKind::AccelLimit => &[Positive],
            EffectKind::Stribeck => &[NonNegative, Positive],
            EffectKind::Gravity => &[NonNegative, Any],
            EffectKind::Offset => &[Any],
            EffectKind::Cogging => &[NonNegative, Positive, Any],
            EffectKind::Delay
            | EffectKind::Coulomb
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
            EffectKind::Gravity => "load torque proportional to sin(angle + p)",
            EffectKind::Offset => "constant bias: drive offset or constant load",
            EffectKind::Cogging => "position-periodic torque ripple",
            EffectKind::PositionLoop => {
                "stiffness toward the integrated command (a position servo)"
            }
            EffectKind::Backlash => "transmission dead band between motor and output",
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
            EffectKind::Gravity => Effect::Gravity { g: p[0], p: p[1] },
            EffectKind::Offset => Effect::Offset { o: p[0] },
            EffectKind::Cogging => Effect::Cogging {
                m: p[0],
                n: p[1],
                p: p[2],
            },
            EffectKind::PositionLoop => Effect::PositionLoop { kp: p[0] },
            EffectKind::Backlash => Effect::Backlash { b: p[0] },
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
    /// `- g·sin(th + p)`.
    Gravity { g: f64, p: f64 },
    /// `+ o`.
    Offset { o: f64 },
    /// `- m·sin(n·th + p)`.
    Cogging { m: f64, n: f64, p: f64 },
    /// `+ kp·(r - th)`.
    PositionLoop { kp: f64 },
    /// Output follows the motor with a dead band of width `b`.
    Backlash { b: f64 },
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
            Effect::Gravity { .. } => EffectKind::Gravity,
            Effect::Offset { .. } => EffectKind::Offset,
            Effect::Cogging { .. } => EffectKind::Cogging,
            Effect::PositionLoop { .. } => EffectKind::PositionLoop,
            Effect::Backlash { .. } => EffectKind::Backlash,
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
            Effect::Gravity { g, p } => vec![g, p],
            Effect::Offset { o } => vec![o],
            Effect::Cogging { m, n, p } => vec![m, n, p],
            Effect::PositionLoop { kp } => vec![kp],
            Effect::Backlash { b } => vec![b],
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
            _ => Ok(()),
        }
    }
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

/// A joint model flattened for the inner loop: absent effects become neutral values.
#[derive(Clone, Copy, Debug)]
struct ServoParams {
    k: f64,
    inv_tau: f64,
    delay_steps: usize,
    saturation: f64,
    /// Either friction effect is present: one test instead of two on the hot path.
    friction: bool,
    coulomb: f64,
    stribeck: f64,
    inv_vs: f64,
    gravity: f64,
    gravity_phase: f64,
    offset: f64,
    cogging: f64,
    cogging_periods: f64,
    cogging_phase: f64,
    position_gain: f64,
    /// Any of gravity, offset, cogging or the position loop is present (one test for the
    /// four on the hot path; the nominal twin skips them all).
    loads: bool,
    half_backlash: f64,
    accel_limit: f64,
    resolution: f64,
}

impl ServoParams {
    fn from_model(m: &JointModel) -> Self {
        let mut p = ServoParams {
            k: m.k,
            inv_tau: 1.0 / m.tau,
            delay_steps: 0,
            saturation: f64::INFINITY,
            friction: false,
            coulomb: 0.0,
            stribeck: 0.0,
            inv_vs: 0.0,
            gravity: 0.0,
            gravity_phase: 0.0,
            offset: 0.0,
            cogging: 0.0,
            cogging_periods: 0.0,
            cogging_phase: 0.0,
            position_gain: 0.0,
            loads: false,
            half_backlash: 0.0,
            accel_limit: f64::INFINITY,
            resolution: 0.0,
        };
        for e in m.effects() {
            match *e {
                Effect::Delay { d } => p.delay_steps = (d / STEP).round() as usize,
                Effect::Saturation { v } => p.saturation = v,
                Effect::Coulomb { c } => p.coulomb = c,
                Effect::Stribeck { s, vs } => {
                    p.stribeck = s;
                    p.inv_vs = 1.0 / vs;
                }
                Effect::Gravity { g, p: phase } => {
                    p.gravity = g;
                    p.gravity_phase = phase;
                }
                Effect::Offset { o } => p.offset = o,
                Effect::Cogging { m, n, p: phase } => {
                    p.cogging = m;
                    p.cogging_periods = n;
                    p.cogging_phase = phase;
                }
                Effect::PositionLoop { kp } => p.position_gain = kp,
                Effect::Backlash { b } => p.half_backlash = b / 2.0,
                Effect::AccelLimit { a } => p.accel_limit = a,
                Effect::Quantization { r } => p.resolution = r,
            }
        }
        p.friction = p.coulomb != 0.0 || p.stribeck != 0.0;
        p.loads = p.gravity != 0.0 || p.offset != 0.0 || p.cogging != 0.0 || p.position_gain != 0.0;
        p
    }
}

/// The state of one joint's servo: motor velocity `w`, motor position `th`, output `q`, the
/// reference `r` the commands integrate to, and the commands still in flight on the delayed
/// link.
#[derive(Clone, Debug)]
pub struct JointServo {
    params: ServoParams,
    pub w: f64,
    pub th: f64,
    pub q: f64,
    pub r: f64,
    /// Integration steps taken, counted only when there are custom terms (their `t` is
    /// `steps·h`).
    steps: u64,
    /// Ring buffer of past commands (present when there is a delay): the command of step `n`
    /// is at `n & DELAY_MASK`, so `u(t - d)` is `delay_steps` slots behind the head.
    delay_line: Option<Box<[f64; DELAY_SLOTS]>>,
    delay_head: usize,
    custom: Option<Box<[PreparedTerm]>>,
}

impl JointServo {
    /// At rest at position `q0` (`w = 0`, `th = q = r = q0`, no command in flight).
    pub fn new(model: &JointModel, q0: f64) -> Self {
        let params = ServoParams::from_model(model);
        let custom = (!model.custom_terms().is_empty()).then(|| {
            model
                .custom_terms()
                .iter()
                .map(CustomTerm::prepare)
                .collect()
        });
        JointServo {
            params,
            w: 0.0,
            th: q0,
            q: q0,
            r: q0,
            steps: 0,
            delay_line: (params.delay_steps > 0).then(|| Box::new([0.0; DELAY_SLOTS])),
            delay_head: 0,
            custom,
        }
    }

    /// The same, with the reference starting at `r0` (a position-commanded servo whose goal
    /// is not where it rests, §3–§4).
    pub fn with_reference(mut self, r0: f64) -> Self {
        self.r = r0;
        self
    }

    /// Stops the motor where it is and forgets commands in flight (a brake). The reference
    /// moves to the motor, so a position loop holds the braked pose.
    pub fn brake(&mut self) {
        self.w = 0.0;
        self.r = self.th;
        if let Some(line) = &mut self.delay_line {
            line.fill(0.0);
        }
    }

    /// One 1 ms step of semi-implicit Euler, in the order of §3.
    #[inline(always)]
    pub fn step_1ms(&mut self, u: f64) {
        let p = &self.params;
        // delay: u_d = u(t - d); 0 before the first sample (the line starts full of zeros).
        let u_d = match &mut self.delay_line {
            None => u,
            Some(line) => {
                let head = self.delay_head;
                line[head & DELAY_MASK] = u;
                self.delay_head = head.wrapping_add(1);
                line[head.wrapping_sub(p.delay_steps) & DELAY_MASK]
            }
        };
        // saturation: the servo's speed ceiling (written out: `f64::clamp` checks its bounds).
        let u_d = if u_d > p.saturation {
            p.saturation
        } else if u_d < -p.saturation {
            -p.saturation
        } else {
            u_d
        };
        // The reference position the command integrates to.
        self.r += STEP * u_d;
        let w = self.w;
        // base: first-order velocity loop.
        let mut a = (p.k * u_d - w) * p.inv_tau;
        if p.friction {
            let sign = smooth_sign(w);
            // coulomb: dry friction.
            a -= p.coulomb * sign;
            // stribeck: extra breakaway friction at low speed.
            if p.stribeck != 0.0 {
                let x2 = (w * p.inv_vs) * (w * p.inv_vs);
                // Skipping the term is bit-identical when it is below half an ulp of `a`:
                // x² > 51.3 gives exp(-x²) < 2^-74, and |a| ≥ s·2^-20 makes s·2^-74 < |a|·2^-54.
                if !(x2 > 51.3 && a.abs() >= p.stribeck * (1.0 / 1_048_576.0)) {
                    a -= p.stribeck * fast_math::exp(-x2) * sign;
                }
            }
        }
        if p.loads {
            // gravity: load torque about the joint axis, offset angle p.
            if p.gravity != 0.0 {
                a -= p.gravity * fast_math::sin(self.th + p.gravity_phase);
            }
            // offset: constant bias.
            a += p.offset;
            // cogging: torque ripple with n periods per joint unit.
            if p.cogging != 0.0 {
                a -= p.cogging * fast_math::sin(p.cogging_periods * self.th + p.cogging_phase);
            }
            // position_loop: a servo that also pulls back to its reference.
            a += p.position_gain * (self.r - self.th);
        }
        // custom terms: the engineer's own, over th, w, u (after delay and saturation), r, t.
        if let Some(terms) = &self.custom {
            let vars = [self.th, w, u_d, self.r, self.steps as f64 * STEP];
            for term in terms.iter() {
                a += term.eval(vars);
            }
            // Only the terms read the time.
            self.steps += 1;
        }
        // accel_limit: torque saturation.
        let a = if a > p.accel_limit { p.accel_limit } else { a };
        let a = if a < -p.accel_limit {
            -p.accel_limit
        } else {
            a
        };
        self.w = w + STEP * a;
        self.th += STEP * self.w;
        // backlash: the output follows the motor with a dead band of width b.
        let gap = self.th - self.q;
        if gap > p.half_backlash {
            self.q = self.th - p.half_backlash;
        } else if gap < -p.half_backlash {
            self.q = self.th + p.half_backlash;
        }
    }

    /// The measured position: quantised to the encoder resolution, without noise.
    #[inline]
    pub fn measure(&self) -> f64 {
        let r = self.params.resolution;
        if r > 0.0 {
            r * (self.q / r).round()
        } else {
            self.q
        }
    }
}

/// `tanh(w/eps)`. Beyond |x| = 20 tanh is ±1 to the last bit.
#[inline]
fn smooth_sign(w: f64) -> f64 {
    fast_math::tanh(w * (1.0 / FRICTION_EPS))
}

/// Gaussian measurement noise per joint (standard deviations in joint units) with its seed.
/// Noise is a property of the sensor, not of the servo model, so it is not in the catalogue.
#[derive(Clone, Debug, PartialEq)]
pub struct MeasurementNoise {
    pub std: JointVector,
    pub seed: u64,
}

/// The four joints of the rig, stepped together. This is the twin the environment, the
/// simulated device and the calibration all run.
#[derive(Clone, Debug)]
pub struct Twin {
    pub servos: [JointServo; N_JOINTS],
    noise: Option<(JointVector, NoiseSource)>,
}

impl Twin {
    pub fn new(model: &ActuatorModel, q0: JointVector) -> Self {
        let servos = std::array::from_fn(|i| JointServo::new(&model.joints[i], q0[i]));
        Twin {
            servos,
            noise: None,
        }
    }

    /// The references start at `r0` instead of at `q0` (see [`JointServo::with_reference`]).
    pub fn with_reference(mut self, r0: JointVector) -> Self {
        for (servo, r) in self.servos.iter_mut().zip(r0) {
            servo.r = r;
        }
        self
    }

    pub fn with_noise(mut self, noise: &MeasurementNoise) -> Self {
        self.noise = Some((noise.std, NoiseSource::new(noise.seed)));
        self
    }

    /// Applies the command `u` for `ms` integration steps.
    #[inline]
    pub fn advance(&mut self, u: &JointVector, ms: usize) {
        // Joints are independent; stepping them side by side (time outer, joint inner) gives
        // the CPU four independent dependency chains to overlap, about twice as fast as
        // finishing one joint before the next.
        let [s0, s1, s2, s3] = &mut self.servos;
        for _ in 0..ms {
            s0.step_1ms(u[0]);
            s1.step_1ms(u[1]);
            s2.step_1ms(u[2]);
            s3.step_1ms(u[3]);
        }
    }

    /// True output positions (no quantisation, no noise).
    pub fn output(&self) -> JointVector {
        std::array::from_fn(|i| self.servos[i].q)
    }

    /// Motor velocities.
    pub fn velocity(&self) -> JointVector {
        std::array::from_fn(|i| self.servos[i].w)
    }

    /// What the encoders report now: quantised, plus noise if the twin has any.
    pub fn measure(&mut self) -> JointVector {
        let mut m: JointVector = std::array::from_fn(|i| self.servos[i].measure());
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
        self.servos.iter_mut().for_each(JointServo::brake);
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
    let steps = period_steps(period).expect("valid period");
    let mut servo = JointServo::new(model, q0).with_reference(r0);
    commands
        .iter()
        .map(|&u| {
            let measured = servo.measure();
            for _ in 0..steps {
                servo.step_1ms(u);
            }
            measured
        })
        .collect()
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
    let steps = period_steps(period).expect("valid period");
    let mut twin = Twin::new(model, q0).with_reference(r0);
    if let Some(n) = noise {
        twin = twin.with_noise(n);
    }
    commands
        .iter()
        .map(|u| {
            let measured = twin.measure();
            twin.advance(u, steps);
            measured
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steady_velocity(model: &JointModel, u: f64) -> f64 {
        let mut s = JointServo::new(model, 0.0);
        for _ in 0..3000 {
            s.step_1ms(u);
        }
        s.w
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
        assert!((s.w - expected).abs() < 1e-12, "{} vs {}", s.w, expected);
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
        assert!((s.w - STEP * (-2.0 * 0.3f64.sin())).abs() < 1e-15);
        assert!(s.th < 0.3);
    }

    #[test]
    fn accel_limit_saturates_the_response() {
        // A = 5: from rest, w grows by exactly h·A per step until the loop's demand falls below.
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::AccelLimit { a: 5.0 });
        let mut s = JointServo::new(&m, 0.0);
        for n in 1..=10 {
            s.step_1ms(0.8); // demand (0.8 - w)/0.04 ≈ 20 > 5
            assert!((s.w - n as f64 * 0.005).abs() < 1e-12);
        }
    }

    #[test]
    fn backlash_output_waits_for_the_motor_to_cross_the_band() {
        let b = 0.01;
        let m = JointModel::new(1.0, 0.020).with_effect(Effect::Backlash { b });
        let mut s = JointServo::new(&m, 0.0);
        // Forward: the output stays put for the first b/2 of motor travel, then trails by b/2.
        while s.th < b / 2.0 - 1e-9 {
            s.step_1ms(0.2);
            if s.th < b / 2.0 {
                assert_eq!(s.q, 0.0);
            }
        }
        for _ in 0..200 {
            s.step_1ms(0.2);
        }
        assert!((s.th - s.q - b / 2.0).abs() < 1e-15);
        // Reverse: the motor decelerates past its peak, then the output holds until the motor
        // has come back from that peak by the full band b.
        while s.w > 0.0 {
            s.step_1ms(-0.2);
        }
        // At the peak the motor led the output by exactly b/2.
        let q_hold = s.q;
        let th_peak = q_hold + b / 2.0;
        assert!(s.th <= th_peak);
        loop {
            s.step_1ms(-0.2);
            if th_peak - s.th < b - 1e-9 {
                assert_eq!(
                    s.q,
                    q_hold,
                    "moved after {} of motor travel",
                    th_peak - s.th
                );
            } else {
                break;
            }
        }
        for _ in 0..50 {
            s.step_1ms(-0.2);
        }
        assert!(s.q < q_hold);
        assert!((s.q - s.th - b / 2.0).abs() < 1e-15);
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
        assert!((s.r - 0.3).abs() < 1e-12);
    }

    #[test]
    fn offset_shifts_the_steady_velocity_by_o_tau() {
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Offset { o: -2.0 });
        assert!((steady_velocity(&m, 0.5) - (0.5 - 2.0 * 0.040)).abs() < 1e-9);
    }

    #[test]
    fn gravity_has_its_angle_offset() {
        let m = JointModel::new(1.0, 0.040).with_effect(Effect::Gravity { g: 2.0, p: 0.1 });
        let mut s = JointServo::new(&m, 0.3);
        s.step_1ms(0.0);
        assert!((s.w - STEP * (-2.0 * 0.4f64.sin())).abs() < 1e-15);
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
            s.w / STEP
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
            s.th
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
        assert!((s.th - 0.1).abs() < 1e-5, "{}", s.th);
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
        assert!((s.w - 1.0).abs() < 0.01, "{}", s.w);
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
    }
}
