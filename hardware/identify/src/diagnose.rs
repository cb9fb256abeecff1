//! Which effect of the catalogue is missing: every candidate fitted on every joint, ranked by
//! the validation error it removes, with its evidence.

use crate::candidate::Candidate;
use crate::compare::{Comparison, Data, Split, compare_data};
use crate::diagnostics::{JointDiagnostics, correlation, diagnostics_data};
use crate::fit::{
    JointData, JointFit, POSITION_SERVO_COMPANIONS, add_and_fit, add_and_fit_together, aic,
    angle_periodogram, fit_position_servo, free_parameters, refit_data,
};
use crate::force::{ForceDiagnostics, force_diagnostics_with};
use crate::reexamine::{Reexamination, reexamine_against, reexamine_data, simpler_form};
use crate::sparse::sparse_suggestions;
use crate::suggest::{SUGGESTIONS_PER_JOINT, Suggestion, suggest_for_joint};
use crate::verdict::{Verdict, VerdictState, gave_way, implausibility, noise_floor, verdict};
use crate::{MIN_AIC_DROP, MIN_IMPROVEMENT, PARSIMONY, REMOVE_BELOW};
use twin::actuator::{ActuatorModel, EffectKind};
use twin::joints::Joint;
use twin::measurement::Measurement;

#[derive(Clone, Debug)]
pub struct Diagnosis {
    /// The input model with every joint's parameters refitted: the best model without
    /// anything added.
    pub baseline_model: ActuatorModel,
    pub baseline: Comparison,
    /// Best first.
    pub candidates: Vec<Candidate>,
    /// Per joint present, what can be said of it under the model as given.
    pub verdicts: Vec<Verdict>,
    /// Terms of the engineer's own that would take error out of a joint the model does not
    /// explain, best first.
    pub suggestions: Vec<Suggestion>,
    /// Every effect the model already has, tested again (see [`reexamine_data`]).
    pub reexamined: Vec<Reexamination>,
    /// Per joint present, where the baseline's force error lines up (see [`ForceDiagnostics`]).
    pub forces: Vec<ForceDiagnostics>,
}

/// Tries every (effect, joint) of the catalogue the model lacks, refits, and ranks them by
/// how much of the joint's validation error they remove.
pub fn diagnose(model: &ActuatorModel, m: &Measurement, split: &Split) -> Diagnosis {
    diagnose_data(model, &Data::one_file(m, split))
}

