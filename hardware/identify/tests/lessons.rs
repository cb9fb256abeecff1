//! The workbench's lesson on cases its catalogue tests do not hold: two effects on one joint
//! where the first one found is the wrong one, and recordings with a joint that never moves.

use identify::{
    Additions, Data, Split, VerdictState, compare, diagnose_data, fit_data, noise_floor,
    standard_excitation, workbench_loop,
};
use twin::actuator::{ActuatorModel, Effect, EffectKind, MeasurementNoise};
use twin::board::HOME;
use twin::joints::{Joint, N_JOINTS};
use twin::measurement::Measurement;

fn measure(truth: &ActuatorModel, seconds: f64, period: f64) -> Measurement {
    let commands = standard_excitation(seconds, period);
    let noise = MeasurementNoise {
        std: [1e-4, 1e-4, 2e-5, 1e-4],
        seed: 11,
    };
    Measurement::simulated(truth, HOME, commands, period, Some(&noise))
}

#[test]
fn gravity_and_dry_friction_together_end_as_gravity_and_coulomb() {
    // The loop may find a Stribeck term first (it stands in for part of gravity); with
    // gravity in, its breakaway speed runs away, and the candidate must be judged with
    // Coulomb in its place, not thrown out as implausible.
    let (g, c) = (1.5, 0.3);
    let mut truth = ActuatorModel::nominal();
    let pitch = truth.joint_mut(Joint::Pitch);
    pitch.set_effect(Effect::Gravity { g, p: 0.0 });
    pitch.set_effect(Effect::Coulomb { c });
    let m = measure(&truth, 30.0, 0.01);
    let split = Split::default_for(m.len());
    let data = Data::one_file(&m, &split);
    let steps = workbench_loop(&ActuatorModel::nominal(), &data, 4, |_| {});
    assert_ends_on_gravity_and_coulomb(&steps, &m, &split, (g, c));
}

/// One joint driven at 1 kHz, the other three still: columns of exact zeros.
fn one_axis_drive() -> Measurement {
    let period = 0.001;
    let full = standard_excitation(8.0, period);
    let commands: Vec<[f64; N_JOINTS]> = full
        .iter()
        .map(|u| {
            let mut v = [0.0; N_JOINTS];
            v[Joint::Yaw.index()] = u[Joint::Yaw.index()];
            v
        })
        .collect();
    let mut truth = ActuatorModel::nominal();
    truth
        .joint_mut(Joint::Yaw)
        .set_effect(Effect::Coulomb { c: 0.3 });
    let moving = Measurement::simulated(&truth, [0.0; N_JOINTS], commands.clone(), period, None);
    let positions = moving
        .positions
        .iter()
        .map(|q| {
            let mut p = [0.0; N_JOINTS];
            p[Joint::Yaw.index()] = q[Joint::Yaw.index()];
            p
        })
        .collect();
    Measurement::new(period, commands, positions)
}

#[test]
fn a_recording_with_idle_joints_is_diagnosed_on_the_joint_that_moves() {
    let m = one_axis_drive();
    let split = Split::default_for(m.len());
    let data = Data::one_file(&m, &split);
    assert_eq!(data.joints().collect::<Vec<_>>(), vec![Joint::Yaw]);
    assert_eq!(
        data.idle_joints().collect::<Vec<_>>(),
        vec![Joint::Pitch, Joint::Insertion, Joint::Roll]
    );
    let d = diagnose_data(&ActuatorModel::nominal(), &data);
    // Only the moving joint is judged; an idle one has no verdict and no fit percentage.
    assert_eq!(
        d.verdicts.iter().map(|v| v.joint).collect::<Vec<_>>(),
        vec![Joint::Yaw]
    );
    assert!(d.baseline.idle[Joint::Pitch.index()] && !d.baseline.present[0]);
    let top = &d.candidates[0];
    assert_eq!((top.effect, top.joint), (EffectKind::Coulomb, Joint::Yaw));
    assert_eq!(d.verdicts[0].state, VerdictState::Missing);
    let f = fit_data(
        &ActuatorModel::nominal(),
        &data,
        &Additions::effects(&[(EffectKind::Coulomb, Joint::Yaw)]),
    )
    .unwrap();
    assert!(f.after.rmse[Joint::Yaw.index()] < f.before.rmse[Joint::Yaw.index()]);
    // Adding to an idle joint is refused with the reason.
    let e = fit_data(
        &ActuatorModel::nominal(),
        &data,
        &Additions::effects(&[(EffectKind::Coulomb, Joint::Roll)]),
    )
    .unwrap_err();
    assert!(e.contains("roll") && e.contains("never moves"), "{e}");
    let steps = workbench_loop(&ActuatorModel::nominal(), &data, 2, |_| {});
    assert!(steps.len() >= 2, "the loop added nothing");
    let _ = compare(&steps.last().unwrap().model, &m, &split);
}

