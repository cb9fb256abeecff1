//! The benchmark of the workbench's lesson: random truths recorded through the twin with
//! noise, run through [`workbench_loop`], and the lesson compared with the truth.
//!
//! The generator draws broadly, not the cases the detector was written for: no effect, one
//! catalogue effect or two on one joint or on two joints, parameters across their domains
//! (log-uniform, so weak ones near the noise floor come up too), excitations of three
//! richnesses with random amplitudes, frequencies and lengths, sampling periods and noise
//! levels, and truths outside the catalogue (a dry friction varying with the angle at low and
//! at high order, a dry friction drifting with time, a force from another joint's angle or
//! velocity). A case's recording holds the joints of
//! its truth and one joint more that hides nothing (so a lesson must also leave that one
//! alone).
//!
//! What counts as the right lesson (see [`Outcome::right`]):
//! - a catalogue truth: the loop ends with the truth's effects on the truth's joints (an effect
//!   or its [`simpler_form`] counts, said as *equivalent*), nothing on the other joint, and
//!   every truth joint within [`EXPLAINED_FLOOR_FACTOR`] noise floors; a hidden effect the
//!   recording does not show may be left out (the truth without it stays within those floors,
//!   or the lesson's own model, refitted with hidden effects only, already is: too weak,
//!   masked by another, or absorbed by the rest), nothing else may be added;
//! - no effect: nothing added;
//! - a truth outside the catalogue: the joint's verdict is *unexplained*, or its error ends
//!   within the floors.
//!
//! The noise floor of a joint is what the truth itself leaves on the validation part (its
//! free run against the noisy recording), not an estimate: a *false explained* is a verdict
//! *explained* on a joint whose error is above twice that.

use std::panic::{AssertUnwindSafe, catch_unwind};

use twin::actuator::{ActuatorModel, Effect, EffectKind, FRICTION_EPS, MeasurementNoise};
use twin::board::HOME;
use twin::custom_term::{CustomTerm, TermParameter};
use twin::joints::{Joint, JointVector, N_JOINTS};
use twin::measurement::Measurement;

use crate::compare::{Data, Split, compare_data};
use crate::diagnose::{LoopEvent, diagnose_data, workbench_loop};
use crate::excitation::WAVES;
use crate::reexamine::simpler_form;
use crate::verdict::{EXPLAINED_FLOOR_FACTOR, VerdictState};

/// The most effects the loop may add per case (a pair, and room for a swap and a mistake).
pub const RECOVERY_MAX_ADDITIONS: usize = 4;

/// A small deterministic generator (SplitMix64): every case is reproducible from its seed.
#[derive(Clone, Debug)]
pub struct Draw(u64);

impl Draw {
    pub fn new(seed: u64) -> Self {
        Draw(seed)
    }
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Log-uniform over [lo, hi]: every order of magnitude as likely.
    pub fn log(&mut self, lo: f64, hi: f64) -> f64 {
        (lo.ln() + (hi.ln() - lo.ln()) * self.unit()).exp()
    }
    pub fn sign(&mut self) -> f64 {
        if self.unit() < 0.5 { -1.0 } else { 1.0 }
    }
    pub fn pick<T: Copy>(&mut self, xs: &[T]) -> T {
        xs[(self.next() % xs.len() as u64) as usize]
    }
}

/// The kind of truth a case hides.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum TruthClass {
    Nothing,
    OneEffect,
    TwoOnOneJoint,
    TwoJoints,
    Outside,
}

impl TruthClass {
    pub const ALL: [TruthClass; 5] = [
        TruthClass::Nothing,
        TruthClass::OneEffect,
        TruthClass::TwoOnOneJoint,
        TruthClass::TwoJoints,
        TruthClass::Outside,
    ];
    pub fn name(self) -> &'static str {
        match self {
            TruthClass::Nothing => "no effect",
            TruthClass::OneEffect => "one effect",
            TruthClass::TwoOnOneJoint => "two on one joint",
            TruthClass::TwoJoints => "effects on two joints",
            TruthClass::Outside => "outside the catalogue",
        }
    }
}

/// A truth the catalogue cannot write, as a custom term of the truth model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutsideTruth {
    /// Dry friction whose strength varies along the travel, less than one period over it.
    AngleFrictionLow,
    /// Dry friction varying with the angle at many periods over the travel, zero on average.
    AngleFrictionHigh,
    /// Dry friction that grows or fades over the recording (heating, wear-in).
    TimeDrift,
    /// A force from another joint's motion (its velocity: a cable dragged along; or its
    /// angle: a spring or a mass the joints share), a term across joints.
    Coupling,
}

