//! System identification: compare the twin with a measurement, find which effect of the
//! catalogue is missing, fit it.
//!
//! - Errors are always of a **free-run** simulation (the model driven by the measured commands
//!   from the first measured pose, never corrected by the measurement), and reported on the
//!   validation part of the file (the last 30 % by default, [`Split`]).
//! - Joints are independent in the model, so every fit is per joint.
//! - Continuous parameters are fitted by Levenberg–Marquardt on the estimation part, in a
//!   transformed space that keeps them in bounds (`ln` of each positive parameter). The delay
//!   is searched on the 1 ms grid; the encoder resolution is read off the data, because the
//!   error is a step function of it.

/// Fraction of the samples used to estimate parameters; the rest validates.
pub const ESTIMATE_FRACTION: f64 = 0.7;
/// Longest delay the grid search tries.
pub const MAX_FIT_DELAY_MS: usize = 60;
/// A candidate is significant only if it removes at least this fraction of its joint's
/// validation RMSE...
pub const MIN_IMPROVEMENT: f64 = 0.10;
/// ...and lowers the joint's validation AIC by at least this much.
pub const MIN_AIC_DROP: f64 = 10.0;
/// Ranking penalty per parameter beyond the first, in fractions of error removed.
pub const PARSIMONY: f64 = 0.01;
/// An effect the model already has is offered for removal, or for its simpler form, when the
/// change raises its joint's validation RMSE by less than this fraction. It sits well below
/// [`MIN_IMPROVEMENT`], as stepwise regression's threshold to remove sits apart from its
/// threshold to enter: an effect between the two stays, so none is added and removed in turn.
pub const REMOVE_BELOW: f64 = 0.02;

mod candidate;
mod compare;
mod diagnose;
mod diagnostics;
mod excitation;
mod fit;
mod force;
pub mod json;
pub mod recovery;
mod reexamine;
mod repeat;
mod sparse;
mod suggest;
mod verdict;

// The public API, named. Each module imports its siblings by name, and the imports run one
// way: compare; fit and diagnostics on compare; candidate, suggest and reexamine on fit;
// sparse on suggest; force on diagnostics and suggest; verdict on candidate and force;
// diagnose on all of them; recovery (the benchmark) on diagnose; repeat on fit.
// Nothing reaches a sibling through these re-exports.
pub use candidate::Candidate;
pub use compare::{Comparison, Data, Split, compare, compare_data, free_run, is_idle};
pub use diagnose::{
    Diagnosis, LoopEvent, LoopStep, RETRY_GAIN, diagnose, diagnose_data, workbench_loop,
};
pub use diagnostics::{JointDiagnostics, diagnostics, diagnostics_data};
pub use excitation::standard_excitation;
pub use fit::{
    Additions, FitResult, FittedParameter, JointFit, KeptStart, NOT_DETERMINED_NOTE,
    angle_periodogram, estimate_resolution, fit, fit_data, fit_joint, refit, refit_data,
};
pub use force::{
    Alignment, ForceDiagnostics, LINES_UP_SHARE, Quantity, binned_means, force_diagnostics_data,
};
pub use reexamine::{Reexamination, reexamine_data, rival_forms, simpler_form};
pub use repeat::{
    Agreement, DISAGREE_SIGMAS, ParameterAcross, REPEAT_TOLERANCE, Repeatability, repeatability,
};
pub use sparse::SPARSE_MIN_IMPROVEMENT;
pub use suggest::Suggestion;
pub use verdict::{
    BLOCKED_CANDIDATE_SHARE, EXPLAINED_FLOOR_FACTOR, GaveWay, MAX_RELATIVE_STD_ERROR, Verdict,
    VerdictState, WHITENESS_LAGS, WHITENESS_LAGS_ALLOWED, Whiteness, gave_way, noise_floor,
};

#[cfg(test)]
mod tests {
    use super::*;
    use twin::actuator::MeasurementNoise;
    use twin::actuator::{ActuatorModel, Effect, EffectKind};
    use twin::board::HOME;
    use twin::custom_term::CustomTerm;
    use twin::joints::Joint;
    use twin::measurement::Measurement;

    fn measure(truth: &ActuatorModel, seconds: f64) -> Measurement {
        let period = 0.01;
        let commands = standard_excitation(seconds, period);
        let noise = MeasurementNoise {
            std: [1e-4, 1e-4, 2e-5, 1e-4],
            seed: 3,
        };
        Measurement::simulated(truth, HOME, commands, period, Some(&noise))
    }

    fn hidden(effect: Effect, joint: Joint) -> ActuatorModel {
        let mut m = ActuatorModel::nominal();
        m.joint_mut(joint).set_effect(effect);
        m
    }

    fn check_found(effect: Effect, joint: Joint) -> (Candidate, Measurement) {
        check_found_over(ActuatorModel::nominal(), effect, joint)
    }