/// The model ends on the truth's effects, within 10 %, at most 1.5 noise floors from the data.
fn assert_ends_on_gravity_and_coulomb(
    steps: &[identify::LoopStep],
    m: &Measurement,
    split: &Split,
    (g, c): (f64, f64),
) {
    let changes: Vec<String> = steps
        .iter()
        .map(|s| format!("+{:?} -{:?} ~{:?}", s.added, s.removed, s.replaced))
        .collect();
    let last = steps.last().unwrap();
    let model = last.model.joint(Joint::Pitch);
    let got_g = match model.effect(EffectKind::Gravity) {
        Some(Effect::Gravity { g, .. }) => *g,
        _ => panic!("no gravity: {changes:?}; ends on {:?}", model.effects()),
    };
    let got_c = match model.effect(EffectKind::Coulomb) {
        Some(Effect::Coulomb { c }) => *c,
        _ => panic!("no coulomb: {changes:?}; ends on {:?}", model.effects()),
    };
    assert!(
        model.effect(EffectKind::Stribeck).is_none(),
        "{changes:?}; ends on {:?}",
        model.effects()
    );
    assert!((got_g - g).abs() <= 0.1 * g, "g = {got_g} (truth {g})");
    assert!((got_c - c).abs() <= 0.1 * c, "c = {got_c} (truth {c})");
    let floor = validation_floor(&m, &split, Joint::Pitch);
    let error = last.comparison.rmse[Joint::Pitch.index()];
    assert!(error <= 1.5 * floor, "{error} against the floor {floor}");
    eprintln!("steps {changes:?}: g {got_g:.4} c {got_c:.4}, error {error:.2e} floor {floor:.2e}");
}

#[test]
fn a_stribeck_term_fitted_before_gravity_does_not_block_gravity() {
    // The model already has Stribeck on pitch (it stood in for gravity's load); with gravity
    // in, Stribeck degenerates. Gravity must still be found, judged with Coulomb in
    // Stribeck's place, and the loop must end on gravity and Coulomb.
    let (g, c) = (1.5, 0.3);
    let mut truth = ActuatorModel::nominal();
    let pitch = truth.joint_mut(Joint::Pitch);
    pitch.set_effect(Effect::Gravity { g, p: 0.0 });
    pitch.set_effect(Effect::Coulomb { c });
    let m = measure(&truth, 30.0, 0.01);
    let split = Split::default_for(m.len());
    let data = Data::one_file(&m, &split);
    let with_stribeck = fit_data(
        &ActuatorModel::nominal(),
        &data,
        &Additions::effects(&[(EffectKind::Stribeck, Joint::Pitch)]),
    )
    .unwrap()
    .model;
    assert!(
        with_stribeck
            .joint(Joint::Pitch)
            .effect(EffectKind::Stribeck)
            .is_some()
    );
    let d = diagnose_data(&with_stribeck, &data);
    let gravity = d
        .candidates
        .iter()
        .find(|c| (c.effect, c.joint) == (EffectKind::Gravity, Joint::Pitch))
        .expect("gravity among the candidates");
    assert!(
        gravity.significant && gravity.improvement > 0.5,
        "{}",
        gravity.evidence
    );
    for &(old, simpler) in &gravity.replaced {
        assert_eq!((old, simpler), (EffectKind::Stribeck, EffectKind::Coulomb));
    }
    // No verdict says that nothing explains pitch while gravity removes most of its error.
    for v in &d.verdicts {
        assert!(
            !(v.state == VerdictState::Unexplained && v.text.contains("no candidate")),
            "{}",
            v.text
        );
    }
    let steps = workbench_loop(&with_stribeck, &data, 4, |_| {});
    assert_ends_on_gravity_and_coulomb(&steps, &m, &split, (g, c));
}

