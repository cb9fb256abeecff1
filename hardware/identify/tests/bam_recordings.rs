//! The workbench on recordings made on real hardware by others: a Feetech STS3032 hobby servo
//! under its own firmware position loop, swinging a pendulum (BAM identification logs,
//! `assets/data/bam-sts3032`, Apache-2.0). What the data's authors found and what a
//! physical reading of the servo predicts is what these tests hold the workbench to:
//! - the runs are of a position servo with a gravity load whose angle offset the authors
//!   fitted at −0.126 rad (`q_offset`);
//! - the firmware's P gain `kp` in the file names scales the loop's stiffness;
//! - a base-only model (a velocity servo following the goal's rate) can only speed up: its
//!   time constant falls as the gain rises;
//! - the authors' paper (extended friction models) finds that the friction of such a geared
//!   servo grows with the load it carries: the arm stays put under gravity where the motor's
//!   torque alone would let it sag, so the workbench must find load-dependent friction.

use std::path::PathBuf;

use identify::{Additions, Data, compare_data, fit_data, workbench_loop};
use twin::actuator::{ActuatorModel, EffectKind};
use twin::joints::Joint;
use twin::measurement::Measurement;

fn recordings_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/data/bam-sts3032/csv")
}

fn recording(stem: &str) -> Measurement {
    let path = recordings_dir().join(format!("{stem}.csv"));
    Measurement::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

const ROLL: usize = 3;

#[test]
fn a_bam_log_is_one_joint_commanded_by_goal_positions() {
    let m = recording("m0.259_l0.07_kp16_sin_sin");
    assert_eq!(m.present, [false, false, false, true]);
    assert_eq!(m.len(), 600);
    assert_eq!(m.period, 0.01);
    // The reference starts at the goal (0), not at the resting angle the arm sags to.
    assert_eq!(m.initial_reference()[ROLL], 0.0);
    assert!(m.positions[0][ROLL] > 0.0);
    let v = recording("m0.259_l0.07_kp16_up_and_down");
    let c = compare_data(&ActuatorModel::nominal(), &Data::two_files(&m, &v));
    assert_eq!(c.joints().collect::<Vec<_>>(), vec![Joint::Roll]);
    assert_eq!(c.tip_rmse_mm, None);
    let j = identify::json::comparison(&c);
    assert_eq!(j["rmse"].as_object().unwrap().len(), 1, "{j}");
    assert!(j["tip_rmse_mm"].is_null());
}

#[test]
fn a_base_model_speeds_up_as_the_firmware_gain_rises() {
    for load in ["m0.259_l0.07", "m0.457_l0.1"] {
        let taus: Vec<f64> = [4, 8, 16, 32]
            .iter()
            .map(|kp| {
                let est = recording(&format!("{load}_kp{kp}_sin_sin"));
                let val = recording(&format!("{load}_kp{kp}_up_and_down"));
                let f = fit_data(
                    &ActuatorModel::nominal(),
                    &Data::two_files(&est, &val),
                    &Additions::default(),
                )
                .unwrap();
                f.model.joint(Joint::Roll).tau
            })
            .collect();
        assert!(
            taus.windows(2).all(|w| w[1] < w[0]),
            "{load}: tau by gain 4, 8, 16, 32: {taus:?}"
        );
    }
}

#[test]
fn the_loop_finds_a_loaded_position_servo_whose_stiffness_follows_the_gain() {
    let mut stiffness = Vec::new();
    for kp in [4, 8, 16, 32] {
        let est = recording(&format!("m0.259_l0.07_kp{kp}_sin_sin"));
        let val = recording(&format!("m0.259_l0.07_kp{kp}_up_and_down"));
        let data = Data::two_files(&est, &val);
        let steps = workbench_loop(&ActuatorModel::nominal(), &data, 4, |_| {});
        let first = steps
            .iter()
            .find(|s| s.added.is_some())
            .expect("something found");
        assert_eq!(
            (
                first.added,
                first.companions.contains(&EffectKind::Gravity),
                first.companions.contains(&EffectKind::LoadFriction)
            ),
            (Some((EffectKind::PositionLoop, Joint::Roll)), true, true),
            "kp {kp}: found first {:?} with {:?}",
            first.added,
            first.companions
        );
        let model = steps.last().unwrap().model.joint(Joint::Roll).clone();
        let twin::actuator::Effect::Gravity { p, .. } =
            *model.effect(EffectKind::Gravity).expect("gravity kept")
        else {
            unreachable!()
        };
        // The authors' fit put the angle offset at −0.126 rad, with a friction model of
        // their own; ours trades some of the offset against the load friction's share
        // (−0.08 to −0.18 over the 36 runs).
        assert!(
            (p + 0.126).abs() < 0.06,
            "kp {kp}: gravity angle offset {p}"
        );
        let twin::actuator::Effect::PositionLoop { kp: stiff } =
            *model.effect(EffectKind::PositionLoop).unwrap()
        else {
            unreachable!()
        };
        stiffness.push(stiff);
        let base = steps[0].comparison.rmse[ROLL];
        let after = steps.last().unwrap().comparison.rmse[ROLL];
        // The bar: at most half of the base model's error, validated on the other
        // trajectory.
        assert!(
            after <= 0.5 * base,
            "kp {kp}: validation error {base} → {after} rad"
        );
    }
    assert!(
        stiffness.windows(2).all(|w| w[1] > w[0]),
        "loop stiffness by gain 4, 8, 16, 32: {stiffness:?}"
    );
}

/// The heaviest pendulum at the two highest gains: on `up_and_down` the arm holds short of
/// the goal, then falls about 0.6 rad away from it while the goal stands still, and stays
/// there with the firmware asking for its full duty (docs/results/bam-sts3032: the servo's overload protection).
/// The workbench must say so, where no effect of the catalogue can follow it, and must not say
/// it of any other recording.
#[test]
fn the_drive_giving_way_is_named_on_the_runs_where_the_arm_falls_from_its_goal() {
    let mut found = Vec::new();
    let mut files = 0;
    for entry in std::fs::read_dir(recordings_dir()).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        let Some(stem) = name.strip_suffix(".csv") else {
            continue;
        };
        if !stem.starts_with('m') || stem.ends_with("_u") {
            continue;
        }
        files += 1;
        let m = recording(stem);
        let goals = m.goals[ROLL].as_ref().expect("goal positions");
        let measured: Vec<f64> = m.positions.iter().map(|q| q[ROLL]).collect();
        if let Some(g) = identify::gave_way(&measured, goals, m.period) {
            found.push((stem.to_string(), g));
        }
    }
    assert_eq!(files, 72);
    let names: Vec<&str> = found.iter().map(|(s, _)| s.as_str()).collect();
    assert_eq!(
        names.len(),
        2,
        "found on {names:?}, expected only the heaviest load at kp 16 and 32"
    );
    for (stem, g) in &found {
        assert!(
            stem == "m0.457_l0.1_kp16_up_and_down" || stem == "m0.457_l0.1_kp32_up_and_down",
            "{stem}: {g:?}"
        );
        // It falls after the goal's peak at 3 s, away from a goal that moves far less.
        assert!((4.0..5.0).contains(&g.start), "{stem}: {g:?}");
        assert!(
            g.moved < -0.4 && g.goal_moved.abs() < 0.25 * g.moved.abs(),
            "{stem}: {g:?}"
        );
        assert!(g.gap_after > 0.4 && g.until_the_end, "{stem}: {g:?}");
    }
    // The diagnosis says it in its verdict (and so the loop, the report and the panel).
    let est = recording("m0.457_l0.1_kp16_sin_sin");
    let val = recording("m0.457_l0.1_kp16_up_and_down");
    let d = identify::diagnose_data(&ActuatorModel::nominal(), &Data::two_files(&est, &val));
    let v = d.verdicts.iter().find(|v| v.joint == Joint::Roll).unwrap();
    assert!(v.gave_way.is_some(), "{}", v.text);
    assert!(v.text.contains("the drive gave way"), "{}", v.text);
    let j = identify::json::verdicts(&d.verdicts);
    assert!(
        j["roll"]["gave_way"]["start_s"].as_f64().unwrap() > 4.0,
        "{j}"
    );
    // The same load at kp 8 sags short of its goal but never falls away from it.
    let est = recording("m0.457_l0.1_kp8_sin_sin");
    let val = recording("m0.457_l0.1_kp8_up_and_down");
    let d = identify::diagnose_data(&ActuatorModel::nominal(), &Data::two_files(&est, &val));
    let v = d.verdicts.iter().find(|v| v.joint == Joint::Roll).unwrap();
    assert!(
        v.gave_way.is_none() && !v.text.contains("gave way"),
        "{}",
        v.text
    );
}