    /// [`check_found`], with every parameter within `tolerance` of the truth, and the joint
    /// *explained* once the candidate is in.
    fn check_found_and_explained(effect: Effect, joint: Joint, tolerance: f64) {
        let (top, m) = check_found(effect, joint);
        for ((name, got), want) in top.params.iter().zip(effect.parameters()) {
            assert!(
                (got - want).abs() <= tolerance * want.abs(),
                "{name}: fitted {got}, truth {want}"
            );
        }
        let after = diagnose(&top.model, &m, &Split::default_for(m.len()));
        let verdict = after.verdicts.iter().find(|v| v.joint == joint).unwrap();
        assert_eq!(verdict.state, VerdictState::Explained, "{}", verdict.text);
    }

    /// The effect hidden in a rig whose model already holds what `known` holds.
    fn check_found_over(
        known: ActuatorModel,
        effect: Effect,
        joint: Joint,
    ) -> (Candidate, Measurement) {
        let mut truth = known.clone();
        truth.joint_mut(joint).set_effect(effect);
        let m = measure(&truth, 30.0);
        let split = Split::default_for(m.len());
        let d = diagnose(&known, &m, &split);
        let top = &d.candidates[0];
        let listing: Vec<String> = d
            .candidates
            .iter()
            .take(4)
            .map(|c| {
                format!(
                    "{}:{} {:.3} {}",
                    c.effect, c.joint, c.improvement, c.significant
                )
            })
            .collect();
        assert_eq!(
            (top.effect, top.joint),
            (effect.kind(), joint),
            "ranking: {listing:?}"
        );
        assert!(top.significant, "{}", top.evidence);
        // Significant implies plausible, with every standard error below its value.
        for c in &d.candidates {
            assert!(!c.significant || c.plausible(), "{}", c.evidence);
        }
        for (name, se) in top.std_errors.iter().filter(|(n, _)| !n.ends_with(".p")) {
            let p = top.parameters.iter().find(|p| &p.name == name).unwrap();
            assert!(*se <= p.value.abs(), "{name}: {} ± {se}", p.value);
        }
        let verdict = d.verdicts.iter().find(|v| v.joint == joint).unwrap();
        assert_eq!(verdict.state, VerdictState::Missing, "{}", verdict.text);
        let true_rmse = compare(&truth, &m, &split).rmse[joint.index()];
        // On a clean encoder grid the truth's error is the noise alone, and a fitted model a
        // standard error away from it flips some samples a whole step: within 2 of the
        // truth's error there (the recovery bench's standard), 1.5 elsewhere. (A fit on the
        // rounded run met 1.5 only because LM could not move from its start, the truth's
        // base, and reported standard errors of 4e-7.)
        let within = if effect.kind() == EffectKind::Quantization {
            2.0
        } else {
            1.5
        };
        assert!(
            top.comparison.rmse[joint.index()] <= within * true_rmse.max(1e-12),
            "{} vs true {}",
            top.comparison.rmse[joint.index()],
            true_rmse
        );
        for ((name, got), want) in top.params.iter().zip(effect.parameters()) {
            let error = if name == "p" {
                // A phase: compared on the circle.
                let d = (got - want).rem_euclid(std::f64::consts::TAU);
                d.min(std::f64::consts::TAU - d)
            } else {
                (got - want).abs()
            };
            let tolerance = match name.as_str() {
                "n" => 0.02 * want,
                // A phase of 0 has no relative tolerance: 0.02 rad is 1 % of a turn.
                "p" => (0.15 * want.abs()).max(0.02),
                _ => 0.15 * want.abs(),
            };
            assert!(error <= tolerance, "{name}: fitted {got}, truth {want}");
        }
        (top.clone(), m)
    }

    #[test]
    fn finds_a_hidden_coulomb_friction() {
        check_found(Effect::Coulomb { c: 0.35 }, Joint::Yaw);
    }

    #[test]
    fn finds_a_hidden_delay() {
        check_found(Effect::Delay { d: 0.018 }, Joint::Pitch);
    }

    #[test]
    fn finds_a_hidden_gravity_load() {
        check_found(Effect::Gravity { g: 1.5, p: 0.0 }, Joint::Pitch);
    }

    #[test]
    fn finds_a_hidden_gravity_load_with_its_angle_offset() {
        check_found(Effect::Gravity { g: 2.0, p: 0.3 }, Joint::Yaw);
    }

    #[test]
    fn finds_a_hidden_load_friction_on_a_joint_with_gravity() {
        let known = hidden(Effect::Gravity { g: 1.5, p: 0.0 }, Joint::Pitch);
        check_found_over(known, Effect::LoadFriction { mu: 0.5 }, Joint::Pitch);
    }

    #[test]
    fn finds_a_hidden_quadratic_drag() {
        check_found(Effect::Drag { cd: 1.5 }, Joint::Yaw);
    }