impl OutsideTruth {
    pub fn name(self) -> &'static str {
        match self {
            OutsideTruth::AngleFrictionLow => "friction(angle), low order",
            OutsideTruth::AngleFrictionHigh => "friction(angle), high order",
            OutsideTruth::TimeDrift => "friction drifting in time",
            OutsideTruth::Coupling => "a force from another joint's motion",
        }
    }
}

/// How rich a case's excitation is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Richness {
    /// Two sines per joint and the square wave (the standard excitation's shape).
    Rich,
    /// One sine and the square wave.
    Plain,
    /// Two sines, no steps.
    Smooth,
}

/// One drawn case: the truth, and the recording made through it.
#[derive(Clone, Debug)]
pub struct Case {
    pub seed: u64,
    pub class: TruthClass,
    pub truth: ActuatorModel,
    /// The catalogue effects hidden, with their joints.
    pub hidden: Vec<(Effect, Joint)>,
    pub outside: Option<(OutsideTruth, Joint)>,
    /// The joints the recording holds.
    pub joints: Vec<Joint>,
    pub measurement: Measurement,
    /// One line: what is hidden, and how it was recorded.
    pub description: String,
}

/// The joints' position amplitude, the scale effects are drawn at (an acceleration in
/// rad/s² on pitch is one of the same size relative to the motion on each joint).
fn motion_scale(joint: Joint) -> f64 {
    let waves = WAVES[joint.index()];
    (waves[0].0 + waves[1].0) / (WAVES[0][0].0 + WAVES[0][1].0)
}

/// The joints the case may hide a force on: insertion moves millimetres, where the
/// acceleration effects' domains below mean little, so it takes only the drive effects.
const ROTARY: [Joint; 3] = [Joint::Pitch, Joint::Yaw, Joint::Roll];

fn excitation(draw: &mut Draw, seconds: f64, period: f64, richness: Richness) -> Vec<JointVector> {
    let amplitude: [f64; N_JOINTS] = std::array::from_fn(|_| draw.range(0.5, 1.5));
    let frequency: [[f64; 2]; N_JOINTS] =
        std::array::from_fn(|_| [draw.range(0.6, 1.6), draw.range(0.6, 1.6)]);
    let square_rate = draw.range(0.4, 1.2);
    const SQUARE: JointVector = [0.05, 0.05, 0.004, 0.2];
    let n = (seconds / period).round() as usize;
    (0..n)
        .map(|i| {
            let t = i as f64 * period;
            let square = if (t * square_rate).fract() < 0.5 {
                1.0
            } else {
                -1.0
            };
            std::array::from_fn(|j| {
                let sines = match richness {
                    Richness::Plain => 1,
                    Richness::Rich | Richness::Smooth => 2,
                };
                let waves: f64 = WAVES[j][..sines]
                    .iter()
                    .zip(frequency[j])
                    .map(|(&(a, w), f)| {
                        let w = w * f;
                        amplitude[j] * a * w * (w * t).cos()
                    })
                    .sum();
                let steps = match richness {
                    Richness::Smooth => 0.0,
                    Richness::Rich | Richness::Plain => amplitude[j] * SQUARE[j] * square,
                };
                waves + steps
            })
        })
        .collect()
}

/// The span a joint moves over under `commands`, and its peak speed and acceleration, from
/// the nominal model's response.
fn motion(commands: &[JointVector], period: f64, joint: Joint) -> (f64, f64, f64) {
    let q = twin::actuator::simulate(&ActuatorModel::nominal(), HOME, commands, period, None);
    let j = joint.index();
    let (lo, hi) = q
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[j]), b.max(p[j]))
        });
    let speed = commands.iter().map(|u| u[j].abs()).fold(0.0, f64::max);
    let accel = q
        .windows(3)
        .map(|w| ((w[2][j] - 2.0 * w[1][j] + w[0][j]) / (period * period)).abs())
        .fold(0.0, f64::max);
    ((hi - lo).max(1e-6), speed, accel)
}

