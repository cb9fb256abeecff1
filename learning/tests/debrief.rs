//! Where the score was lost, over many scripted trainees the discriminator never saw: a smooth
//! reach with one fault put in at a random moment (a hesitation on the way, a late start, an
//! overshoot, a landing off the target, a stretch of shaking), on every task, scored by the
//! shipped bundle's discriminator. Each trial's costliest stretch must lie on the fault
//! (within 0.2 s) and name it; the rates and the confusion table are printed
//! (`cargo test --release -p learning --test debrief -- --nocapture`), and the rates are held.

use std::collections::BTreeMap;
use std::path::Path;

use learning::debrief::{Symptom, costliest_stretch};
use learning::scoring::{Scorer, mean_in_order};
use nalgebra::Vector3;
use twin::board::{CONTROL_PERIOD, HOME, TargetId};
use twin::joints::JointVector;
use twin::kinematics::{forward, inverse};
use twin::noise::NoiseSource;

fn min_jerk(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum Fault {
    Hesitation,
    LateStart,
    Overshoot,
    OffTarget,
    Tremor,
}

impl Fault {
    const ALL: [Fault; 5] = [
        Fault::Hesitation,
        Fault::LateStart,
        Fault::Overshoot,
        Fault::OffTarget,
        Fault::Tremor,
    ];

    fn expected(self) -> Symptom {
        match self {
            Fault::Hesitation => Symptom::Hesitation,
            Fault::LateStart => Symptom::LateStart,
            Fault::Overshoot => Symptom::Overshoot,
            Fault::OffTarget => Symptom::OffTarget,
            Fault::Tremor => Symptom::Tremor,
        }
    }
}

/// A scripted trial: the joints at the control period until the tip has held on the target
/// for 0.5 s (or 8 s), and when the fault was (start, end) in seconds.
fn scripted(
    target: TargetId,
    fault: Fault,
    rng: &mut NoiseSource,
) -> (Vec<JointVector>, (f64, f64)) {
    let start = forward(&HOME);
    let goal = target.position();
    let mut reaction = 0.15 + 0.2 * rng.uniform();
    let duration = 0.8 + 0.6 * rng.uniform();
    let mut when = (0.0, 0.0);
    // The path parameter over time, with the fault's own shape.
    let (mut pause_at, mut pause_s) = (f64::INFINITY, 0.0);
    let (mut past_m, mut miss) = (0.0, Vector3::zeros());
    let (mut shake_from, mut shake_to, mut shake_m, shake_hz) =
        (0.0, 0.0, 0.0, 6.0 + 5.0 * rng.uniform());
    match fault {
        Fault::Hesitation => {
            pause_at = 0.3 + 0.4 * rng.uniform();
            pause_s = 0.4 + 0.5 * rng.uniform();
        }
        Fault::LateStart => {
            reaction = 0.9 + 0.7 * rng.uniform();
            when = (0.0, reaction);
        }
        Fault::Overshoot => past_m = 0.012 + 0.015 * rng.uniform(),
        Fault::OffTarget => {
            // Beside the target, across the reach (a miss along its line is an overshoot or a
            // stop short of it, and is named so).
            let along = (goal - start).normalize();
            let side = along.cross(&Vector3::z()).normalize();
            let up = along.cross(&side);
            let a = std::f64::consts::TAU * rng.uniform();
            miss = (side * a.cos() + up * a.sin()) * (0.008 + 0.012 * rng.uniform());
        }
        Fault::Tremor => {
            shake_from = reaction + duration * (0.1 + 0.4 * rng.uniform());
            shake_to = shake_from + 0.5 + 0.3 * rng.uniform();
            shake_m = 0.0015 + 0.0015 * rng.uniform();
            when = (shake_from, shake_to);
        }
    }
    let reach_end = reaction + duration + pause_s;
    if fault == Fault::Hesitation {
        // The pause in the path parameter's time: when the reach had covered `pause_at` of
        // its way (in time) it stands still for `pause_s`.
        let t0 = reaction + duration * pause_at;
        when = (t0, t0 + pause_s);
    }
    let (back_s, correct_pause, correct_s) = (0.35, 0.3 + 0.3 * rng.uniform(), 0.4);
    if fault == Fault::Overshoot {
        when = (reaction + 0.5 * duration, reach_end + back_s);
    }
    if fault == Fault::OffTarget {
        when = (reach_end, reach_end + correct_pause + correct_s);
    }
    let tip_at = |t: f64| -> Vector3<f64> {
        let moving = t - reaction;
        let s_time = if moving < duration * pause_at {
            moving
        } else if moving < duration * pause_at + pause_s {
            duration * pause_at
        } else {
            moving - pause_s
        };
        let s = min_jerk(s_time / duration);
        let reach = goal - start;
        let mut p = start + reach * s;
        if past_m > 0.0 {
            // Past the target along the reach, then back.
            let bump = if t < reach_end {
                s * s * s
            } else {
                1.0 - min_jerk((t - reach_end) / back_s)
            };
            p += reach.normalize() * past_m * bump;
        }
        if miss.norm() > 0.0 {
            let correction = min_jerk((t - reach_end - correct_pause) / correct_s);
            p += miss * s * (1.0 - correction);
        }
        if t >= shake_from && t <= shake_to && shake_m > 0.0 {
            let phase = std::f64::consts::TAU * shake_hz * t;
            p += Vector3::new(phase.sin(), (1.3 * phase).cos(), 0.0) * shake_m;
        }
        p
    };
    let mut positions = Vec::new();
    let mut held = 0;
    for k in 0.. {
        let t = k as f64 * CONTROL_PERIOD;
        let q = inverse(&tip_at(t), HOME[3]).expect("below the fulcrum");
        positions.push(q);
        held = if (forward(&q) - goal).norm() <= 0.003 {
            held + 1
        } else {
            0
        };
        if held > 10 || t >= 8.0 {
            break;
        }
    }
    (positions, when)
}

#[test]
fn the_costliest_stretch_lies_on_the_fault_and_names_it() {
    let dir =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/reach-bundle/discriminator");
    let scorer = Scorer::new(&learning::bundle::load_discriminator(&dir).unwrap());
    let mut rng = NoiseSource::new(2026_12_23);
    let mut table: BTreeMap<(Fault, Symptom), usize> = BTreeMap::new();
    let (mut on_time, mut named, mut cases) = (BTreeMap::new(), BTreeMap::new(), BTreeMap::new());
    let mut inside: BTreeMap<Fault, usize> = BTreeMap::new();
    let per_kind_and_task = 6;
    for target in TargetId::all() {
        for fault in Fault::ALL {
            for _ in 0..per_kind_and_task {
                let (positions, (t0, t1)) = scripted(target, fault, &mut rng);
                let steps = scorer.step_scores(&positions, target);
                // The colouring is D_w's own steps: their mean is the score shown.
                assert_eq!(mean_in_order(&steps), scorer.d_w(&positions, target));
                *cases.entry(fault).or_insert(0usize) += 1;
                let Some(stretch) = costliest_stretch(&positions, target, &steps) else {
                    continue;
                };
                *table.entry((fault, stretch.symptom)).or_default() += 1;
                let overlaps = stretch.start_s <= t1 + 0.2 && stretch.end_s >= t0 - 0.2;
                *on_time.entry(fault).or_insert(0usize) += overlaps as usize;
                // Within the fault, give or take 0.2 s at either end.
                let within = stretch.start_s >= t0 - 0.2 && stretch.end_s <= t1 + 0.2;
                *inside.entry(fault).or_insert(0usize) += within as usize;
                *named.entry(fault).or_insert(0usize) +=
                    (stretch.symptom == fault.expected()) as usize;
            }
        }
    }
    eprintln!("fault        cases  overlaps  within ±0.2 s  named  | named as");
    for fault in Fault::ALL {
        let n = cases[&fault];
        let row: Vec<String> = table
            .iter()
            .filter(|((f, _), c)| *f == fault && **c > 0)
            .map(|((_, s), c)| format!("{s:?} {c}"))
            .collect();
        eprintln!(
            "{:<12} {n:>5}  {:>6.0} %  {:>11.0} %  {:>4.0} %  | {}",
            format!("{fault:?}"),
            100.0 * on_time.get(&fault).copied().unwrap_or(0) as f64 / n as f64,
            100.0 * inside.get(&fault).copied().unwrap_or(0) as f64 / n as f64,
            100.0 * named.get(&fault).copied().unwrap_or(0) as f64 / n as f64,
            row.join(", ")
        );
    }
    let rate = |m: &BTreeMap<Fault, usize>, f: Fault| {
        m.get(&f).copied().unwrap_or(0) as f64 / cases[&f] as f64
    };
    // Measured 2026-12-23 (72 trials a kind): within ±0.2 s 100 / 76 / 100 / 100 / 96 %,
    // named 100 / 100 / 100 / 100 / 94 % (hesitation, late start, overshoot, off target,
    // tremor). Held a little below, so a change that loses them fails here.
    for fault in Fault::ALL {
        assert!(
            rate(&named, fault) >= 0.85,
            "{fault:?} named {}",
            rate(&named, fault)
        );
        assert!(
            rate(&inside, fault) >= 0.65,
            "{fault:?} within {}",
            rate(&inside, fault)
        );
    }
    // The case: a late hesitation is found where it happened.
    assert!(
        rate(&inside, Fault::Hesitation) >= 0.95,
        "hesitation within ±0.2 s {}",
        rate(&inside, Fault::Hesitation)
    );
    assert!(
        rate(&on_time, Fault::Hesitation) >= 0.8,
        "hesitation on time {}",
        rate(&on_time, Fault::Hesitation)
    );
}

/// The same naming on a motion model written for another purpose (the skill discriminator's
/// graded degradations of the experts' own gestures, `learning::skill`), one degradation at a
/// time: how often the costliest stretch is named after it.
#[test]
fn the_costliest_stretch_names_the_experts_degraded_gestures_too() {
    use learning::experts::ExpertStyle;
    use learning::skill::{Degradation, Wrist, expert_trial};
    let dir =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/models/reach-bundle/discriminator");
    let scorer = Scorer::new(&learning::bundle::load_discriminator(&dir).unwrap());
    let mut rng = NoiseSource::new(77);
    let kinds: [(&str, Symptom, fn(f64) -> Degradation); 4] = [
        ("late", Symptom::LateStart, |s| Degradation {
            late: s,
            ..Degradation::NONE
        }),
        ("overshoot", Symptom::Overshoot, |s| Degradation {
            overshoot: s,
            ..Degradation::NONE
        }),
        ("off target", Symptom::OffTarget, |s| Degradation {
            off_target: s,
            ..Degradation::NONE
        }),
        ("tremor", Symptom::Tremor, |s| Degradation {
            tremor: s,
            ..Degradation::NONE
        }),
    ];
    let mut rates = Vec::new();
    for (name, expected, make) in kinds {
        let mut table: BTreeMap<Symptom, usize> = BTreeMap::new();
        let mut n = 0;
        for target in TargetId::all() {
            for k in 0..4u64 {
                let style = if k % 2 == 0 {
                    ExpertStyle::Steady
                } else {
                    ExpertStyle::Brisk
                };
                let severity = 0.6 + 0.4 * rng.uniform();
                let q = expert_trial(style, target, 9000 + k, 0.9, &make(severity), Wrist::Still);
                let steps = scorer.step_scores(&q, target);
                if let Some(s) = costliest_stretch(&q, target, &steps) {
                    *table.entry(s.symptom).or_default() += 1;
                }
                n += 1;
            }
        }
        let hit = table.get(&expected).copied().unwrap_or(0) as f64 / n as f64;
        eprintln!(
            "{name:<10} {n:>3} trials: named {:>3.0} % | {table:?}",
            100.0 * hit
        );
        rates.push((name, hit));
    }
    // Measured 2026-12-23: late 100 %, overshoot 75 %, off target 48 % (its miss points any
    // way, and one along the reach is an overshoot or a stop short, named so), tremor 79 %.
    let floor = |name: &str| match name {
        "late" => 0.9,
        "off target" => 0.35,
        _ => 0.6,
    };
    for (name, hit) in rates {
        assert!(hit >= floor(name), "{name}: named {hit}");
    }
}