    #[test]
    fn finds_a_hidden_speed_ceiling() {
        check_found(Effect::Saturation { v: 1.0 }, Joint::Roll);
    }

    #[test]
    fn finds_a_hidden_drive_offset() {
        check_found(Effect::Offset { o: 0.15 }, Joint::Yaw);
    }

    #[test]
    fn finds_a_hidden_cogging_ripple_and_its_period() {
        check_found(
            Effect::Cogging {
                m: 3.0,
                n: 24.0,
                p: 1.0,
            },
            Joint::Roll,
        );
    }

    #[test]
    fn finds_a_hidden_position_loop() {
        check_found(Effect::PositionLoop { kp: 20.0 }, Joint::Pitch);
    }

    #[test]
    fn finds_a_hidden_backlash() {
        check_found(Effect::Backlash { b: 0.0008 }, Joint::Insertion);
    }

    #[test]
    fn finds_a_hidden_encoder_resolution() {
        check_found(Effect::Quantization { r: 0.0015 }, Joint::Roll);
    }

    #[test]
    fn finds_a_hidden_stribeck_breakaway() {
        check_found(Effect::Stribeck { s: 1.2, vs: 0.04 }, Joint::Yaw);
    }

    #[test]
    fn finds_a_hidden_elastic_transmission() {
        check_found_and_explained(
            Effect::Elastic {
                f: 12.0,
                zeta: 0.1,
                rho: 0.5,
            },
            Joint::Yaw,
            0.10,
        );
    }

    #[test]
    fn a_motor_side_encoder_measures_the_spring_the_load_side_leaves_open() {
        // A stiff transmission (15 Hz) under motion far slower than it: the load side shows
        // the spring only as a slightly slower servo, the motor side shows its deflection.
        let truth_effect = Effect::Elastic {
            f: 15.0,
            zeta: 0.2,
            rho: 1.0,
        };
        let truth = hidden(truth_effect, Joint::Yaw);
        let period = 0.01;
        let commands: Vec<[f64; 4]> = (0..3000)
            .map(|i| {
                let t = i as f64 * period;
                [0.0, 0.3 * (0.6 * t).cos() + 0.3 * (1.6 * t).cos(), 0.0, 0.0]
            })
            .collect();
        let noise = MeasurementNoise {
            std: [1e-4; 4],
            seed: 3,
        };
        let both = Measurement::simulated_with_motor(&truth, HOME, commands, period, Some(&noise));
        let mut load_only = both.clone();
        load_only.motor = Default::default();
        let split = Split::default_for(both.len());
        let add = [(EffectKind::Elastic, Joint::Yaw)];
        let elastic = |r: &FitResult| -> Vec<FittedParameter> {
            r.parameters[Joint::Yaw.index()]
                .iter()
                .filter(|p| p.name.starts_with("elastic."))
                .cloned()
                .collect()
        };
        let with = fit(&ActuatorModel::nominal(), &both, &split, &add).unwrap();
        let found = elastic(&with);
        assert_eq!(found.len(), 3, "{:?}", with.kept_start);
        assert!(found.iter().all(FittedParameter::is_resolved), "{found:?}");
        let f = found.iter().find(|p| p.name == "elastic.f").unwrap();
        assert!((f.value - 15.0).abs() <= 0.05 * 15.0, "{f}");
        // Each side's error is the encoder's noise.
        let motor = with.after.motor_rmse[Joint::Yaw.index()].expect("a motor side");
        assert!(
            motor < 1.2e-4 && with.after.rmse[Joint::Yaw.index()] < 1.2e-4,
            "{motor}"
        );
        // Without the motor side the same fit says what it could not tell.
        let without = fit(&ActuatorModel::nominal(), &load_only, &split, &add).unwrap();
        assert!(without.after.motor_rmse.iter().all(Option::is_none));
        let unresolved: Vec<String> = elastic(&without)
            .iter()
            .filter(|p| !p.is_resolved())
            .map(|p| p.to_string())
            .collect();
        let kept_start = without.kept_start.iter().any(|k| k.joint == Joint::Yaw);
        assert!(
            kept_start || !unresolved.is_empty(),
            "{:?}",
            elastic(&without)
        );
        assert!(
            unresolved
                .iter()
                .all(|p| p.contains("not resolved") || p.contains("not determined")),
            "{unresolved:?}"
        );
    }

    #[test]
    fn finds_a_hidden_hysteresis() {
        check_found_and_explained(Effect::Hysteresis { c: 0.4, x0: 0.003 }, Joint::Yaw, 0.10);
    }

    #[test]
    fn finds_a_hidden_acceleration_limit() {
        check_found(Effect::AccelLimit { a: 6.0 }, Joint::Roll);
    }