/// One catalogue effect on `joint`, its parameters drawn across their domains.
fn draw_effect(
    draw: &mut Draw,
    kind: EffectKind,
    joint: Joint,
    commands: &[JointVector],
    period: f64,
) -> Effect {
    let s = motion_scale(joint);
    let (span, speed, accel) = motion(commands, period, joint);
    match kind {
        EffectKind::Delay => Effect::Delay {
            d: (draw.range(5.0, 30.0)).round() * 1e-3,
        },
        EffectKind::Saturation => Effect::Saturation {
            v: draw.range(0.4, 0.85) * speed,
        },
        EffectKind::Coulomb => Effect::Coulomb {
            c: s * draw.log(0.03, 0.8),
        },
        EffectKind::Stribeck => Effect::Stribeck {
            s: s * draw.log(0.3, 1.5),
            vs: s * draw.range(0.15, 0.6) * 0.13,
        },
        // Sliding as strong as Coulomb's; pre-sliding over a small part of the travel.
        EffectKind::Hysteresis => Effect::Hysteresis {
            c: s * draw.log(0.03, 0.8),
            x0: span * draw.log(0.002, 0.02),
        },
        EffectKind::Gravity => Effect::Gravity {
            g: draw.log(0.3, 3.0),
            p: draw.range(-0.6, 0.6),
        },
        EffectKind::LoadFriction => Effect::LoadFriction {
            mu: draw.range(0.15, 0.8),
        },
        EffectKind::Drag => Effect::Drag {
            cd: draw.log(0.3, 3.0) / s,
        },
        EffectKind::Offset => Effect::Offset {
            o: s * draw.sign() * draw.log(0.03, 0.3),
        },
        EffectKind::Cogging => {
            // At least three periods over the travel, and a period the encoder resolves.
            let periods = draw.range(3.0, 12.0);
            Effect::Cogging {
                m: s * draw.log(0.5, 4.0),
                n: (periods * std::f64::consts::TAU / span).round().max(1.0),
                p: draw.range(0.0, std::f64::consts::TAU),
            }
        }
        EffectKind::PositionLoop => Effect::PositionLoop {
            kp: draw.log(5.0, 40.0),
        },
        EffectKind::Backlash => Effect::Backlash {
            b: span * draw.log(0.005, 0.04),
        },
        // A ring the sampling resolves (a tenth to a third of Nyquist's frequency), inside
        // what the integrator resolves.
        EffectKind::Elastic => {
            let rho = draw.log(0.1, 1.0);
            let zeta = draw.range(0.05, 0.3);
            let nyquist = 0.5 / period;
            let f = (draw.range(0.1, 0.35) * nyquist)
                .min(0.9 * twin::actuator::MAX_ELASTIC_RESONANCE / (1.0 + rho).sqrt());
            Effect::Elastic { f, zeta, rho }
        }
        EffectKind::AccelLimit => Effect::AccelLimit {
            a: accel * draw.range(0.3, 0.7),
        },
        EffectKind::Quantization => Effect::Quantization {
            r: span * draw.log(0.0005, 0.005),
        },
    }
}

/// The effects a one-effect case draws from: the whole catalogue, so that a new effect joins
/// the benchmark by itself, but load friction (it needs gravity on its joint, so it comes
/// only in pairs with it).
fn single() -> Vec<EffectKind> {
    EffectKind::ALL
        .into_iter()
        .filter(|&k| k != EffectKind::LoadFriction)
        .collect()
}

/// Effects the insertion joint may hide: those of the drive, not of a load.
const DRIVE: [EffectKind; 7] = [
    EffectKind::Delay,
    EffectKind::Saturation,
    EffectKind::Backlash,
    EffectKind::Elastic,
    EffectKind::Hysteresis,
    EffectKind::Quantization,
    EffectKind::PositionLoop,
];

/// Two effects no recording tells apart: two dry frictions together (Coulomb, Stribeck,
/// hysteresis) are one dry friction with a breakaway or a pre-sliding; such a pair is not
/// drawn.
fn pair_allowed(a: EffectKind, b: EffectKind) -> bool {
    let friction = |k| {
        matches!(
            k,
            EffectKind::Coulomb | EffectKind::Stribeck | EffectKind::Hysteresis
        )
    };
    a != b && !(friction(a) && friction(b))
}

fn draw_kind(draw: &mut Draw, joint: Joint) -> EffectKind {
    if joint == Joint::Insertion {
        draw.pick(&DRIVE)
    } else {
        draw.pick(&single())
    }
}

fn dry_friction_term(name: &str, expression: &str, parameters: &[(&str, f64)]) -> CustomTerm {
    CustomTerm::new(
        name,
        expression,
        parameters
            .iter()
            .map(|&(n, v)| TermParameter::fixed(n, v))
            .collect(),
    )
    .expect("the benchmark's own term")
}