#[test]
fn a_friction_varying_slowly_with_the_angle_gets_a_suggestion_that_removes_most_of_it() {
    use twin::custom_term::{CustomTerm, TermParameter};
    // Less than one period over the joint's travel: no ripple family sees it, and it is
    // not zero on average, so Coulomb takes its mean and leaves the variation.
    let mut truth = ActuatorModel::nominal();
    let term = CustomTerm::new(
        "bearing",
        "-c * (1 + a * sin(k * th + p)) * tanh(w / 0.01)",
        vec![
            TermParameter::fixed("c", 0.3),
            TermParameter::fixed("a", 0.7),
            TermParameter::fixed("k", 8.0),
            TermParameter::fixed("p", 0.4),
        ],
    )
    .unwrap();
    truth.joint_mut(Joint::Yaw).set_custom_term(term);
    let m = measure(&truth, 30.0, 0.01);
    let split = Split::default_for(m.len());
    let data = Data::one_file(&m, &split);
    let steps = workbench_loop(&ActuatorModel::nominal(), &data, 3, |_| {});
    let last = steps.last().unwrap();
    let d = diagnose_data(&last.model, &data);
    let yaw = Joint::Yaw;
    let left = d.baseline.rmse[yaw.index()];
    let best = d
        .suggestions
        .iter()
        .filter(|s| s.joint == yaw)
        .max_by(|a, b| a.improvement.total_cmp(&b.improvement))
        .unwrap_or_else(|| panic!("no suggestion; verdicts {:?}", d.verdicts));
    eprintln!(
        "after {:?}: {} = {} ({:.0} %)",
        last.model.joint(yaw).effects(),
        best.name,
        best.expr,
        100.0 * best.improvement
    );
    assert!(
        best.improvement >= 0.5,
        "{} removes {:.0} %",
        best.expr,
        100.0 * best.improvement
    );
    // Added as the command would add it, it does what it predicted.
    let f = fit_data(
        &last.model,
        &data,
        &Additions {
            effects: Vec::new(),
            terms: vec![(yaw, best.term())],
            removals: Vec::new(),
        },
    )
    .unwrap();
    assert!(
        f.after.rmse[yaw.index()] <= 0.5 * left,
        "{} → {}; kept the start: {:?}",
        left,
        f.after.rmse[yaw.index()],
        f.kept_start
    );
}

#[test]
fn a_force_from_another_joints_motion_is_suggested_and_fitted_as_a_term_across_joints() {
    use twin::custom_term::{CustomTerm, TermParameter, TermSpec};
    // Yaw is dragged by roll's motion (a cable wrapped over both): no catalogue effect of
    // yaw's own state holds it.
    let c = 2.0;
    let mut truth = ActuatorModel::nominal();
    truth.joint_mut(Joint::Yaw).set_custom_term(
        CustomTerm::new("cable", "-c * w_roll", vec![TermParameter::fixed("c", c)]).unwrap(),
    );
    let m = measure(&truth, 30.0, 0.01);
    let split = Split::default_for(m.len());
    let data = Data::one_file(&m, &split);
    let nominal = ActuatorModel::nominal();
    let yaw = Joint::Yaw;
    let before = compare(&nominal, &m, &split).rmse[yaw.index()];
    let floor = validation_floor(&m, &split, yaw);
    assert!(
        before > 5.0 * floor,
        "the coupling shows: {before} vs {floor}"
    );
    // The sparse regression's library holds the other joints: its suggestion reads roll.
    let d = diagnose_data(&nominal, &data);
    let best = d
        .suggestions
        .iter()
        .filter(|s| s.joint == yaw)
        .max_by(|a, b| a.improvement.total_cmp(&b.improvement))
        .unwrap_or_else(|| panic!("no suggestion; verdicts {:?}", d.verdicts));
    assert!(
        best.expr.contains("_roll") && best.improvement >= 0.5,
        "{} removes {:.0} %",
        best.expr,
        100.0 * best.improvement
    );
    // Written by the engineer as they suspect it, fitted: the coupling's strength within
    // 10 %, the error down to the floor.
    let spec: TermSpec = "yaw:cable=-k*w_roll".parse().unwrap();
    let term = spec.build(&[("k".into(), 0.5)], &[]).unwrap();
    let f = fit_data(
        &nominal,
        &data,
        &Additions {
            effects: Vec::new(),
            terms: vec![(yaw, term)],
            removals: Vec::new(),
        },
    )
    .unwrap();
    let k = f.model.joint(yaw).custom_term("cable").unwrap().parameters[0].value;
    assert!((k - c).abs() <= 0.1 * c, "k = {k}, truth {c}");
    let after = f.after.rmse[yaw.index()];
    assert!(after <= 1.5 * floor, "{after} vs floor {floor}");
    // The fitted model simulates the rig with yaw reading roll's simulated motion, and agrees
    // with the recording as the fit did.
    let again = compare(&f.model, &m, &split).rmse[yaw.index()];
    eprintln!(
        "coupling: suggested {} ({:.0} %), k {k:.4} (truth {c}), yaw {before:.2e} → {after:.2e}, floor {floor:.2e}",
        best.expr,
        100.0 * best.improvement
    );
    assert!((again - after).abs() <= 0.05 * after, "{again} vs {after}");
}