    #[test]
    fn nothing_hidden_means_nothing_significant() {
        let m = measure(&ActuatorModel::nominal(), 30.0);
        let d = diagnose(&ActuatorModel::nominal(), &m, &Split::default_for(m.len()));
        let significant: Vec<String> = d
            .candidates
            .iter()
            .filter(|c| c.significant)
            .map(|c| c.evidence.clone())
            .collect();
        assert!(significant.is_empty(), "{significant:?}");
        // And the verdict says so in its own words: at the noise floor, white.
        assert_eq!(d.verdicts.len(), 4);
        for v in &d.verdicts {
            assert_eq!(v.state, VerdictState::Explained, "{}", v.text);
            assert!(v.noise_floor > 0.0);
        }
    }

    #[test]
    fn a_force_the_catalogue_lacks_leaves_the_joint_unexplained() {
        // Dry friction whose strength varies with the angle (40 periods per radian, zero on
        // average: a bearing with a fault, not a friction the catalogue has): the catalogue's
        // best candidate cannot take it, and the verdict after adding it must be
        // "unexplained", with the right term suggested.
        let term = CustomTerm::new(
            "angle_friction",
            "-c * sin(40 * th) * tanh(w / 0.01)",
            vec![twin::custom_term::TermParameter::free("c", 0.4)],
        )
        .unwrap();
        let mut truth = ActuatorModel::nominal();
        truth.joint_mut(Joint::Yaw).set_custom_term(term);
        let m = measure(&truth, 30.0);
        let split = Split::default_for(m.len());
        let data = Data::one_file(&m, &split);
        let first = diagnose_data(&ActuatorModel::nominal(), &data);
        let yaw = |d: &Diagnosis| {
            d.verdicts
                .iter()
                .find(|v| v.joint == Joint::Yaw)
                .expect("yaw present")
                .clone()
        };
        assert_ne!(
            yaw(&first).state,
            VerdictState::Explained,
            "{}",
            yaw(&first).text
        );
        let best = first
            .candidates
            .iter()
            .find(|c| c.joint == Joint::Yaw)
            .expect("a candidate on yaw");
        let after = diagnose_data(&best.model, &data);
        let v = yaw(&after);
        assert_eq!(v.state, VerdictState::Unexplained, "{}", v.text);
        assert!(v.rmse > EXPLAINED_FLOOR_FACTOR * v.noise_floor || !v.whiteness.is_white());
        // Its force error lines up with the angle once the direction of motion is taken out,
        // and the verdict says so.
        let force = after.forces.iter().find(|f| f.joint == Joint::Yaw).unwrap();
        assert_eq!(
            force.lined_up().first().map(|a| a.quantity),
            Some(Quantity::AngleWithDirection),
            "{}",
            force.summary()
        );
        assert!(
            v.text.contains("angle, with the direction of motion"),
            "{}",
            v.text
        );
        // The other joints have nothing hidden.
        for v in after.verdicts.iter().filter(|v| v.joint != Joint::Yaw) {
            assert_eq!(v.state, VerdictState::Explained, "{}", v.text);
        }
        // The top suggestion for yaw, added as a custom term and fitted, takes at least half
        // of what is left.
        let top_suggestion = after
            .suggestions
            .iter()
            .find(|s| s.joint == Joint::Yaw)
            .expect("a suggestion for yaw");
        assert_eq!(
            top_suggestion.name, "angle_friction",
            "{:?}",
            after.suggestions
        );
        assert!(top_suggestion.text.contains("varies with the angle"));
        let fitted = fit_data(
            &after.baseline_model,
            &data,
            &Additions {
                effects: Vec::new(),
                terms: vec![(Joint::Yaw, top_suggestion.term())],
                removals: Vec::new(),
            },
        )
        .unwrap();
        let left = fitted.after.rmse[Joint::Yaw.index()];
        assert!(
            left <= 0.5 * v.rmse,
            "{} → {left} with {}",
            v.rmse,
            top_suggestion.expr
        );
        // The JSON keys scripts read.
        let j = json::diagnosis(&after);
        assert_eq!(
            j["verdict"]["yaw"]["state"],
            v.state.name(),
            "{}",
            j["verdict"]
        );
        assert_eq!(j["verdict"]["pitch"]["state"], "explained");
        assert!(j["verdict"]["yaw"]["noise_floor"].as_f64().unwrap() > 0.0);
        assert_eq!(j["verdict"]["yaw"]["text"], v.text.as_str());
        let s0 = &j["suggestions"][0];
        assert_eq!(s0["joint"], "yaw");
        assert!(s0["expr"].is_string() && s0["params"]["a"].is_f64());
        assert!(s0["improvement"].as_f64().unwrap() > 0.0);
        // The effect the model has is tested again.
        let r0 = &j["reexamined"][0];
        assert_eq!(r0["joint"], "yaw", "{}", j["reexamined"]);
        assert_eq!(r0["effect"], best.effect.name());
        assert!(r0["action"] == "remove" || r0["action"] == "simplify");
        assert!(r0["offered"].is_boolean() && r0["rmse_after"].is_f64());
        for c in j["candidates"].as_array().unwrap() {
            assert!(c["plausible"].is_boolean());
            assert!(c["std_errors"].is_object());
            assert!(!c["significant"].as_bool().unwrap() || c["plausible"].as_bool().unwrap());
        }
    }

