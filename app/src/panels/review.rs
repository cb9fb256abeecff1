//! 4 Review: every session of this trainee from the records database, their scores as a
//! chart, and each task's proficiency gate with the trainee's progress towards it.

use bevy_egui::egui;
use egui_plot::{Legend, Line, Plot, PlotPoints, Points};

use super::{PanelState, Requests, Shown, palette};
use crate::config::StationConfig;
use crate::lookups::Lookup;
use crate::practice::Outcome;

pub(super) fn show(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &StationConfig,
    shown: &Shown,
    send: &mut Requests,
) {
    ui.heading(format!("Review: {}", settings.trainee));
    // Ask again when the trainee changes or a trial has been committed since the last answer.
    let committed = shown
        .records
        .as_ref()
        .and_then(|r| r.committed.lock().ok().map(|c| *c))
        .unwrap_or(0);
    let wanted = (settings.trainee.clone(), committed);
    let reload = ui.button("reload").clicked();
    if reload || state.history_asked.as_ref() != Some(&wanted) {
        send.lookup.write(Lookup::History {
            trainee: settings.trainee.clone(),
        });
        state.history_asked = Some(wanted);
    }
    let no_trials = Vec::new();
    let history = match shown.answers.history_of(&settings.trainee) {
        None => {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("reading the records…");
            });
            &no_trials
        }
        Some(Err(e)) => {
            ui.colored_label(palette::WARNING, format!("records: {e}"));
            &no_trials
        }
        Some(Ok(h)) => h,
    };
    gates_table(ui, state, settings, shown, send, history);
    if history.is_empty() {
        ui.label("no recorded trials yet");
        return;
    }
    let reached: Vec<[f64; 2]> = history
        .iter()
        .enumerate()
        .filter(|(_, (_, r))| r.outcome == Outcome::Reached)
        .map(|(i, (_, r))| [i as f64 + 1.0, r.score])
        .collect();
    let failed: Vec<[f64; 2]> = history
        .iter()
        .enumerate()
        .filter(|(_, (_, r))| r.outcome != Outcome::Reached)
        .map(|(i, (_, r))| [i as f64 + 1.0, r.score])
        .collect();
    let sessions = history
        .iter()
        .map(|(s, _)| s)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    ui.label(format!("{} trials in {sessions} sessions", history.len()));
    Plot::new("history")
        .height(220.0)
        .legend(Legend::default())
        .x_axis_label("trial")
        .y_axis_label("score")
        .show(ui, |plot| {
            plot.line(Line::new("score", PlotPoints::from(reached.clone())));
            plot.points(Points::new("reached", PlotPoints::from(reached)).radius(3.0));
            plot.points(
                Points::new("failed / interrupted", PlotPoints::from(failed))
                    .radius(4.0)
                    .color(palette::FAILED),
            );
        });
    egui::ScrollArea::vertical().show(ui, |ui| {
        super::trials_table(ui, history.iter().map(|(_, r)| r))
    });
}

/// Each task's proficiency gate (from the experts) and the trainee's progress towards it.
fn gates_table(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &StationConfig,
    shown: &Shown,
    send: &mut Requests,
    history: &[(String, crate::practice::TrialResult)],
) {
    if state.gates_asked.as_ref() != Some(&settings.rules) {
        send.lookup.write(Lookup::Gates {
            rules: settings.rules.clone(),
        });
        state.gates_asked = Some(settings.rules.clone());
    }
    let gates = match &shown.answers.gates {
        Some((rules, Ok(gates))) if *rules == settings.rules => gates,
        Some((_, Err(why))) => {
            ui.label(why);
            return;
        }
        _ => {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("computing the proficiency gates from the experts…");
            });
            return;
        }
    };
    let trials: Vec<crate::practice::TrialResult> =
        history.iter().map(|(_, t)| t.clone()).collect();
    ui.label(format!(
        "Proficiency gates: the experts' time and score, met on {} attempts in a row",
        crate::gates::CONSECUTIVE
    ));
    egui::Grid::new("gates").striped(true).show(ui, |ui| {
        for h in ["task", "time ≤", "score ≥", "attempts", "progress"] {
            ui.strong(h);
        }
        ui.end_row();
        for gate in gates {
            let p = crate::gates::progress(gate, &trials);
            ui.label(gate.target.to_string());
            ui.label(format!("{:.1} s", gate.max_time_s));
            ui.label(format!("{:.0}", gate.min_score));
            ui.label(p.attempts.to_string());
            if p.passed {
                ui.colored_label(palette::GOOD, "passed");
            } else {
                ui.label(format!("{} of {}", p.streak, crate::gates::CONSECUTIVE));
            }
            ui.end_row();
        }
    });
}