/// The noise floor of `joint`'s measured positions on the validation part.
fn validation_floor(m: &Measurement, split: &Split, joint: Joint) -> f64 {
    let measured: Vec<f64> = m.positions[split.validate.clone()]
        .iter()
        .map(|q| q[joint.index()])
        .collect();
    noise_floor(&measured)
}

/// The loop's last step judged `joint` *explained*.
fn assert_explained(last: &identify::LoopStep, joint: Joint) {
    assert!(
        last.verdicts
            .iter()
            .any(|v| v.joint == joint && v.state == VerdictState::Explained),
        "{:?}",
        last.verdicts.iter().map(|v| &v.text).collect::<Vec<_>>()
    );
}

/// A saved recording of `rig bench recovery` (seed 1) and the truth it was drawn from.
fn saved_case(name: &str) -> (Measurement, ActuatorModel) {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let m = Measurement::load(&dir.join(format!("{name}.csv"))).unwrap();
    let truth = twin::model_file::load_model(&dir.join(format!("{name}.truth.toml"))).unwrap();
    (m, truth)
}

#[test]
fn the_loop_ends_on_the_model_its_verdict_judged() {
    // Gravity and load friction on pitch, 12 s at 20 ms (case 1000089). The load friction's
    // candidate, fitted from its guesses, stops at 4.4 times the truth's error; the diagnosis
    // that follows refits the same model to the truth's error and judged that refit
    // *explained*, while the loop ended on (and would write out) the candidate's fit.
    let (m, truth) = saved_case("gravity-and-load-friction");
    let split = Split::default_for(m.len());
    let data = Data::one_file(&m, &split);
    let mut refits = 0;
    let steps = workbench_loop(&ActuatorModel::nominal(), &data, 4, |event| {
        if let identify::LoopEvent::Refitted(_) = event {
            refits += 1;
        }
    });
    let pitch = Joint::Pitch;
    let last = steps.last().unwrap();
    let truth_error = compare(&truth, &m, &split).rmse[pitch.index()];
    let error = last.comparison.rmse[pitch.index()];
    assert!(
        error <= 1.5 * truth_error,
        "{error} against the truth's {truth_error} ({refits} refits)"
    );
    // Every verdict is of the step's own model, and that model gives the step's errors.
    for s in &steps {
        for v in &s.verdicts {
            let step_error = s.comparison.rmse[v.joint.index()];
            assert!(
                (v.rmse - step_error).abs() <= 1e-9 * step_error,
                "{}: verdict on {:.4e}, step at {step_error:.4e}",
                v.joint,
                v.rmse
            );
        }
    }
    let again = compare(&last.model, &m, &split).rmse[pitch.index()];
    assert!((again - error).abs() <= 1e-9 * error, "{again} vs {error}");
    assert_explained(last, pitch);
}

/// A cogging ripple (41 periods per rad) and an acceleration limit on roll, 20 s at 20 ms:
/// case 1000035 of `rig bench recovery` (seed 1), saved with `--save`; its truth lies beside it.
fn cogging_and_accel_limit() -> (Measurement, ActuatorModel) {
    saved_case("cogging-and-accel-limit")
}