/// The truth outside the catalogue on `joint`; `source` is the other joint a coupling reads.
fn outside_term(
    draw: &mut Draw,
    kind: OutsideTruth,
    (joint, source): (Joint, Joint),
    commands: &[JointVector],
    period: f64,
    seconds: f64,
) -> CustomTerm {
    let s = motion_scale(joint);
    let (span, _, _) = motion(commands, period, joint);
    let c = s * draw.log(0.15, 0.8);
    let eps = FRICTION_EPS;
    let p = draw.range(0.0, std::f64::consts::TAU);
    match kind {
        OutsideTruth::AngleFrictionLow => dry_friction_term(
            "angle_friction",
            &format!("-c * (1 + a * sin(k * th + p)) * tanh(w / {eps})"),
            &[
                ("c", c),
                ("a", draw.range(0.4, 0.9)),
                ("k", std::f64::consts::TAU / (span * draw.range(1.5, 4.0))),
                ("p", p),
            ],
        ),
        OutsideTruth::AngleFrictionHigh => dry_friction_term(
            "angle_friction",
            &format!("-c * sin(k * th + p) * tanh(w / {eps})"),
            &[
                ("c", c),
                ("k", std::f64::consts::TAU * draw.range(4.0, 12.0) / span),
                ("p", p),
            ],
        ),
        OutsideTruth::TimeDrift => {
            // Grows by a factor of 1.5 to 4 over the recording, or fades to a fifth of it.
            let (rate, how) = if draw.unit() < 0.5 {
                (draw.range(0.5, 3.0) / seconds, "1 + b * t")
            } else {
                (draw.range(1.0, 3.0) / seconds, "exp(-b * t)")
            };
            dry_friction_term(
                "drifting_friction",
                &format!("-c * ({how}) * tanh(w / {eps})"),
                &[("c", c), ("b", rate)],
            )
        }
        OutsideTruth::Coupling => {
            // As strong, at the source's largest speed or furthest from its start, as the
            // frictions above are.
            let (source_span, source_speed, _) = motion(commands, period, source);
            let name = source.name();
            if draw.unit() < 0.5 {
                dry_friction_term(
                    "coupling",
                    &format!("-c * w_{name}"),
                    &[("c", c / source_speed.max(1e-6))],
                )
            } else {
                dry_friction_term(
                    "coupling",
                    &format!("-c * (th_{name} - m)"),
                    &[("c", c / (0.5 * source_span)), ("m", HOME[source.index()])],
                )
            }
        }
    }
}