    #[test]
    fn the_noise_floor_is_read_off_the_measurement() {
        // White noise of σ on a smooth motion: the floor is σ, the motion left out.
        let noise = MeasurementNoise {
            std: [3e-4, 3e-4, 3e-4, 3e-4],
            seed: 11,
        };
        let m = Measurement::simulated(
            &ActuatorModel::nominal(),
            HOME,
            standard_excitation(30.0, 0.01),
            0.01,
            Some(&noise),
        );
        let pitch: Vec<f64> = m.positions.iter().map(|q| q[0]).collect();
        let floor = noise_floor(&pitch);
        assert!((floor - 3e-4).abs() < 0.15 * 3e-4, "{floor}");
        // An encoder's rounding alone: its step over √12.
        let coarse = hidden(Effect::Quantization { r: 0.002 }, Joint::Roll);
        let m = Measurement::simulated(&coarse, HOME, standard_excitation(30.0, 0.01), 0.01, None);
        let rounded: Vec<f64> = m.positions.iter().map(|q| q[3]).collect();
        let floor = noise_floor(&rounded);
        assert!(
            (floor - 0.002 / 12f64.sqrt()).abs() < 0.1 * 0.002 / 12f64.sqrt(),
            "{floor}"
        );
        // The same grid with noise on top: a model that knows the grid leaves the noise, not
        // the rounding.
        let noise = MeasurementNoise {
            std: [1e-4; 4],
            seed: 5,
        };
        let m = Measurement::simulated(
            &coarse,
            HOME,
            standard_excitation(30.0, 0.01),
            0.01,
            Some(&noise),
        );
        let noisy: Vec<f64> = m.positions.iter().map(|q| q[3]).collect();
        let floor = noise_floor(&noisy);
        assert!((floor - 1e-4).abs() < 0.2 * 1e-4, "{floor}");
    }

    #[test]
    fn two_hidden_effects_are_found_one_after_the_other() {
        let mut truth = ActuatorModel::nominal();
        truth
            .joint_mut(Joint::Yaw)
            .set_effect(Effect::Coulomb { c: 0.4 });
        truth
            .joint_mut(Joint::Pitch)
            .set_effect(Effect::Delay { d: 0.015 });
        let m = measure(&truth, 30.0);
        let split = Split::default_for(m.len());
        let total = |c: &Comparison| c.tip_rmse_mm;
        let mut model = ActuatorModel::nominal();
        let mut errors = vec![total(&compare(&refit(&model, &m, &split), &m, &split))];
        let mut found = Vec::new();
        for _ in 0..2 {
            let d = diagnose(&model, &m, &split);
            let top = d.candidates[0].clone();
            assert!(top.significant, "{}", top.evidence);
            found.push((top.effect, top.joint));
            model = fit(&model, &m, &split, &[(top.effect, top.joint)])
                .unwrap()
                .model;
            errors.push(total(&compare(&model, &m, &split)));
        }
        found.sort();
        assert_eq!(
            found,
            vec![
                (EffectKind::Delay, Joint::Pitch),
                (EffectKind::Coulomb, Joint::Yaw)
            ]
        );
        assert!(
            errors[1] < errors[0] && errors[2] < errors[1],
            "tip error by revision: {errors:?} mm"
        );
        // With both in, nothing more is significant.
        let d = diagnose(&model, &m, &split);
        assert!(
            d.candidates.iter().all(|c| !c.significant),
            "{:?}",
            d.candidates[0].evidence
        );
    }