#[test]
fn a_path_that_starts_on_the_wrong_effect_is_tried_again_without_it() {
    // Stribeck friction alone removes more of roll's error than either of the truth's two
    // alone; a path that takes it first ends unexplained far above the floor. Without it, the
    // loop finds the cogging, then the acceleration limit, and ends at the floor.
    let (m, truth) = cogging_and_accel_limit();
    let split = Split::default_for(m.len());
    let data = Data::one_file(&m, &split);
    let mut retries = Vec::new();
    let steps = workbench_loop(&ActuatorModel::nominal(), &data, 4, |event| {
        if let identify::LoopEvent::RetryEnded {
            joint,
            without,
            best_so_far,
            rmse_first,
            rmse_retry,
        } = event
        {
            retries.push((joint, without, best_so_far, rmse_first, rmse_retry));
        }
    });
    let roll = Joint::Roll;
    let last = steps.last().unwrap();
    assert_eq!(
        last.model.joint(roll).effect_kinds(),
        [EffectKind::Cogging, EffectKind::AccelLimit],
        "retries {retries:?}"
    );
    let truth_error = compare(&truth, &m, &split).rmse[roll.index()];
    let error = last.comparison.rmse[roll.index()];
    assert!(
        error <= 1.5 * truth_error,
        "{error} against the truth's {truth_error}"
    );
    assert_explained(last, roll);
    // The mechanism this recording is kept for: the first path did start on Stribeck. (If a
    // better ranking one day finds the truth first, this recording no longer tests the
    // retry; draw another with `rig bench recovery --verbose`, whose lines say "tried again".)
    assert!(
        retries
            .iter()
            .any(|&(j, without, kept, ..)| j == roll && without == EffectKind::Stribeck && kept),
        "{retries:?}"
    );
}

/// The fit of `effects` on `joint` added to the nominal model, on `m`'s recording.
fn nominal_with(m: &Measurement, effects: &[EffectKind], joint: Joint) -> ActuatorModel {
    let split = Split::default_for(m.len());
    let data = Data::one_file(m, &split);
    let add = Additions {
        effects: effects.iter().map(|&k| (k, joint)).collect(),
        terms: Vec::new(),
        removals: Vec::new(),
    };
    fit_data(&ActuatorModel::nominal(), &data, &add)
        .expect("the fit")
        .model
}

#[test]
fn an_elastic_joint_too_smooth_to_ring_is_named_beside_the_position_loop_it_looks_like() {
    // `rig bench recovery` case 1000025: an 8.7 Hz elastic roll joint (ζ 0.29, ρ 0.70) under
    // two sines and no steps, 30 s at 20 ms. A position loop, a delay and the elastic joint
    // each take the roll error to the floor: the recording cannot tell them apart, and the
    // verdict must say so rather than let the position loop stand as the lesson.
    let case = identify::recovery::draw_case(1000025);
    assert!(
        case.hidden
            .iter()
            .any(|(e, j)| e.kind() == EffectKind::Elastic && *j == Joint::Roll),
        "the generator no longer draws this case: {}",
        case.description
    );
    let m = &case.measurement;
    let model = nominal_with(m, &[EffectKind::PositionLoop], Joint::Roll);
    let split = Split::default_for(m.len());
    let data = Data::one_file(m, &split);
    let d = diagnose_data(&model, &data);
    let roll = d.verdicts.iter().find(|v| v.joint == Joint::Roll).unwrap();
    assert_eq!(roll.state, VerdictState::Explained, "{}", roll.text);
    assert!(
        roll.look_alikes
            .contains(&(EffectKind::PositionLoop, EffectKind::Elastic)),
        "{}",
        roll.text
    );
    assert!(
        roll.text.contains("cannot tell the two apart"),
        "{}",
        roll.text
    );
    // Named, not swapped: the elastic joint does not fit clearly better.
    let rival = d
        .reexamined
        .iter()
        .find(|r| r.rival && r.replacement == Some(EffectKind::Elastic))
        .expect("the position loop tried against the elastic joint");
    assert!(!rival.offered, "{}", rival.text);
    assert!(
        rival.cost().abs() < identify::REMOVE_BELOW,
        "{}",
        rival.text
    );
}