/// Draws the case of `seed`.
pub fn draw_case(seed: u64) -> Case {
    let mut draw = Draw::new(seed);
    let class = {
        let x = draw.unit();
        match x {
            x if x < 0.08 => TruthClass::Nothing,
            x if x < 0.48 => TruthClass::OneEffect,
            x if x < 0.73 => TruthClass::TwoOnOneJoint,
            x if x < 0.88 => TruthClass::TwoJoints,
            _ => TruthClass::Outside,
        }
    };
    let period = draw.pick(&[0.005, 0.01, 0.01, 0.02]);
    let seconds = draw.pick(&[12.0, 20.0, 30.0]);
    let richness = draw.pick(&[
        Richness::Rich,
        Richness::Rich,
        Richness::Plain,
        Richness::Smooth,
    ]);
    let noise_scale = draw.log(0.3, 3.0);
    let commands = excitation(&mut draw, seconds, period, richness);
    let mut truth = ActuatorModel::nominal();
    let mut hidden = Vec::new();
    let mut outside = None;
    let mut outside_expression = None;
    let mut source_joint = None;
    let mut truth_joints = Vec::new();
    let any_joint = |draw: &mut Draw| draw.pick(&Joint::ALL);
    match class {
        TruthClass::Nothing => {}
        TruthClass::OneEffect => {
            let j = any_joint(&mut draw);
            let kind = draw_kind(&mut draw, j);
            hidden.push((draw_effect(&mut draw, kind, j, &commands, period), j));
            truth_joints.push(j);
        }
        TruthClass::TwoOnOneJoint => {
            let j = draw.pick(&ROTARY);
            let (a, b) = if draw.unit() < 0.15 {
                (EffectKind::Gravity, EffectKind::LoadFriction)
            } else {
                loop {
                    let (a, b) = (draw_kind(&mut draw, j), draw_kind(&mut draw, j));
                    if pair_allowed(a, b) {
                        break (a, b);
                    }
                }
            };
            for kind in [a, b] {
                hidden.push((draw_effect(&mut draw, kind, j, &commands, period), j));
            }
            truth_joints.push(j);
        }
        TruthClass::TwoJoints => {
            let a = any_joint(&mut draw);
            let b = loop {
                let b = any_joint(&mut draw);
                if b != a {
                    break b;
                }
            };
            for j in [a, b] {
                let kind = draw_kind(&mut draw, j);
                hidden.push((draw_effect(&mut draw, kind, j, &commands, period), j));
                truth_joints.push(j);
            }
        }
        TruthClass::Outside => {
            let j = draw.pick(&ROTARY);
            let kind = draw.pick(&[
                OutsideTruth::AngleFrictionLow,
                OutsideTruth::AngleFrictionHigh,
                OutsideTruth::TimeDrift,
                OutsideTruth::Coupling,
            ]);
            // A coupling's source is the joint more the recording holds; it hides nothing.
            let source = loop {
                let k = any_joint(&mut draw);
                if k != j {
                    break k;
                }
            };
            let term = outside_term(&mut draw, kind, (j, source), &commands, period, seconds);
            outside_expression = Some(term.expression().to_string());
            truth.joint_mut(j).set_custom_term(term);
            outside = Some((kind, j));
            truth_joints.push(j);
            if kind == OutsideTruth::Coupling {
                source_joint = Some(source);
            }
        }
    }
    for &(effect, j) in &hidden {
        truth.joint_mut(j).set_effect(effect);
    }
    // One joint more that hides nothing (two for a case that hides nothing at all).
    let mut joints = truth_joints.clone();
    joints.extend(source_joint);
    let extra = if class == TruthClass::Nothing { 2 } else { 1 };
    while joints.len() < truth_joints.len() + extra {
        let j = any_joint(&mut draw);
        if !joints.contains(&j) {
            joints.push(j);
        }
    }
    joints.sort();
    let noise = MeasurementNoise {
        std: [1e-4, 1e-4, 2e-5, 1e-4].map(|s| s * noise_scale),
        seed: draw.next(),
    };
    let mut measurement = Measurement::simulated(&truth, HOME, commands, period, Some(&noise));
    for j in Joint::ALL {
        measurement.present[j.index()] = joints.contains(&j);
    }
    let what: Vec<String> = hidden
        .iter()
        .map(|(e, j)| format!("{} {:?} on {j}", e.kind(), e.parameters()))
        .chain(outside.map(|(k, j)| {
            format!(
                "{} on {j} ({})",
                k.name(),
                outside_expression.as_deref().unwrap_or("")
            )
        }))
        .collect();
    let description = format!(
        "{}: {}; {richness:?} excitation, {seconds} s at {} ms, noise ×{noise_scale:.2}, joints {}",
        class.name(),
        if what.is_empty() {
            "nothing".to_string()
        } else {
            what.join(" + ")
        },
        period * 1e3,
        joints
            .iter()
            .map(|j| j.name())
            .collect::<Vec<_>>()
            .join(",")
    );
    Case {
        seed,
        class,
        truth,
        hidden,
        outside,
        joints,
        measurement,
        description,
    }
}

/// What the loop taught on one case, against the truth.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub seed: u64,
    pub class: TruthClass,
    pub description: String,
    /// The row of the confusion table: the hidden effects (`coulomb`, `gravity+coulomb`, the
    /// outside truth's name, or `none`).
    pub truth: String,
    /// Its column: what the loop ended with on the truth's joints (effects beyond the
    /// nominal model), `none`, or `panic`.
    pub lesson: String,
    pub right: bool,
    /// Right only through an effect's simpler form (Coulomb for Stribeck).
    pub equivalent: bool,
    /// The lesson left out a hidden effect the recording does not show: the truth without it
    /// stays within the floors, or the lesson's own refitted model (hidden effects only) does
    /// (too weak, masked by another, or absorbed by the refitted rest).
    pub invisible: bool,
    /// An effect added on a joint that hides nothing.
    pub extra: bool,
    /// Wrong, but the final verdicts name a look-alike of what the loop took that would make
    /// it right (an elastic joint read as a position loop on a recording too smooth to ring):
    /// the tool said it could not tell them apart.
    pub look_alike: bool,
    /// A verdict *explained* on a joint whose error is above twice its floor.
    pub false_explained: bool,
    /// A final verdict naming a candidate that would remove more than half of the error but
    /// is not significant.
    pub blocked: bool,
    pub panic: Option<String>,
    /// The worst truth joint's error after the loop over its noise floor (the recording's
    /// worst joint where nothing is hidden).
    pub error_over_floor: f64,
    /// Paths the loop tried again without an effect it added on a joint left *unexplained*,
    /// and on how many joints one of those was kept (see [`crate::RETRY_GAIN`]).
    pub retries: usize,
    pub retries_kept: usize,
}