    #[test]
    fn the_loop_replaces_a_stribeck_term_fitted_while_gravity_was_missing_by_coulomb() {
        // The rig's pitch has gravity and dry friction. An engineer who added a Stribeck term
        // before gravity was in the model has a term that did gravity's work in part.
        let mut truth = hidden(Effect::Gravity { g: 1.5, p: 0.0 }, Joint::Pitch);
        truth
            .joint_mut(Joint::Pitch)
            .set_effect(Effect::Coulomb { c: 0.3 });
        let m = measure(&truth, 30.0);
        let split = Split::default_for(m.len());
        let data = Data::one_file(&m, &split);
        let early = fit(
            &ActuatorModel::nominal(),
            &m,
            &split,
            &[(EffectKind::Stribeck, Joint::Pitch)],
        )
        .unwrap()
        .model;
        assert!(
            early
                .joint(Joint::Pitch)
                .effect(EffectKind::Stribeck)
                .is_some()
        );
        let steps = workbench_loop(&early, &data, 3, |_| {});
        let changes: Vec<String> = steps
            .iter()
            .map(|s| format!("{:?} -{:?}", s.added, s.removed))
            .collect();
        let pitch = steps.last().unwrap().model.joint(Joint::Pitch).clone();
        assert!(
            pitch.effect(EffectKind::Gravity).is_some()
                && pitch.effect(EffectKind::Coulomb).is_some()
                && pitch.effect(EffectKind::Stribeck).is_none(),
            "steps {changes:?}; ends on {:?}",
            pitch.effects()
        );
        // Stribeck was replaced by Coulomb, not dropped and Coulomb found again.
        assert!(
            steps
                .iter()
                .any(|s| s.removed == Some((EffectKind::Stribeck, Joint::Pitch))
                    && s.added == Some((EffectKind::Coulomb, Joint::Pitch))),
            "{changes:?}"
        );
        // What the loop ends on is as good as the truth, and what it kept earns its place.
        let last = steps.last().unwrap();
        let true_rmse = compare(&truth, &m, &split).rmse[Joint::Pitch.index()];
        assert!(
            last.comparison.rmse[Joint::Pitch.index()] <= 1.5 * true_rmse,
            "{} vs true {true_rmse}",
            last.comparison.rmse[Joint::Pitch.index()]
        );
        let again = reexamine_data(&last.model, &data);
        assert!(!again.is_empty());
        for r in &again {
            assert!(!r.offered, "{}", r.text);
            assert!(r.cost() >= REMOVE_BELOW, "{}", r.text);
        }
    }

    #[test]
    fn a_missing_force_shows_against_the_quantity_it_depends_on() {
        // Roll has a ripple in its angle, pitch a dry friction; yaw and insertion are as
        // modelled.
        let mut truth = hidden(
            Effect::Cogging {
                m: 3.0,
                n: 24.0,
                p: 1.0,
            },
            Joint::Roll,
        );
        truth
            .joint_mut(Joint::Pitch)
            .set_effect(Effect::Coulomb { c: 0.4 });
        let m = measure(&truth, 30.0);
        let split = Split::default_for(m.len());
        let data = Data::one_file(&m, &split);
        let forces = force_diagnostics_data(&ActuatorModel::nominal(), &data);
        let of = |j: Joint| forces.iter().find(|f| f.joint == j).unwrap();
        let strongest = |j: Joint| of(j).lined_up().first().map(|a| a.quantity);
        assert_eq!(
            strongest(Joint::Roll),
            Some(Quantity::Angle),
            "{}",
            of(Joint::Roll).summary()
        );
        // A joint that tracks its velocity command shows a friction against the command as
        // well; the velocity must be among what it lines up with, the angle not.
        let pitch: Vec<Quantity> = of(Joint::Pitch)
            .lined_up()
            .iter()
            .map(|a| a.quantity)
            .collect();
        assert!(
            pitch.contains(&Quantity::Velocity) && !pitch.contains(&Quantity::Angle),
            "{}",
            of(Joint::Pitch).summary()
        );
        for j in [Joint::Yaw, Joint::Insertion] {
            assert!(of(j).lined_up().is_empty(), "{j}: {}", of(j).summary());
        }
        // Under the true model nothing lines up anywhere, and the error is no longer
        // correlated with the command beyond chance at most lags.
        for f in force_diagnostics_data(&truth, &data) {
            assert!(f.lined_up().is_empty(), "{}: {}", f.joint, f.summary());
            let outside = f
                .command_cross
                .iter()
                .filter(|(_, r)| r.abs() > f.band)
                .count();
            assert!(
                outside <= f.command_cross.len() / 10,
                "{}: {outside} lags outside",
                f.joint
            );
        }
    }