/// [`diagnose`] on any [`Data`]: candidates on the joints the data holds.
pub fn diagnose_data(model: &ActuatorModel, data: &Data<'_>) -> Diagnosis {
    let mut baseline_model = refit_data(model, data);
    let mut baseline = compare_data(&baseline_model, data);
    // A refit can land where the estimation data is fitted and the validation run is worse,
    // or diverges; then the joint keeps the model as it was given.
    let given = compare_data(model, data);
    let mut kept = false;
    for j in data.joints() {
        let i = j.index();
        if !(baseline.rmse[i] <= given.rmse[i]) && given.rmse[i].is_finite() {
            baseline_model.joints[i] = model.joints[i].clone();
            kept = true;
        }
    }
    if kept {
        baseline = compare_data(&baseline_model, data);
    }
    let diags = diagnostics_data(&baseline_model, data);
    let diags = &diags;
    let n_val = data.validate_range.len();
    // Per joint, on its own thread: the candidates, and the noise floor of its measurement.
    let per_joint: Vec<(Vec<Candidate>, f64)> = std::thread::scope(|scope| {
        let handles: Vec<_> = data
            .joints()
            .map(|joint| {
                let base = baseline_model.joint(joint).clone();
                let baseline_model = &baseline_model;
                let baseline = &baseline;
                scope.spawn(move || {
                    let jd = JointData::new(data, joint);
                    let base_rss = jd.validation_rss(&base);
                    let base_aic = aic(base_rss, n_val, free_parameters(&base));
                    let mut out = Vec::new();
                    for kind in EffectKind::ALL {
                        if base.effect(kind).is_some() {
                            continue;
                        }
                        // Load friction scales the joint's gravity load: with no gravity yet,
                        // it is fitted only as gravity's companion (below).
                        if kind == EffectKind::LoadFriction
                            && base.effect(EffectKind::Gravity).is_none()
                        {
                            continue;
                        }
                        let mut fit = add_and_fit(&jd, &base, kind, joint);
                        let mut companions: Vec<EffectKind> = Vec::new();
                        let mut replacement_note: Option<String> = None;
                        let mut implausible = implausibility(&fit, &added_names(kind, &[]), &jd);
                        if kind == EffectKind::PositionLoop && jd.estimate.goal_commanded() {
                            // The set the estimation data prefers, by its AIC; a plausible
                            // set before any implausible one.
                            let n_est = jd.estimate_range.len();
                            let est_aic = |f: &JointFit| {
                                aic(f.estimation_rss, n_est, free_parameters(&f.model))
                            };
                            for set in POSITION_SERVO_COMPANIONS {
                                if set.iter().any(|k| base.effect(*k).is_some()) {
                                    continue;
                                }
                                let with = fit_position_servo(&jd, &base, joint, set);
                                let why = implausibility(&with, &added_names(kind, set), &jd);
                                let better = match (why.is_none(), implausible.is_none()) {
                                    (true, false) => true,
                                    (false, true) => false,
                                    _ => est_aic(&with) < est_aic(&fit),
                                };
                                if better {
                                    fit = with;
                                    companions = set.to_vec();
                                    implausible = why;
                                }
                            }
                        }
                        // An effect the model has may degenerate once this one is in (a
                        // parameter running to a bound or to infinity): the candidate is
                        // then judged with that effect's simpler form in its place, fitted
                        // together, and keeps the set that is plausible.
                        let mut replaced: Vec<(EffectKind, EffectKind)> = Vec::new();
                        let existing = existing_names(&base);
                        let degenerate = implausibility(&fit, &existing, &jd);
                        if implausible.is_some() || degenerate.is_some() {
                            for old in base.effects().iter().map(|e| e.kind()) {
                                let Some(simpler) = simpler_form(old) else {
                                    continue;
                                };
                                if simpler == kind || base.effect(simpler).is_some() {
                                    continue;
                                }
                                let mut swapped = base.clone();
                                swapped.remove_effect(old);
                                if swapped.validate().is_err() {
                                    continue;
                                }
                                let with =
                                    add_and_fit_together(&jd, &swapped, joint, &[simpler, kind]);
                                let mut names = added_names(kind, &[simpler]);
                                names.extend(existing_names(&swapped));
                                if implausibility(&with, &names, &jd).is_none() {
                                    let why = implausible
                                        .clone()
                                        .or(degenerate.clone())
                                        .unwrap_or_default();
                                    replaced.push((old, simpler));
                                    fit = with;
                                    implausible = None;
                                    replacement_note = Some(format!(
                                        "; judged with {simpler} in {old}'s place (with {kind} in, {old} degenerates: {why})"
                                    ));
                                    break;
                                }
                            }
                        }
                        let mut whole = baseline_model.clone();
                        whole.joints[joint.index()] = fit.model.clone();
                        let comparison = compare_data(&whole, data);
                        let j = joint.index();
                        let improvement = if baseline.rmse[j] > 0.0 {
                            1.0 - comparison.rmse[j] / baseline.rmse[j]
                        } else {
                            0.0
                        };
                        let cand_rss = jd.validation_rss(&fit.model);
                        let aic_change =
                            aic(cand_rss, n_val, free_parameters(&fit.model)) - base_aic;
                        let significant = implausible.is_none()
                            && improvement >= MIN_IMPROVEMENT
                            && aic_change <= -MIN_AIC_DROP;
                        let effect = fit.model.effect(kind).expect("added");
                        let mut params: Vec<(String, f64)> = kind
                            .parameter_names()
                            .iter()
                            .map(|n| n.to_string())
                            .zip(effect.parameters())
                            .collect();
                        let fitted_with: Vec<EffectKind> = companions
                            .iter()
                            .copied()
                            .chain(replaced.iter().map(|&(_, simpler)| simpler))
                            .collect();
                        for &c in &fitted_with {
                            let e = fit.model.effect(c).expect("fitted companion");
                            params.extend(
                                c.parameter_names()
                                    .iter()
                                    .map(|n| format!("{c}.{n}"))
                                    .zip(e.parameters()),
                            );
                        }
                        let diag = diags
                            .iter()
                            .find(|d| d.joint == joint)
                            .expect("present joint");
                        let mut evidence = evidence(
                            kind,
                            diag,
                            baseline.rmse[j],
                            comparison.rmse[j],
                            &params,
                            significant,
                        );
                        if !companions.is_empty() {
                            let names: Vec<&str> = companions.iter().map(|c| c.name()).collect();
                            evidence.push_str(&format!(
                                "; fitted together with {} (a position servo under a load needs them together, and the estimation data prefers them)",
                                names.join(" and ")
                            ));
                        }
                        if let Some(note) = &replacement_note {
                            evidence.push_str(note);
                        }
                        if let Some(why) = &implausible {
                            evidence.push_str(&format!("; implausible: {why}"));
                        }
                        let std_errors = added_names(kind, &fitted_with)
                            .into_iter()
                            .map(|n| {
                                let se = fit
                                    .parameters
                                    .iter()
                                    .find(|p| p.name == n)
                                    .map_or(f64::NAN, |p| p.std_error);
                                (n, se)
                            })
                            .filter(|(n, _)| {
                                // Searched parameters (delay, resolution) have none.
                                !n.starts_with("delay.") && !n.starts_with("quantization.")
                            })
                            .collect();
                        out.push(Candidate {
                            effect: kind,
                            companions,
                            replaced,
                            joint,
                            model: whole,
                            comparison,
                            improvement,
                            aic_change,
                            significant,
                            implausible,
                            params,
                            std_errors,
                            parameters: fit.parameters,
                            evidence,
                        });
                    }
                    let measured: Vec<f64> = data
                        .validate
                        .positions
                        .iter()
                        .map(|q| q[joint.index()])
                        .collect();
                    (out, noise_floor(&measured))
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("candidate thread"))
            .collect()
    });
    // In `data.joints()` order, as the diagnostics are.
    let floors: Vec<f64> = per_joint.iter().map(|(_, f)| *f).collect();
    let mut candidates: Vec<Candidate> = per_joint.into_iter().flat_map(|(c, _)| c).collect();
    // Best first; between near-equals the simpler effect wins (a Stribeck term with a large
    // breakaway speed is Coulomb friction with a spare parameter).
    let rank = |c: &Candidate| c.improvement - PARSIMONY * (c.params.len() - 1) as f64;
    candidates.sort_by(|a, b| rank(b).total_cmp(&rank(a)));
    let forces = force_diagnostics_with(&baseline_model, data, diags);
    let verdicts = diags
        .iter()
        .zip(floors)
        .zip(&forces)
        .map(|((d, floor), force)| {
            let j = d.joint.index();
            let range = data.validate_range.clone();
            // Over the whole recording the validation part is in: the goals' full range sets
            // the scale, and a drive that gave way while the model was estimated on the same
            // file is as much the engineer's business.
            let gave = data.validate.goals[j].as_ref().and_then(|goals| {
                let measured: Vec<f64> = data.validate.positions.iter().map(|q| q[j]).collect();
                gave_way(&measured, goals, data.validate.period)
            });
            verdict(
                d.joint,
                baseline.rmse[j],
                &d.residual[range],
                floor,
                &candidates,
                force,
                gave.as_ref(),
            )
        })
        .collect::<Vec<Verdict>>();
    let mut suggestions: Vec<Suggestion> = verdicts
        .iter()
        .filter(|v| v.state == VerdictState::Unexplained)
        .flat_map(|v| {
            let j = v.joint;
            let jd = JointData::new(data, j);
            let (base, rmse) = (baseline_model.joint(j), baseline.rmse[j.index()]);
            // The families at the periods the error shows, and the sparse regression on the
            // broad library, ranked together.
            let mut s = suggest_for_joint(data, &jd, base, j, rmse);
            let n_validate = data.validate_range.len().max(1) as f64;
            s.extend(sparse_suggestions(&jd, base, j, rmse, n_validate));
            s.sort_by(|a, b| b.improvement.total_cmp(&a.improvement));
            s.truncate(SUGGESTIONS_PER_JOINT);
            s
        })
        .collect();
    suggestions.sort_by(|a, b| b.improvement.total_cmp(&a.improvement));
    let reexamined = reexamine_against(&baseline_model, &baseline, data);
    let mut verdicts = verdicts;
    for v in &mut verdicts {
        name_look_alikes(v, &reexamined);
    }
    Diagnosis {
        baseline_model,
        baseline,
        candidates,
        verdicts,
        suggestions,
        reexamined,
        forces,
    }
}

/// Says on `v` which of its joint's effects a look-alike fits as well (a re-examination that
/// put the rival in its place and did not raise the error by [`REMOVE_BELOW`]): a lesson the
/// recording does not settle, and what would settle it.
fn name_look_alikes(v: &mut Verdict, reexamined: &[Reexamination]) {
    for r in reexamined {
        let Some(rival) = r.replacement.filter(|_| r.rival && r.joint == v.joint) else {
            continue;
        };
        if r.offered || !(r.cost() < REMOVE_BELOW) || v.look_alikes.contains(&(r.effect, rival)) {
            continue;
        }
        v.look_alikes.push((r.effect, rival));
        v.text.push_str(&format!(
            "; {rival} in place of {} fits as well ({:+.1} %): this recording cannot tell the two apart (steps or a chirp through the joint's resonance, which ring an elastic joint and not a stiff one, can)",
            r.effect,
            100.0 * r.cost()
        ));
    }
}

/// The parameter names (`effect.param`) of the effects a joint model already has.
fn existing_names(model: &twin::actuator::JointModel) -> Vec<String> {
    model
        .effects()
        .iter()
        .map(|e| e.kind())
        .flat_map(|k| {
            k.parameter_names()
                .iter()
                .map(move |n| format!("{}.{n}", k.name()))
        })
        .collect()
}

/// The parameter names (`effect.param`) a candidate adds: its effect's and its companions'.
fn added_names(kind: EffectKind, companions: &[EffectKind]) -> Vec<String> {
    std::iter::once(kind)
        .chain(companions.iter().copied())
        .flat_map(|k| {
            k.parameter_names()
                .iter()
                .map(move |n| format!("{}.{n}", k.name()))
        })
        .collect()
}

pub(crate) fn evidence(
    kind: EffectKind,
    diag: &JointDiagnostics,
    before: f64,
    after: f64,
    params: &[(String, f64)],
    significant: bool,
) -> String {
    let joint = diag.joint;
    let unit = joint.unit();
    let values: Vec<String> = params
        .iter()
        .map(|(n, v)| format!("{n} = {v:.4}"))
        .collect();
    let share = if before > 0.0 {
        100.0 * (1.0 - after / before)
    } else {
        0.0
    };
    format!(
        "{}; adding {kind} ({}) on {joint} with {} takes the {joint} validation RMSE from {before:.2e} to {after:.2e} {unit} ({share:.0} % removed){}",
        symptom(kind, diag, params),
        kind.meaning(),
        values.join(", "),
        if significant { "" } else { "; not significant" }
    )
}

/// What the baseline's residual shows that this effect would explain, in numbers.
pub(crate) fn symptom(kind: EffectKind, d: &JointDiagnostics, params: &[(String, f64)]) -> String {
    let joint = d.joint;
    let unit = joint.unit();
    let p = if d.time.len() > 1 {
        d.time[1] - d.time[0]
    } else {
        1.0
    };
    // The residual's rate: what the model gets wrong about the joint's velocity, over five
    // samples so that encoder noise does not swamp it.
    let rate: Vec<f64> = d
        .residual
        .windows(6)
        .map(|w| (w[5] - w[0]) / (5.0 * p))
        .collect();
    let mean = |xs: &mut dyn Iterator<Item = f64>| {
        let (s, n) = xs.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
        if n > 0 { s / n as f64 } else { 0.0 }
    };
    let n = rate.len();
    match kind {
        EffectKind::Coulomb | EffectKind::Stribeck | EffectKind::LoadFriction => {
            let vmax = d.velocity.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            let band = 0.15 * vmax;
            let above = mean(
                &mut (0..n)
                    .filter(|&i| d.velocity[i] > 0.0 && d.velocity[i] < band)
                    .map(|i| rate[i]),
            );
            let below = mean(
                &mut (0..n)
                    .filter(|&i| d.velocity[i] < 0.0 && d.velocity[i] > -band)
                    .map(|i| rate[i]),
            );
            format!(
                "the residual's rate jumps by {:.3} {unit}/s where the {joint} velocity changes sign",
                below - above
            )
        }
        EffectKind::Delay => {
            let (lag, r) = d
                .command_correlation
                .iter()
                .copied()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .unwrap_or((0.0, 0.0));
            format!(
                "the residual's rate follows the {joint} command best {:.0} ms later (r = {r:.2})",
                lag * 1000.0
            )
        }
        EffectKind::Gravity => {
            // Under a velocity loop a load torque shows in the position as its running integral.
            let mut integral = 0.0;
            let load: Vec<f64> = d
                .measured
                .iter()
                .map(|q| {
                    integral += q.sin() * p;
                    integral
                })
                .collect();
            format!(
                "the residual follows the running integral of sin({joint}) with r = {:.2}",
                correlation(&d.residual, &load).abs()
            )
        }
        EffectKind::Hysteresis => {
            // Pre-sliding: just after the joint turns, friction has not built up yet, so the
            // residual moves faster there than a switch-like friction would leave it.
            let x0 = params.get(1).map_or(0.0, |p| p.1).abs();
            let mut travelled = vec![f64::INFINITY; n];
            let mut since = f64::INFINITY;
            for i in 1..n {
                if d.velocity[i].signum() != d.velocity[i - 1].signum() {
                    since = 0.0;
                }
                since += (d.measured[i] - d.measured[i - 1]).abs();
                travelled[i] = since;
            }
            let near = 3.0 * x0;
            let after = mean(
                &mut (0..n)
                    .filter(|&i| travelled[i] < near)
                    .map(|i| rate[i].abs()),
            );
            let elsewhere = mean(
                &mut (0..n)
                    .filter(|&i| travelled[i] >= near)
                    .map(|i| rate[i].abs()),
            );
            format!(
                "the residual moves at {after:.2e} {unit}/s over the first {near:.2e} {unit} of travel after the {joint} turns against {elsewhere:.2e} elsewhere"
            )
        }
        EffectKind::Elastic => {
            // Looked for from half the fitted spring's frequency up: below, the residual is
            // the motion the lag leaves.
            let from = 0.5 * params.first().map_or(0.0, |p| p.1);
            match crate::fit::ringing(&d.residual, p, from) {
                Some(r) => format!(
                    "above {from:.1} Hz the residual's spectrum peaks at {:.1} Hz ({:.1} % of its variance, {:.0}× the spectrum's median)",
                    r.frequency,
                    100.0 * r.share,
                    r.over_median
                ),
                None => format!("the sampling does not resolve {from:.1} Hz and above"),
            }
        }
        EffectKind::Backlash => {
            let after = mean(
                &mut (0..n)
                    .filter(|&i| d.since_reversal[i] < 0.1)
                    .map(|i| rate[i].abs()),
            );
            let elsewhere = mean(
                &mut (0..n)
                    .filter(|&i| d.since_reversal[i] >= 0.1)
                    .map(|i| rate[i].abs()),
            );
            format!(
                "the residual moves at {after:.2e} {unit}/s in the 100 ms after a command reversal against {elsewhere:.2e} elsewhere"
            )
        }
        EffectKind::AccelLimit => {
            let mut acc: Vec<f64> = d.acceleration[..n].iter().map(|a| a.abs()).collect();
            acc.sort_by(f64::total_cmp);
            let threshold = acc.get(n * 9 / 10).copied().unwrap_or(0.0);
            let high = mean(
                &mut (0..n)
                    .filter(|&i| d.acceleration[i].abs() >= threshold)
                    .map(|i| rate[i].abs()),
            );
            let rest = mean(
                &mut (0..n)
                    .filter(|&i| d.acceleration[i].abs() < threshold)
                    .map(|i| rate[i].abs()),
            );
            format!(
                "the residual moves at {high:.2e} {unit}/s in the 10 % of samples with the largest acceleration against {rest:.2e} elsewhere"
            )
        }
        EffectKind::Saturation => {
            let mut speed: Vec<f64> = d.velocity.iter().map(|v| v.abs()).collect();
            speed.sort_by(f64::total_cmp);
            let top = speed.get(speed.len() * 99 / 100).copied().unwrap_or(0.0);
            let commanded = d.commands.iter().fold(0.0f64, |a, u| a.max(u.abs()));
            format!(
                "the measured {joint} speed tops out at {top:.3} {unit}/s (99th percentile) while the commands reach {commanded:.3}"
            )
        }
        EffectKind::Drag => {
            let quadratic: Vec<f64> = d.velocity[..n].iter().map(|v| -v * v.abs()).collect();
            format!(
                "the residual's rate follows -w·|w| of the measured {joint} velocity with r = {:.2}",
                correlation(&rate, &quadratic)
            )
        }
        EffectKind::Offset => {
            let drift = mean(&mut rate.iter().copied());
            format!("the residual drifts at {drift:.2e} {unit}/s on average")
        }
        EffectKind::Cogging => {
            let peaks = angle_periodogram(&d.measured[..n], &rate);
            let total: f64 = rate.iter().map(|r| r * r).sum::<f64>().max(1e-300);
            match peaks.first() {
                Some(&(periods, power)) => format!(
                    "the residual's rate repeats {periods:.2} times per {unit} of {joint} angle ({:.0} % of its variance at that period)",
                    100.0 * power / total
                ),
                None => "the angle does not span enough to look for a period".to_string(),
            }
        }
        EffectKind::PositionLoop => {
            // A servo that pulls back to its reference: the residual follows the position
            // error against the integrated command.
            let mut r = d.measured.first().copied().unwrap_or(0.0);
            let lag: Vec<f64> = d
                .commands
                .iter()
                .zip(&d.measured)
                .map(|(u, q)| {
                    let e = r - q;
                    r += u * p;
                    e
                })
                .collect();
            format!(
                "the residual follows the {joint} position's lag behind its integrated command with r = {:.2}",
                correlation(&d.residual, &lag).abs()
            )
        }
        EffectKind::Quantization => {
            let r = params.first().map_or(0.0, |p| p.1);
            format!("the measured {joint} positions lie on a grid of {r:.3e} {unit}")
        }
    }
}

/// One revision of [`workbench_loop`]: what was added or taken out, and the errors after it.
#[derive(Clone, Debug)]
pub struct LoopStep {
    /// The effect added; `None` for the starting model refitted as it is, and for a step that
    /// only removes one.
    pub added: Option<(EffectKind, Joint)>,
    /// What was fitted together with it (see [`Candidate::companions`]).
    pub companions: Vec<EffectKind>,
    /// The effect taken out because it no longer earned its place (with `added`, the simpler
    /// effect put in its place); see [`Reexamination`].
    pub removed: Option<(EffectKind, Joint)>,
    /// Effects put in their simpler form together with `added` (see [`Candidate::replaced`]).
    pub replaced: Vec<(EffectKind, EffectKind)>,
    /// The model after the step; where the diagnosis that followed refitted it lower, that
    /// refit (see [`LoopEvent::Refitted`]).
    pub model: ActuatorModel,
    pub comparison: Comparison,
    /// The verdict per joint on this step's model, from the diagnosis that looked for the
    /// next step (empty on a last step the loop did not diagnose: `max_additions` reached).
    pub verdicts: Vec<Verdict>,
}

/// What [`workbench_loop`] reports as it goes.
#[derive(Clone, Copy, Debug)]
pub enum LoopEvent<'a> {
    /// A revision of the path under way.
    Step(&'a LoopStep),
    /// The diagnosis of that revision refitted its model to a lower error on some joint
    /// (higher on none): the step holds the refit now, and the verdict is of it.
    Refitted(&'a LoopStep),
    /// The path ended with `joint` unexplained at `rmse`: the loop goes again from its start
    /// without `without`, one of the effects the path added there.
    Retry {
        joint: Joint,
        without: EffectKind,
        rmse: f64,
    },
    /// Whether that path beats the first (see [`RETRY_GAIN`]) and every retry before it on
    /// `joint`: the last one that does is kept.
    RetryEnded {
        joint: Joint,
        without: EffectKind,
        best_so_far: bool,
        rmse_first: f64,
        rmse_retry: f64,
    },
}

/// A path that leaves a joint *unexplained* is given up for one tried without one of the
/// effects it added there, where that one ends the joint explained, or at most this share of
/// the first path's error (and no other joint worse than [`REMOVE_BELOW`] allows).
///
/// Adding the single best candidate at each step can start down the wrong road: an
/// acceleration limit with a cogging ripple on one joint, where Stribeck friction alone
/// removes more than either of the truth's two alone, and the two added after it never reach
/// the floor (docs/results/recovery.md).
pub const RETRY_GAIN: f64 = 0.9;

/// The workbench's loop, as an engineer runs it by hand: diagnose; if an effect the model has
/// no longer earns its place, take it out (or put its simpler form in its place); otherwise
/// add the top significant candidate; and again, until nothing significant is left or
/// `max_additions` is reached. Where that path leaves a joint *unexplained*, the loop goes
/// again without each effect it added on that joint in turn and keeps the best path (see
/// [`RETRY_GAIN`]). Every step's errors are on the validation data.
pub fn workbench_loop(
    model: &ActuatorModel,
    data: &Data<'_>,
    max_additions: usize,
    mut progress: impl FnMut(LoopEvent<'_>),
) -> Vec<LoopStep> {
    let start = refit_data(model, data);
    let first = LoopStep {
        added: None,
        companions: Vec::new(),
        removed: None,
        replaced: Vec::new(),
        comparison: compare_data(&start, data),
        model: start,
        verdicts: Vec::new(),
    };
    progress(LoopEvent::Step(&first));
    let mut path = greedy_path(first.clone(), data, max_additions, &[], &[], &mut progress);
    // Every diagnosis run so far, by model: the paths share their first steps.
    let mut known = std::mem::take(&mut path.diagnoses);
    let mut banned: Vec<(EffectKind, Joint)> = Vec::new();
    let unexplained: Vec<Joint> = path
        .steps
        .last()
        .expect("a first step")
        .verdicts
        .iter()
        .filter(|v| v.state == VerdictState::Unexplained)
        .map(|v| v.joint)
        .collect();
    for joint in unexplained {
        // Each effect the path added on the joint, in the order it came: the path goes
        // again without it, and the best of those that beat the path takes its place.
        let mut choices: Vec<(EffectKind, Joint)> = Vec::new();
        for s in &path.steps {
            if let Some(added) = s.added.filter(|&(_, j)| j == joint)
                && !choices.contains(&added)
            {
                choices.push(added);
            }
        }
        let first_errors = path.steps.last().expect("a first step").comparison.rmse;
        let rmse_first = first_errors[joint.index()];
        let mut best: Option<(Path, Vec<(EffectKind, Joint)>, f64)> = None;
        for choice in choices {
            progress(LoopEvent::Retry {
                joint,
                without: choice.0,
                rmse: rmse_first,
            });
            let mut bans = banned.clone();
            bans.push(choice);
            progress(LoopEvent::Step(&first));
            let mut retry = greedy_path(
                first.clone(),
                data,
                max_additions,
                &bans,
                &known,
                &mut progress,
            );
            known.append(&mut retry.diagnoses);
            let retry_last = retry.steps.last().expect("a first step");
            let rmse_retry = retry_last.comparison.rmse[joint.index()];
            let explained = retry_last
                .verdicts
                .iter()
                .any(|v| v.joint == joint && v.state == VerdictState::Explained);
            let others_hold = data.joints().filter(|&j| j != joint).all(|j| {
                retry_last.comparison.rmse[j.index()]
                    <= first_errors[j.index()] * (1.0 + REMOVE_BELOW)
            });
            let better = others_hold
                && (explained || rmse_retry <= RETRY_GAIN * rmse_first)
                && best.as_ref().is_none_or(|(_, _, b)| rmse_retry < *b);
            progress(LoopEvent::RetryEnded {
                joint,
                without: choice.0,
                best_so_far: better,
                rmse_first,
                rmse_retry,
            });
            if better {
                best = Some((retry, bans, rmse_retry));
            }
        }
        if let Some((retry, bans, _)) = best {
            path = retry;
            banned = bans;
        }
    }
    path.steps
}

/// One path of the loop: its steps, and the diagnosis of each step's model (where it was
/// diagnosed), so that a retry does not diagnose again the models the two paths share.
struct Path {
    steps: Vec<LoopStep>,
    diagnoses: Vec<(ActuatorModel, Diagnosis)>,
}

/// The loop's steps from `first`, each the change that costs least (a re-examination) or the
/// top significant candidate, never adding an effect of `banned` (nor one the path took out).
fn greedy_path(
    first: LoopStep,
    data: &Data<'_>,
    max_additions: usize,
    banned: &[(EffectKind, Joint)],
    known: &[(ActuatorModel, Diagnosis)],
    progress: &mut impl FnMut(LoopEvent<'_>),
) -> Path {
    let mut steps = vec![first];
    let mut diagnoses = Vec::new();
    // What the loop took out is never put back: the thresholds to enter and to remove are
    // apart (REMOVE_BELOW), and this makes sure of it across refits.
    let mut retired: Vec<(EffectKind, Joint)> = banned.to_vec();
    let mut additions = 0;
    loop {
        let last = steps.last_mut().expect("a first step");
        let (reexamined, top) = if additions < max_additions {
            let d = known
                .iter()
                .find(|(m, _)| *m == last.model)
                .map(|(_, d)| d.clone())
                .unwrap_or_else(|| diagnose_data(&last.model, data));
            let diagnosed = last.model.clone();
            last.verdicts = d.verdicts.clone();
            // The diagnosis refits the whole model from where the step left it, and can land
            // lower than the step's own fit (a candidate fitted from its guesses stopping in a
            // worse valley): its verdicts and candidates are of that refit, so the step takes
            // it, and the model the loop ends on is the one its verdict judged.
            let lower = data.joints().any(|j| {
                let i = j.index();
                d.baseline.rmse[i] < last.comparison.rmse[i]
            });
            let never_higher = data.joints().all(|j| {
                let i = j.index();
                d.baseline.rmse[i] <= last.comparison.rmse[i]
            });
            if lower && never_higher {
                last.model = d.baseline_model.clone();
                last.comparison = d.baseline.clone();
                progress(LoopEvent::Refitted(&*last));
            }
            let last = &*last;
            // Significance is judged against the diagnosis' own refit of the current model;
            // a step must also beat the model the loop already has, or it would go backwards.
            let top = d
                .candidates
                .iter()
                .find(|c| {
                    let j = c.joint.index();
                    c.significant
                        && c.comparison.rmse[j] < last.comparison.rmse[j]
                        && !std::iter::once(c.effect)
                            .chain(c.companions.iter().copied())
                            .any(|k| retired.contains(&(k, c.joint)))
                })
                .cloned();
            let reexamined = d.reexamined.clone();
            diagnoses.push((diagnosed, d));
            (reexamined, top)
        } else {
            // No more additions: what the model has is still tested, so the loop does not
            // end on an effect the later ones made redundant.
            (reexamine_data(&last.model, data), None)
        };
        let last = steps.last().expect("a first step");
        // The change that costs least, judged against the loop's own model. A look-alike is
        // swapped in only once nothing more is to be added: mid-way, with an effect still
        // missing, a three-parameter elastic joint can fit better than the delay it replaces
        // and then leave no room for the position loop the joint also has.
        let reexamination = reexamined
            .into_iter()
            .filter(|r| {
                let j = r.joint.index();
                r.offered
                    && (!r.rival || top.is_none())
                    && r.rmse_after < last.comparison.rmse[j] * (1.0 + REMOVE_BELOW)
                    && !r
                        .replacement
                        .is_some_and(|k| retired.contains(&(k, r.joint)))
            })
            .min_by(|a, b| a.rmse_after.total_cmp(&b.rmse_after));
        let step = if let Some(r) = reexamination {
            retired.push((r.effect, r.joint));
            LoopStep {
                added: r.replacement.map(|k| (k, r.joint)),
                companions: Vec::new(),
                removed: Some((r.effect, r.joint)),
                replaced: Vec::new(),
                comparison: r.comparison,
                model: r.model,
                verdicts: Vec::new(),
            }
        } else if let Some(top) = top {
            additions += 1;
            retired.extend(top.replaced.iter().map(|&(old, _)| (old, top.joint)));
            LoopStep {
                added: Some((top.effect, top.joint)),
                companions: top.companions.clone(),
                removed: None,
                replaced: top.replaced.clone(),
                comparison: top.comparison.clone(),
                model: top.model.clone(),
                verdicts: Vec::new(),
            }
        } else {
            break;
        };
        progress(LoopEvent::Step(&step));
        steps.push(step);
    }
    Path { steps, diagnoses }
}