fn lesson_name(effects: &[EffectKind]) -> String {
    if effects.is_empty() {
        "none".to_string()
    } else {
        effects
            .iter()
            .map(|k| k.name())
            .collect::<Vec<_>>()
            .join("+")
    }
}

/// Runs the loop (adding at most `max_additions` effects) on the case and judges its lesson.
pub fn run_case(case: &Case, max_additions: usize) -> Outcome {
    let truth_kinds: Vec<EffectKind> = {
        let mut k: Vec<EffectKind> = case.hidden.iter().map(|(e, _)| e.kind()).collect();
        k.sort();
        k
    };
    let truth = match case.outside {
        Some((kind, _)) => kind.name().to_string(),
        None => lesson_name(&truth_kinds),
    };
    let mut outcome = Outcome {
        seed: case.seed,
        class: case.class,
        description: case.description.clone(),
        truth,
        lesson: "panic".to_string(),
        right: false,
        equivalent: false,
        look_alike: false,
        invisible: false,
        extra: false,
        false_explained: false,
        blocked: false,
        panic: None,
        error_over_floor: f64::NAN,
        retries: 0,
        retries_kept: 0,
    };
    let ran = catch_unwind(AssertUnwindSafe(|| {
        judge(case, max_additions, &mut outcome)
    }));
    if let Err(payload) = ran {
        let why = payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "a panic".to_string());
        // A panic after the lesson was written (in the judging that follows the loop) still
        // leaves the case a panic, not right.
        outcome.lesson = "panic".to_string();
        outcome.right = false;
        outcome.panic = Some(why);
    }
    outcome
}

fn judge(case: &Case, max_additions: usize, outcome: &mut Outcome) {
    let m = &case.measurement;
    let split = Split::default_for(m.len());
    let data = Data::one_file(m, &split);
    let nominal = ActuatorModel::nominal();
    let floors = compare_data(&case.truth, &data).rmse;
    let (mut retries, mut kept_on) = (0, Vec::new());
    let steps = workbench_loop(&nominal, &data, max_additions, |event| {
        if let LoopEvent::RetryEnded {
            joint, best_so_far, ..
        } = event
        {
            retries += 1;
            if best_so_far && !kept_on.contains(&joint) {
                kept_on.push(joint);
            }
        }
    });
    (outcome.retries, outcome.retries_kept) = (retries, kept_on.len());
    let last = steps.last().expect("the loop's last step");
    let verdicts = if last.verdicts.is_empty() {
        diagnose_data(&last.model, &data).verdicts
    } else {
        last.verdicts.clone()
    };
    let within = |rmse: f64, j: Joint| rmse <= EXPLAINED_FLOOR_FACTOR * floors[j.index()];
    let truth_joints: Vec<Joint> = case
        .hidden
        .iter()
        .map(|&(_, j)| j)
        .chain(case.outside.map(|(_, j)| j))
        .fold(Vec::new(), |mut v, j| {
            if !v.contains(&j) {
                v.push(j);
            }
            v
        });
    let added_on = |j: Joint| -> Vec<EffectKind> { last.model.joint(j).effect_kinds() };
    outcome.lesson = {
        let shown: Vec<String> = truth_joints
            .iter()
            .map(|&j| lesson_name(&added_on(j)))
            .collect();
        if shown.is_empty() {
            "none".to_string()
        } else {
            shown.join(" | ")
        }
    };
    outcome.extra = case
        .joints
        .iter()
        .filter(|j| !truth_joints.contains(j))
        .any(|&j| !added_on(j).is_empty());
    if outcome.extra && truth_joints.is_empty() {
        let shown: Vec<String> = case
            .joints
            .iter()
            .map(|&j| lesson_name(&added_on(j)))
            .collect();
        outcome.lesson = format!("extra: {}", shown.join(" | "));
    }
    outcome.false_explained = verdicts.iter().any(|v| {
        v.state == VerdictState::Explained
            && last.comparison.rmse[v.joint.index()]
                > EXPLAINED_FLOOR_FACTOR * floors[v.joint.index()]
    });
    outcome.blocked = verdicts.iter().any(|v| v.blocked.is_some());
    let judged: Vec<Joint> = if truth_joints.is_empty() {
        case.joints.clone()
    } else {
        truth_joints.clone()
    };
    outcome.error_over_floor = judged
        .iter()
        .map(|j| last.comparison.rmse[j.index()] / floors[j.index()].max(1e-300))
        .fold(0.0, f64::max);
    // A hidden effect the recording does not show: the truth without it stays within the
    // floors (a weak one, or one another effect masks: an acceleration limit behind a speed
    // ceiling). A lesson may leave it out.
    let shows = |effect: &Effect, j: Joint| -> bool {
        let mut without = case.truth.clone();
        without.joint_mut(j).remove_effect(effect.kind());
        if without.validate().is_err() {
            return true;
        }
        !within(compare_data(&without, &data).rmse[j.index()], j)
    };
    let visible: Vec<bool> = case.hidden.iter().map(|(e, j)| shows(e, *j)).collect();
    let nothing_added = case.joints.iter().all(|&j| added_on(j).is_empty());
    outcome.right = match case.class {
        TruthClass::Nothing => nothing_added,
        TruthClass::Outside => {
            let (_, j) = case.outside.expect("an outside truth");
            !outcome.extra
                && (within(last.comparison.rmse[j.index()], j)
                    || verdicts
                        .iter()
                        .any(|v| v.joint == j && v.state == VerdictState::Unexplained))
        }
        _ => {
            let explained = truth_joints
                .iter()
                .all(|&j| within(last.comparison.rmse[j.index()], j));
            let judged = judge_lesson(case, &visible, &truth_joints, &added_on, &|j| {
                within(last.comparison.rmse[j.index()], j)
            });
            outcome.equivalent = judged.matches && judged.equivalent;
            outcome.invisible = judged.left_out_unshown;
            let right = !outcome.extra && judged.matches && explained;
            // Wrong as it stands, but the final verdicts name a look-alike for what the loop
            // took, and the lesson with those look-alikes in place would be right: the tool
            // said the recording cannot tell them apart.
            if !right && !outcome.extra && explained {
                let with_look_alikes = |j: Joint| -> Vec<EffectKind> {
                    let alikes: Vec<(EffectKind, EffectKind)> = verdicts
                        .iter()
                        .filter(|v| v.joint == j)
                        .flat_map(|v| v.look_alikes.iter().copied())
                        .collect();
                    added_on(j)
                        .into_iter()
                        .map(|k| {
                            alikes
                                .iter()
                                .find(|(held, _)| *held == k)
                                .map_or(k, |&(_, rival)| rival)
                        })
                        .collect()
                };
                outcome.look_alike =
                    judge_lesson(case, &visible, &truth_joints, &with_look_alikes, &|j| {
                        within(last.comparison.rmse[j.index()], j)
                    })
                    .matches;
            }
            right
        }
    };
}