#[test]
fn a_delay_standing_in_for_an_elastic_joint_is_swapped_for_it() {
    // `rig bench recovery` case 1000270: a 12 Hz elastic pitch joint (ζ 0.30, ρ 0.26) under
    // the rich excitation at 10 ms. A delay fitted for its lag, as the loop's first step
    // takes: the elastic joint in the delay's place fits clearly better, and the
    // re-examination offers the swap.
    let case = identify::recovery::draw_case(1000270);
    assert!(
        case.hidden
            .iter()
            .any(|(e, j)| e.kind() == EffectKind::Elastic && *j == Joint::Pitch),
        "the generator no longer draws this case: {}",
        case.description
    );
    let m = &case.measurement;
    let model = nominal_with(m, &[EffectKind::Delay], Joint::Pitch);
    let split = Split::default_for(m.len());
    let data = Data::one_file(m, &split);
    let swaps: Vec<_> = identify::reexamine_data(&model, &data)
        .into_iter()
        .filter(|r| r.rival && r.offered)
        .collect();
    assert!(
        swaps
            .iter()
            .any(|r| r.replacement == Some(EffectKind::Elastic)
                && r.cost() < -identify::MIN_IMPROVEMENT),
        "{:?}",
        swaps.iter().map(|r| &r.text).collect::<Vec<_>>()
    );
}

/// The validation RMSE on `joint` of `model` against `m`'s recording, and of the truth's.
fn error_and_floor(
    m: &Measurement,
    model: &ActuatorModel,
    truth: &ActuatorModel,
    joint: Joint,
) -> (f64, f64) {
    let split = Split::default_for(m.len());
    let j = joint.index();
    (
        compare(model, m, &split).rmse[j],
        compare(truth, m, &split).rmse[j],
    )
}

#[test]
fn a_quantized_elastic_joint_ends_close_to_the_truths_error() {
    // `rig bench recovery` case 2000165 (seed 2): an elastic roll joint read through an
    // encoder of 1.06 mrad, noise 20 times under the step. Fitted to the cells' centres alone,
    // the parameters stayed about the rounding's r/√12 off and the run flipped cells the
    // recording does not: the loop found elastic + quantization but ended at 2.03 times the
    // truth's error, and called it *explained* (false: the bench's bar is 2).
    let case = identify::recovery::draw_case(2000165);
    let kinds: Vec<EffectKind> = case.hidden.iter().map(|(e, _)| e.kind()).collect();
    assert!(
        kinds.contains(&EffectKind::Elastic)
            && kinds.contains(&EffectKind::Quantization)
            && case.hidden.iter().all(|(_, j)| *j == Joint::Roll),
        "the generator no longer draws this case: {}",
        case.description
    );
    let m = &case.measurement;
    let split = Split::default_for(m.len());
    let data = Data::one_file(m, &split);
    let steps = workbench_loop(&ActuatorModel::nominal(), &data, 4, |_| {});
    let model = &steps.last().expect("a last step").model;
    let mut found = model.joint(Joint::Roll).effect_kinds();
    found.sort_by_key(|k| k.name());
    assert_eq!(found, [EffectKind::Elastic, EffectKind::Quantization]);
    let (error, floor) = error_and_floor(m, model, &case.truth, Joint::Roll);
    assert!(
        error <= 1.5 * floor,
        "roll error {error:.3e} against the truth's {floor:.3e}: {:?}",
        model.joint(Joint::Roll)
    );
}

#[test]
fn a_strong_ripple_of_many_periods_is_fitted_on_its_count() {
    // `rig bench recovery` case 2000170 (seed 2): cogging of 101 periods per rad on pitch,
    // strong enough that the nominal model misses by 8.5°. Its periodogram places the count
    // at 99.8, and a free run from there over the whole recording wandered to 73 periods,
    // 54 % of the error removed, and the loop took an offset first. Fitted first on short
    // horizons, the count comes out at 101.006 (the test allows 0.05).
    let case = identify::recovery::draw_case(2000170);
    let Some((Effect::Cogging { n: true_n, .. }, Joint::Pitch)) = case.hidden.first() else {
        panic!(
            "the generator no longer draws this case: {}",
            case.description
        );
    };
    let m = &case.measurement;
    let model = nominal_with(m, &[EffectKind::Cogging], Joint::Pitch);
    let Some(Effect::Cogging { n, .. }) = model.joint(Joint::Pitch).effect(EffectKind::Cogging)
    else {
        panic!("no cogging in {:?}", model.joint(Joint::Pitch));
    };
    assert!((n - true_n).abs() < 0.05, "n = {n}, truth {true_n}");
    let (error, floor) = error_and_floor(m, &model, &case.truth, Joint::Pitch);
    assert!(
        error <= 1.5 * floor,
        "pitch error {error:.3e} against the truth's {floor:.3e}"
    );
}
