//! The recovery benchmark's generator draws broadly, and a small fixed-seed sample of it runs
//! here: no panic, no false *explained*. The rates are the benchmark's (`rig bench recovery`),
//! not this test's.

use std::collections::BTreeSet;

use identify::recovery::{Report, TruthClass, draw_case, run_case};

#[test]
fn the_generator_draws_every_class_effect_joint_and_recording_kind() {
    let cases: Vec<_> = (0..150).map(draw_case).collect();
    let classes: BTreeSet<TruthClass> = cases.iter().map(|c| c.class).collect();
    assert_eq!(classes.len(), TruthClass::ALL.len(), "{classes:?}");
    let kinds: BTreeSet<_> = cases
        .iter()
        .flat_map(|c| c.hidden.iter().map(|(e, _)| e.kind()))
        .collect();
    // Every catalogue effect, load friction only beside gravity.
    assert_eq!(
        kinds.len(),
        twin::actuator::EffectKind::ALL.len(),
        "{kinds:?}"
    );
    for c in &cases {
        for (e, j) in &c.hidden {
            if e.kind() == twin::actuator::EffectKind::LoadFriction {
                assert!(
                    c.truth
                        .joint(*j)
                        .effect(twin::actuator::EffectKind::Gravity)
                        .is_some()
                );
            }
        }
        // The recording holds the truth's joints and at least one that hides nothing.
        let truth_joints: BTreeSet<_> = c.hidden.iter().map(|(_, j)| *j).collect();
        assert!(truth_joints.iter().all(|j| c.joints.contains(j)));
        assert!(c.joints.len() > truth_joints.len());
        for j in twin::joints::Joint::ALL {
            assert_eq!(c.measurement.present[j.index()], c.joints.contains(&j));
        }
        c.truth.validate().unwrap();
    }
    let periods: BTreeSet<u64> = cases
        .iter()
        .map(|c| (c.measurement.period * 1e4).round() as u64)
        .collect();
    assert!(periods.len() >= 3, "{periods:?}");
    let lengths: BTreeSet<usize> = cases.iter().map(|c| c.measurement.len()).collect();
    assert!(lengths.len() >= 5);
    // Parameters across their domains: Coulomb strengths over more than a decade.
    let coulomb: Vec<f64> = cases
        .iter()
        .flat_map(|c| c.hidden.iter())
        .filter_map(|(e, _)| match e {
            twin::actuator::Effect::Coulomb { c } => Some(*c),
            _ => None,
        })
        .collect();
    let (lo, hi) = coulomb
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &c| (a.min(c), b.max(c)));
    assert!(hi > 10.0 * lo, "{coulomb:?}");
    // The same seed draws the same case.
    assert_eq!(draw_case(17).description, draw_case(17).description);
}

#[test]
fn a_fixed_sample_of_the_benchmark_ends_without_panic_or_false_explained() {
    let mut report = Report::default();
    for seed in [3, 8] {
        let case = draw_case(seed);
        let outcome = run_case(&case, identify::recovery::RECOVERY_MAX_ADDITIONS);
        eprintln!(
            "{}: {} -> {} right {} ({:.1}× floor)",
            seed, case.description, outcome.lesson, outcome.right, outcome.error_over_floor
        );
        report.outcomes.push(outcome);
    }
    eprintln!("{report}");
    assert_eq!(report.count(|o| o.panic.is_some()), 0, "{report}");
    assert_eq!(report.count(|o| o.false_explained), 0, "{report}");
    assert!(report.confusion_table().lines().count() >= 3);
}