struct LessonMatch {
    matches: bool,
    equivalent: bool,
    left_out_unshown: bool,
}

/// On each truth joint: every effect of the lesson (`got`) is a hidden one or a hidden one's
/// simpler form, and every hidden effect that shows (`visible`) is found, as itself or as its
/// simpler form. `explained(j)`: the lesson's refitted model is within the floors on `j`.
fn judge_lesson(
    case: &Case,
    visible: &[bool],
    truth_joints: &[Joint],
    got: &dyn Fn(Joint) -> Vec<EffectKind>,
    explained: &dyn Fn(Joint) -> bool,
) -> LessonMatch {
    let mut equivalent = false;
    let mut left_out_unshown = false;
    let matches = truth_joints.iter().all(|&j| {
        let hidden: Vec<(EffectKind, bool)> = case
            .hidden
            .iter()
            .zip(visible)
            .filter(|((_, hj), _)| *hj == j)
            .map(|((e, _), v)| (e.kind(), *v))
            .collect();
        let got = got(j);
        let each_added_hidden = got.iter().all(|g| {
            hidden
                .iter()
                .any(|(h, _)| h == g || simpler_form(*h) == Some(*g))
        });
        // The lesson's own model, refitted with only hidden effects, already within the
        // floors: the data does not ask for the ones it left out.
        let refit_explains = each_added_hidden && explained(j);
        let each_shown_found = hidden.iter().all(|(h, shows)| {
            if got.contains(h) {
                true
            } else if simpler_form(*h).is_some_and(|s| got.contains(&s)) {
                equivalent = true;
                true
            } else if !shows || refit_explains {
                left_out_unshown = true;
                true
            } else {
                false
            }
        });
        each_added_hidden && each_shown_found
    });
    LessonMatch {
        matches,
        equivalent,
        left_out_unshown,
    }
}

