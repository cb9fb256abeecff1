//! 4 Review: every session of this trainee from the records database, their scores as a
//! chart, and each task's proficiency gate with the trainee's progress towards it. The side
//! panel has the gates and the trials; [`show_plots`] fills the central area with the learning
//! curves.

use bevy_egui::egui;
use egui_plot::{Legend, Line, Plot, PlotPoints, Points, VLine};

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
    ui.horizontal(|ui| {
        if ui.button("reload").clicked() {
            state.history_asked = None;
        }
        if ui
            .button("write report")
            .on_hover_text("a printable page with the plots, in the data directory's reports/")
            .clicked()
        {
            send.lookup.write(Lookup::Report {
                trainee: settings.trainee.clone(),
                rules: settings.rules.clone(),
                cusum: settings.cusum,
                out: shown
                    .dirs
                    .data
                    .join("reports")
                    .join(crate::session::file_safe(&settings.trainee)),
            });
        }
    });
    match &shown.answers.report {
        Some(Ok(page)) => {
            ui.label(format!("report: {}", page.display()));
        }
        Some(Err(why)) => {
            ui.colored_label(palette::WARNING, format!("report: {why}"));
        }
        None => {}
    }
    super::ask_history(state, settings, shown, send);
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
    let sessions = history
        .iter()
        .map(|(s, _)| s)
        .collect::<std::collections::BTreeSet<_>>()
        .len();
    // The learning curves are in the central area (show_plots); here the trials themselves.
    ui.label(format!("{} trials in {sessions} sessions", history.len()));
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
        "Proficiency gates: the experts' time, score and each motion measure ({}), all met on {} attempts in a row",
        crate::gates::GATED
            .iter()
            .map(|m| m.name())
            .collect::<Vec<_>>()
            .join(", "),
        crate::gates::CONSECUTIVE
    ));
    egui::Grid::new("gates").striped(true).show(ui, |ui| {
        for h in [
            "task",
            "time ≤",
            "score ≥",
            "attempts",
            "progress",
            "holding back",
        ] {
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
            match p.holding_back {
                Some((miss, n)) => {
                    let shown = p.attempts.min(5);
                    ui.colored_label(
                        palette::WARNING,
                        format!("{} ({n} of the last {shown})", miss.words()),
                    );
                }
                None => {
                    ui.label("");
                }
            }
            ui.end_row();
        }
    });
}

/// The central area while review is open: the trainee's learning curves across sessions
/// (time, D_w and score per trial, their x axes linked, a line where each session starts).
pub(super) fn show_plots(ui: &mut egui::Ui, settings: &StationConfig, shown: &Shown) {
    let history = match shown.answers.history_of(&settings.trainee) {
        Some(Ok(h)) if !h.is_empty() => h,
        _ => {
            ui.centered_and_justified(|ui| {
                ui.heading(format!(
                    "{}'s learning curves appear here once trials are recorded.",
                    settings.trainee
                ));
            });
            return;
        }
    };
    let mut starts = Vec::new();
    let mut sessions = 0;
    for (i, (session, _)) in history.iter().enumerate() {
        if i == 0 || history[i - 1].0 != *session {
            starts.push(i as f64 + 0.5);
            sessions += 1;
        }
    }
    ui.horizontal(|ui| {
        ui.heading(format!(
            "{}: {} trials in {sessions} sessions",
            settings.trainee,
            history.len()
        ));
        ui.label("(a vertical line marks each session's first trial; hollow marks: not reached)");
    });
    ui.label(learning::imitation::D_W_TRAINED_ON);
    let height = ((ui.available_height() - 20.0) / 3.0 - 8.0).clamp(100.0, 320.0);
    let series = |value: &dyn Fn(&crate::practice::TrialResult) -> Option<f64>, reached: bool| {
        history
            .iter()
            .enumerate()
            .filter(|(_, (_, r))| (r.outcome == Outcome::Reached) == reached)
            .filter_map(|(i, (_, r))| value(r).map(|v| [i as f64 + 1.0, v]))
            .collect::<Vec<[f64; 2]>>()
    };
    let curves: [(
        &str,
        &str,
        &dyn Fn(&crate::practice::TrialResult) -> Option<f64>,
    ); 3] = [
        ("review time", "time (s)", &|r| Some(r.time_s)),
        ("review d_w", "D_w (the discriminator's expertness)", &|r| {
            r.d_w
        }),
        ("review score", "score (eq. 6)", &|r| Some(r.score)),
    ];
    for (id, label, value) in curves {
        let reached = series(value, true);
        let failed = series(value, false);
        Plot::new(id)
            .height(height)
            .legend(Legend::default())
            .link_axis("review trials", [true, false])
            .x_axis_label("trial, across sessions")
            .y_axis_label(label)
            .show(ui, |plot| {
                for x in &starts {
                    plot.vline(VLine::new("session", *x).color(palette::SESSION_START));
                }
                plot.line(Line::new(label, PlotPoints::from(reached.clone())));
                plot.points(Points::new("reached", PlotPoints::from(reached)).radius(3.0));
                plot.points(
                    Points::new("not reached", PlotPoints::from(failed))
                        .radius(4.0)
                        .filled(false)
                        .color(palette::FAILED),
                );
            });
    }
}