    #[test]
    fn a_custom_term_written_as_coulomb_fits_like_coulomb() {
        use twin::custom_term::{CustomTerm, TermParameter};
        let truth = hidden(Effect::Coulomb { c: 0.35 }, Joint::Yaw);
        let m = measure(&truth, 20.0);
        let split = Split::default_for(m.len());
        let data = Data::one_file(&m, &split);
        let catalogue = fit_data(
            &ActuatorModel::nominal(),
            &data,
            &Additions::effects(&[(EffectKind::Coulomb, Joint::Yaw)]),
        )
        .unwrap();
        let term = CustomTerm::new(
            "dry",
            "-c * tanh(w / 0.01)",
            vec![TermParameter::free("c", 0.05)],
        )
        .unwrap();
        let custom = fit_data(
            &ActuatorModel::nominal(),
            &data,
            &Additions {
                effects: Vec::new(),
                terms: vec![(Joint::Yaw, term)],
                removals: Vec::new(),
            },
        )
        .unwrap();
        let c_catalogue = catalogue
            .model
            .joint(Joint::Yaw)
            .effect(EffectKind::Coulomb)
            .unwrap()
            .parameters()[0];
        let yaw = custom.model.joint(Joint::Yaw);
        let c_custom = yaw
            .custom_term("dry")
            .unwrap()
            .parameter("c")
            .unwrap()
            .value;
        let relative = |a: f64, b: f64| (a - b).abs() / b.abs();
        assert!(
            relative(c_custom, c_catalogue) < 1e-6,
            "c: {c_custom} vs {c_catalogue}"
        );
        let (k, tau) = (
            catalogue.model.joint(Joint::Yaw).k,
            catalogue.model.joint(Joint::Yaw).tau,
        );
        assert!(relative(yaw.k, k) < 1e-6 && relative(yaw.tau, tau) < 1e-6);
        let e = |f: &FitResult| f.after.rmse[Joint::Yaw.index()];
        assert!(
            relative(e(&custom), e(&catalogue)) < 1e-6,
            "{} vs {}",
            e(&custom),
            e(&catalogue)
        );
        // Its parameter comes out with a standard error, named after the term.
        assert!(
            custom.parameters[Joint::Yaw.index()]
                .iter()
                .any(|p| p.name == "custom.dry.c"
                    && p.std_error > 0.0
                    && p.std_error < 0.1 * p.value)
        );
    }

    #[test]
    fn a_parameter_the_data_cannot_determine_is_reported_as_such() {
        use twin::custom_term::{CustomTerm, TermParameter};
        // A limit the motion never reaches: the data says nothing about D (the fit's
        // curvature along D is flat). Its value is still reported, with no number for its
        // uncertainty.
        let truth = hidden(Effect::Coulomb { c: 0.35 }, Joint::Yaw);
        let m = measure(&truth, 10.0);
        let split = Split::default_for(m.len());
        let term = CustomTerm::new(
            "limit",
            "max(min(D, 0.001 * (r - th)), -D)",
            vec![TermParameter::free("D", 1000.0)],
        )
        .unwrap();
        let f = fit_data(
            &ActuatorModel::nominal(),
            &Data::one_file(&m, &split),
            &Additions {
                effects: vec![(EffectKind::Coulomb, Joint::Yaw)],
                terms: vec![(Joint::Yaw, term)],
                removals: Vec::new(),
            },
        )
        .unwrap();
        let yaw = &f.parameters[Joint::Yaw.index()];
        let names: Vec<&str> = yaw.iter().map(|p| p.name.as_str()).collect();
        assert!(
            names.contains(&"coulomb.c") && names.contains(&"custom.limit.D"),
            "{names:?}"
        );
        // Only the limit is undetermined: the data pins Coulomb's strength as before, so it
        // keeps a standard error of its own.
        let d = yaw.iter().find(|p| p.name == "custom.limit.D").unwrap();
        assert!(!d.is_determined(), "{d:?}");
        assert_eq!(d.value, 1000.0);
        let c = yaw.iter().find(|p| p.name == "coulomb.c").unwrap();
        assert!(c.is_determined(), "{c:?}");
        assert!((c.value - 0.35).abs() < 0.035, "{c:?}");
        let v = json::fit_result(&f);
        let d_at = names.iter().position(|n| *n == "custom.limit.D").unwrap();
        assert!(v["parameters"]["yaw"][d_at]["std_error"].is_null(), "{v}");
        assert!(v["parameters"]["yaw"][d_at]["value"].is_f64());
    }

    #[test]
    fn parameters_only_the_product_of_which_counts_are_not_determined() {
        use twin::custom_term::{TermSpec, parse_assignment};
        // `-k1*k2*w`: the data fixes k1·k2 and nothing else, so neither is determined (an
        // uncertainty of 0 would claim both are known exactly); Coulomb's strength is.
        let truth = hidden(Effect::Coulomb { c: 0.3 }, Joint::Yaw);
        let m = measure(&truth, 10.0);
        let split = Split::default_for(m.len());
        let spec: TermSpec = "yaw:visc=-k1*k2*w".parse().unwrap();
        let starts = vec![
            parse_assignment("k1=1").unwrap(),
            parse_assignment("k2=0.5").unwrap(),
        ];
        let term = spec.build(&starts, &[]).unwrap();
        let f = fit_data(
            &ActuatorModel::nominal(),
            &Data::one_file(&m, &split),
            &Additions {
                effects: vec![(EffectKind::Coulomb, Joint::Yaw)],
                terms: vec![(Joint::Yaw, term)],
                removals: Vec::new(),
            },
        )
        .unwrap();
        // (A joint only refitted may keep its start, where the refit is no better on
        // validation; yaw, with the additions, must not.)
        assert!(
            f.kept_start.iter().all(|k| k.joint != Joint::Yaw),
            "{:?}",
            f.kept_start
        );
        let yaw = &f.parameters[Joint::Yaw.index()];
        let find = |n: &str| yaw.iter().find(|p| p.name == n).unwrap();
        assert!(!find("custom.visc.k1").is_determined(), "{yaw:?}");
        assert!(!find("custom.visc.k2").is_determined(), "{yaw:?}");
        assert!(find("coulomb.c").is_determined(), "{yaw:?}");
        assert!(
            find("custom.visc.k1")
                .to_string()
                .contains("not determined"),
            "{yaw:?}"
        );
    }