/// Every case's outcome, and the shares the benchmark reports.
#[derive(Clone, Debug, Default)]
pub struct Report {
    pub outcomes: Vec<Outcome>,
}

impl Report {
    fn of(&self, class: TruthClass) -> impl Iterator<Item = &Outcome> {
        self.outcomes.iter().filter(move |o| o.class == class)
    }

    /// Right lessons among the cases of `class`: (right, cases).
    pub fn right(&self, class: TruthClass) -> (usize, usize) {
        (
            self.of(class).filter(|o| o.right).count(),
            self.of(class).count(),
        )
    }

    pub fn count(&self, f: impl Fn(&Outcome) -> bool) -> usize {
        self.outcomes.iter().filter(|o| f(o)).count()
    }

    /// The median over cases of the error after the loop over the noise floor.
    pub fn median_error_over_floor(&self) -> f64 {
        let mut v: Vec<f64> = self
            .outcomes
            .iter()
            .map(|o| o.error_over_floor)
            .filter(|x| x.is_finite())
            .collect();
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            f64::NAN
        } else {
            v[v.len() / 2]
        }
    }

    /// The confusion table, truth (rows) against lesson (columns), as Markdown: one row per
    /// hidden truth, the lessons it ended on with their counts, right ones first.
    pub fn confusion_table(&self) -> String {
        use std::collections::BTreeMap;
        let mut rows: BTreeMap<(TruthClass, String), BTreeMap<String, (usize, bool)>> =
            BTreeMap::new();
        for o in &self.outcomes {
            let cell = rows
                .entry((o.class, o.truth.clone()))
                .or_default()
                .entry(o.lesson.clone())
                .or_insert((0, o.right));
            cell.0 += 1;
        }
        let mut out = String::from(
            "| truth | cases | right | lessons (count; ✓ right) |\n|---|---|---|---|\n",
        );
        for ((class, truth), lessons) in rows {
            let total: usize = lessons.values().map(|c| c.0).sum();
            let right = self
                .outcomes
                .iter()
                .filter(|o| o.class == class && o.truth == truth && o.right)
                .count();
            let mut cells: Vec<(String, usize, bool)> =
                lessons.into_iter().map(|(l, (n, r))| (l, n, r)).collect();
            cells.sort_by(|a, b| b.2.cmp(&a.2).then(b.1.cmp(&a.1)));
            let shown: Vec<String> = cells
                .iter()
                .map(|(l, n, r)| format!("{l} {n}{}", if *r { " ✓" } else { "" }))
                .collect();
            out.push_str(&format!(
                "| {} — {truth} | {total} | {right} | {} |\n",
                class.name(),
                shown.join(", ")
            ));
        }
        out
    }
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let n = self.outcomes.len().max(1);
        let share = |k: usize| 100.0 * k as f64 / n as f64;
        writeln!(f, "{}", self.confusion_table())?;
        for class in TruthClass::ALL {
            let (right, cases) = self.right(class);
            if cases > 0 {
                writeln!(
                    f,
                    "right lessons, {}: {right}/{cases} ({:.1} %)",
                    class.name(),
                    100.0 * right as f64 / cases as f64
                )?;
            }
        }
        let right = self.count(|o| o.right);
        writeln!(
            f,
            "right lessons, all: {right}/{} ({:.1} %)",
            n,
            share(right)
        )?;
        for (what, k) in [
            (
                "right only through a simpler form",
                self.count(|o| o.right && o.equivalent),
            ),
            (
                "wrong, but a look-alike the final verdict names (it says the recording cannot tell the two apart) would be right",
                self.count(|o| o.look_alike),
            ),
            (
                "a hidden effect the recording does not show, left out",
                self.count(|o| o.invisible),
            ),
            (
                "an effect added on a joint that hides nothing",
                self.count(|o| o.extra),
            ),
            (
                "false explained (above 2× the floor)",
                self.count(|o| o.false_explained),
            ),
            (
                "a candidate removing over half the error left not significant",
                self.count(|o| o.blocked),
            ),
            (
                "a path tried again without an effect it added on a joint left unexplained",
                self.outcomes.iter().map(|o| o.retries).sum(),
            ),
            (
                "joints where such a path was kept because it ended better",
                self.outcomes.iter().map(|o| o.retries_kept).sum(),
            ),
            ("panics", self.count(|o| o.panic.is_some())),
        ] {
            writeln!(f, "{what}: {k} ({:.1} %)", share(k))?;
        }
        write!(
            f,
            "median error after the loop over the noise floor: {:.2}",
            self.median_error_over_floor()
        )
    }
}
