//! Several recordings of one rig: one model fitted to all of them at once, and the
//! repeatability check that fits each alone and compares the parameters.

use identify::{Agreement, Data, compare_data, fit_data, repeatability, standard_excitation};
use twin::actuator::{ActuatorModel, Effect, MeasurementNoise};
use twin::board::HOME;
use twin::joints::{Joint, JointVector};
use twin::measurement::Measurement;

fn with_coulomb(c: f64) -> ActuatorModel {
    let mut m = ActuatorModel::nominal();
    m.joint_mut(Joint::Yaw).set_effect(Effect::Coulomb { c });
    m.joint_mut(Joint::Pitch)
        .set_effect(Effect::Gravity { g: 0.8, p: 0.0 });
    m
}

/// A recording of `truth`: the standard excitation at `scale` of its speed, its own noise.
fn day(truth: &ActuatorModel, scale: f64, seed: u64) -> Measurement {
    let commands: Vec<JointVector> = standard_excitation(20.0, 0.01)
        .into_iter()
        .map(|u| u.map(|x| scale * x))
        .collect();
    let noise = MeasurementNoise {
        std: [1e-4, 1e-4, 2e-5, 1e-4],
        seed,
    };
    Measurement::simulated(truth, HOME, commands, 0.01, Some(&noise))
}

#[test]
fn recordings_of_one_rig_fit_one_model_and_agree_on_every_parameter() {
    let truth = with_coulomb(0.35);
    let (a, b, c) = (
        day(&truth, 1.0, 1),
        day(&truth, 0.8, 2),
        day(&truth, 0.9, 3),
    );
    // One model fitted to both, from the nominal rig with the truth's effects at other values.
    let start = {
        let mut m = with_coulomb(0.1);
        m.joint_mut(Joint::Pitch)
            .set_effect(Effect::Gravity { g: 0.3, p: 0.0 });
        m
    };
    let data = Data::several(&[&a, &b], &c);
    let joint_fit = fit_data(&start, &data, &Default::default()).unwrap();
    // (A joint whose start is already the truth may keep it: a refit a hair worse on
    // validation is set aside.)
    assert!(
        joint_fit
            .kept_start
            .iter()
            .all(|k| k.joint != Joint::Yaw && k.joint != Joint::Pitch),
        "{:?}",
        joint_fit.kept_start
    );
    let truth_errors = compare_data(&truth, &data);
    for j in data.joints() {
        let (got, want) = (
            joint_fit.after.rmse[j.index()],
            truth_errors.rmse[j.index()],
        );
        assert!(got <= 1.5 * want, "{j}: {got} against the truth's {want}");
    }
    let c_fit = joint_fit
        .model
        .joint(Joint::Yaw)
        .effect(twin::actuator::EffectKind::Coulomb);
    match c_fit {
        Some(Effect::Coulomb { c }) => assert!((c - 0.35).abs() < 0.02 * 0.35, "c = {c}"),
        other => panic!("{other:?}"),
    }
    // Fitted alone, each recording gives the same parameters within their errors.
    let r = repeatability(&joint_fit.model, &[&a, &b]).unwrap();
    assert!(r.parameters.len() >= 2 * 4 + 3, "{:?}", r.parameters.len());
    for p in &r.parameters {
        assert_eq!(p.agreement, Agreement::Agree, "{}", p.text);
    }
}

#[test]
fn a_friction_that_grew_between_recordings_disagrees_there_and_nowhere_else() {
    let (before, after) = (with_coulomb(0.35), with_coulomb(0.35 * 1.3));
    let (a, b) = (day(&before, 1.0, 4), day(&after, 0.8, 5));
    let r = repeatability(&before, &[&a, &b]).unwrap();
    let disagreeing: Vec<(Joint, &str)> = r
        .disagreeing()
        .map(|p| (p.joint, p.name.as_str()))
        .collect();
    assert_eq!(
        disagreeing,
        vec![(Joint::Yaw, "coulomb.c")],
        "{:#?}",
        r.parameters
    );
    let c = r.disagreeing().next().unwrap();
    assert!(
        c.text.contains("disagree") && c.largest_sigmas > 4.0,
        "{}",
        c.text
    );
    assert!(
        r.parameters
            .iter()
            .filter(|p| p.name != "coulomb.c")
            .all(|p| p.agreement == Agreement::Agree),
        "{:#?}",
        r.parameters
    );
}

#[test]
fn a_parameter_no_recording_reaches_is_undetermined_not_agreed() {
    // A speed ceiling far above every command: no recording says where it is.
    let mut truth = with_coulomb(0.35);
    truth
        .joint_mut(Joint::Roll)
        .set_effect(Effect::Saturation { v: 50.0 });
    let a = day(&truth, 1.0, 6);
    assert!(repeatability(&truth, &[&a]).is_err());
    let b = day(&truth, 0.8, 7);
    let r = repeatability(&truth, &[&a, &b]).unwrap();
    let ceiling = r
        .parameters
        .iter()
        .find(|p| p.joint == Joint::Roll && p.name == "saturation.v")
        .expect("the ceiling compared");
    assert_eq!(
        ceiling.agreement,
        Agreement::Undetermined,
        "{}",
        ceiling.text
    );
    assert!(
        ceiling.text.contains("does not determine"),
        "{}",
        ceiling.text
    );
    // A loosely pinned agreement says so.
    for p in r
        .parameters
        .iter()
        .filter(|p| p.agreement == Agreement::Agree)
    {
        let loose = p
            .fits
            .iter()
            .flatten()
            .any(|f| f.std_error > 0.1 * f.value.abs());
        if loose && !p.name.ends_with(".p") {
            assert!(p.text.contains("pins it only"), "{}", p.text);
        }
    }
    // What the recordings do determine still agrees.
    let c = r.parameters.iter().find(|p| p.name == "coulomb.c").unwrap();
    assert_eq!(c.agreement, Agreement::Agree, "{}", c.text);
}