    #[test]
    fn json_has_the_documented_shape() {
        let truth = hidden(Effect::Coulomb { c: 0.3 }, Joint::Yaw);
        let m = measure(&truth, 10.0);
        let split = Split::default_for(m.len());
        let f = fit(
            &ActuatorModel::nominal(),
            &m,
            &split,
            &[(EffectKind::Coulomb, Joint::Yaw)],
        )
        .unwrap();
        let v = json::fit_result(&f);
        assert!(
            v["before"]["rmse"]["yaw"].as_f64().unwrap()
                > v["after"]["rmse"]["yaw"].as_f64().unwrap()
        );
        assert!(v["after"]["tip_rmse_mm"].is_f64());
        let c = v["model"]["yaw"]["effects"]["coulomb"]["c"]
            .as_f64()
            .unwrap();
        assert!((c - 0.3).abs() < 0.05, "{c}");
        assert!(
            v["model"]["pitch"]["effects"]
                .as_object()
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn the_resolution_is_read_off_the_data() {
        let values: Vec<f64> = (0..2000)
            .map(|i| 0.0015 * ((i as f64 * 0.37).sin() * 200.0).round())
            .collect();
        let r = estimate_resolution(&values);
        assert!((r - 0.0015).abs() < 0.0015 * 0.01, "{r}");
    }

    /// Grids from fine to coarse against a sample's change (a joint crossing a step every ten
    /// samples to three steps a sample, over 30 to 3000 steps), with noise up to an eighth of
    /// the step on top, the grid's origin anywhere:
    /// the step is found to 0.1 % (at most 2 of 60 not found, and none found wrong), never a
    /// fraction or a multiple of it; smooth data keeps no credible grid (the noise floor stays
    /// the noise).
    #[test]
    fn the_resolution_is_read_off_grids_fine_and_coarse() {
        let mut draw = recovery::Draw::new(77);
        let mut wrong = Vec::new();
        for case in 0..60 {
            let r = draw.log(1e-5, 1e-2);
            // The changes' spread from a tenth of the step to three steps.
            let per_sample = r * draw.log(0.1, 3.0);
            let noise = r * draw.range(0.0, 0.125);
            let origin = r * draw.unit();
            // Positions over 30 to 3000 steps; the faster sine sets the speed.
            let amplitude = draw.log(30.0, 3000.0) * r / 3.0;
            let f2 = per_sample / (0.01 * std::f64::consts::TAU * amplitude);
            let f1 = f2 * draw.range(0.05, 0.5);
            let mut noise_source = twin::noise::NoiseSource::new(case);
            let values: Vec<f64> = (0..2000)
                .map(|i| {
                    let t = i as f64 * 0.01;
                    let q = amplitude
                        * ((std::f64::consts::TAU * f1 * t).sin()
                            + 0.5 * (std::f64::consts::TAU * f2 * t).sin());
                    origin + r * ((q - origin) / r).round() + noise * noise_source.gaussian()
                })
                .collect();
            let found = estimate_resolution(&values);
            if (found / r - 1.0).abs() > 1e-3 {
                let claimed = fit::grid_coherence(&values, found);
                wrong.push((case, r, per_sample / r, noise / r, found / r, claimed));
            }
        }
        // A joint creeping at an even speed across a step every ten samples has changes of
        // the same size at every lag, multiples of many steps: it may go unfound, never
        // found wrong (a step it returns holds too few positions to be taken as a grid).
        let missed = wrong.iter().filter(|w| w.5 < 0.3).count();
        assert!(
            missed <= 2 && missed == wrong.len(),
            "(case, r, changes/r, noise/r, found/r, coherence): {wrong:?}"
        );
        // Smooth positions with noise: no grid, so the floor is the noise.
        for seed in 0..10 {
            let mut noise_source = twin::noise::NoiseSource::new(100 + seed);
            let values: Vec<f64> = (0..2000)
                .map(|i| {
                    let t = i as f64 * 0.01;
                    0.3 * (t * 0.7 + seed as f64).sin() + 1e-4 * noise_source.gaussian()
                })
                .collect();
            let floor = noise_floor(&values);
            assert!((floor / 1e-4 - 1.0).abs() < 0.2, "seed {seed}: {floor}");
        }
    }
}