/// The heaviest pendulum at the lowest gain swings slowest behind its goal: the position
/// servo with its companions halves the error only just not (0.51 before `drag` was in the
/// catalogue); what is left is a loss that grows with the square of the speed, which the
/// loop finds next, and the validation error then falls well below half the base model's.
#[test]
fn on_the_heaviest_pendulum_the_loop_finds_a_drag_that_grows_with_the_square_of_the_speed() {
    let stem = "m0.457_l0.1_kp4";
    let est = recording(&format!("{stem}_sin_sin"));
    let val = recording(&format!("{stem}_up_and_down"));
    let data = Data::two_files(&est, &val);
    let steps = workbench_loop(&ActuatorModel::nominal(), &data, 6, |_| {});
    let added: Vec<_> = steps.iter().filter_map(|s| s.added).collect();
    assert_eq!(
        &added[..2],
        &[
            (EffectKind::PositionLoop, Joint::Roll),
            (EffectKind::Drag, Joint::Roll)
        ],
        "{added:?}"
    );
    let base = steps[0].comparison.rmse[ROLL];
    let drag = steps
        .iter()
        .position(|s| s.added == Some((EffectKind::Drag, Joint::Roll)))
        .unwrap();
    let servo = steps[drag - 1].comparison.rmse[ROLL];
    let with_drag = steps[drag].comparison.rmse[ROLL];
    assert!(with_drag < 0.75 * servo, "{servo} → {with_drag} rad");
    let after = steps.last().unwrap().comparison.rmse[ROLL];
    assert!(after <= 0.5 * base, "{base} → {after} rad");
}
