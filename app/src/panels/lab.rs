//! Lab (instructor): every trainee in the records (this station's file, or the lab's server
//! across stations) at a glance: group, course step, last session, tasks passed and the tasks
//! whose CUSUM has crossed its limit. A trainee's name opens their review; "curves" plots
//! their CUSUM per task in the central area, with the limit and each crossing marked. The
//! CUSUM's rates are settings (saved with the station's).

use bevy_egui::egui;
use egui_plot::{Legend, Line, Plot, PlotPoints, Points};

use super::{PanelState, Requests, Shown, Tab, palette};
use crate::config::StationConfig;
use crate::lookups::Lookup;

pub(super) fn show(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &mut StationConfig,
    shown: &Shown,
    send: &mut Requests,
) {
    ui.heading("The lab");
    // Ask again when the settings change or a trial has been committed here.
    let committed = shown
        .records
        .as_ref()
        .and_then(|r| r.committed.lock().ok().map(|c| *c))
        .unwrap_or(0);
    ui.label("CUSUM: a failure is an attempt that misses any part of its task's gate");
    ui.horizontal(|ui| {
        let c = &mut settings.cusum;
        ui.add(
            egui::DragValue::new(&mut c.acceptable)
                .prefix("acceptable ")
                .range(0.01..=0.9)
                .speed(0.005),
        )
        .on_hover_text("the failure rate still acceptable (p0)");
        ui.add(
            egui::DragValue::new(&mut c.unacceptable)
                .prefix("unacceptable ")
                .range(0.02..=0.95)
                .speed(0.005),
        )
        .on_hover_text("the failure rate not acceptable (p1)");
    });
    ui.horizontal(|ui| {
        let c = &mut settings.cusum;
        ui.add(
            egui::DragValue::new(&mut c.alpha)
                .prefix("α ")
                .range(0.001..=0.5)
                .speed(0.001),
        )
        .on_hover_text("how often a trainee failing at the unacceptable rate may be called proficient within the horizon");
        ui.add(
            egui::DragValue::new(&mut c.horizon)
                .prefix("horizon ")
                .suffix(" attempts")
                .range(5..=1000),
        );
    });
    let wanted = (settings.rules.clone(), settings.cusum, committed);
    let reload = ui.button("reload").clicked();
    if let Err(why) = settings.cusum.check() {
        ui.colored_label(palette::WARNING, why);
        return;
    }
    if reload || state.lab_asked.as_ref() != Some(&wanted) {
        send.lookup.write(Lookup::Lab {
            rules: settings.rules.clone(),
            cusum: settings.cusum,
        });
        state.lab_asked = Some(wanted);
    }
    let lab = match &shown.answers.lab {
        None => {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("reading every trainee's records…");
            });
            return;
        }
        Some(Err(e)) => {
            ui.colored_label(palette::WARNING, format!("the lab: {e}"));
            return;
        }
        Some(Ok(lab)) => lab,
    };
    ui.label(format!(
        "{} trainees, from {}. Limit h = {:.2} (s = {:.3}): of simulated trainees over {} attempts, {:.1} % at the unacceptable rate and {:.0} % at the acceptable one are called proficient.",
        lab.rows.len(),
        lab.place,
        lab.test.h,
        lab.test.s,
        lab.test.settings.horizon,
        100.0 * lab.test.false_call_rate,
        100.0 * lab.test.detection_rate
    ));
    if lab.rows.is_empty() {
        ui.label("no trainees in the records yet");
    }
}

/// Every trainee, a row each; a name opens their review, "curves" plots their CUSUM below.
fn trainees_table(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &mut StationConfig,
    lab: &crate::lab::LabView,
) {
    egui::ScrollArea::both()
        .max_height(ui.available_height() * 0.4)
        .show(ui, |ui| {
            egui::Grid::new("lab").striped(true).show(ui, |ui| {
                for h in [
                    "trainee",
                    "group",
                    "course",
                    "last session",
                    "trials",
                    "gates passed",
                    "proficient (CUSUM)",
                    "holding back",
                    "",
                ] {
                    ui.strong(h);
                }
                ui.end_row();
                for row in &lab.rows {
                    if ui
                        .link(&row.trainee)
                        .on_hover_text("open their review")
                        .clicked()
                    {
                        settings.trainee = row.trainee.clone();
                        state.tab = Tab::Review;
                    }
                    ui.label(row.group.as_deref().unwrap_or("–"));
                    ui.label(
                        row.course
                            .as_ref()
                            .map_or("–".to_string(), |(c, step)| format!("{c}: {step}")),
                    );
                    ui.label(row.last_session.as_deref().map_or("–".into(), short_time));
                    ui.label(format!("{} in {} sessions", row.trials, row.sessions));
                    ui.label(format!("{} of {} tried", row.passed(), row.tasks.len()));
                    let proficient: Vec<String> =
                        row.proficient().iter().map(|t| t.to_string()).collect();
                    if proficient.is_empty() {
                        ui.label("none yet");
                    } else {
                        ui.colored_label(palette::GOOD, proficient.join(" "));
                    }
                    match row.holding_back {
                        Some((miss, n)) => {
                            ui.colored_label(palette::WARNING, format!("{} ({n})", miss.words()));
                        }
                        None => {
                            ui.label("–");
                        }
                    }
                    let chosen = state.lab_selected.as_deref() == Some(row.trainee.as_str());
                    if ui.selectable_label(chosen, "curves").clicked() {
                        state.lab_selected = Some(row.trainee.clone());
                    }
                    ui.end_row();
                }
            });
        });
}

/// The central area while the lab is open: every trainee, then the chosen one's CUSUM per
/// task.
pub(super) fn show_plots(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &mut StationConfig,
    shown: &Shown,
) {
    let Some(Ok(lab)) = &shown.answers.lab else {
        return;
    };
    trainees_table(ui, state, settings, lab);
    ui.separator();
    let row = state
        .lab_selected
        .as_ref()
        .and_then(|name| lab.rows.iter().find(|r| &r.trainee == name))
        // Until one is chosen: the station's trainee, else the first.
        .or_else(|| lab.rows.iter().find(|r| r.trainee == settings.trainee))
        .or(lab.rows.first());
    let Some(row) = row else {
        ui.centered_and_justified(|ui| ui.heading("The lab's trainees appear here."));
        return;
    };
    ui.heading(format!("{}: CUSUM per task", row.trainee));
    ui.label(format!(
        "Up by {:.3} at each failed attempt, down by {:.3} at each success; proficient once the curve has fallen h = {:.2} below its highest point (a filled mark where it first did).",
        1.0 - lab.test.s,
        lab.test.s,
        lab.test.h
    ));
    Plot::new("lab cusum")
        .legend(Legend::default())
        .x_axis_label("attempt at the task")
        .y_axis_label("CUSUM")
        .show(ui, |plot| {
            for (i, task) in row.tasks.iter().enumerate() {
                let color = palette::series(i);
                let points: Vec<[f64; 2]> = std::iter::once([0.0, 0.0])
                    .chain(
                        task.curve
                            .values
                            .iter()
                            .enumerate()
                            .map(|(k, v)| [k as f64 + 1.0, *v]),
                    )
                    .collect();
                let name = task.target.to_string();
                if let Some(at) = task.curve.proficient_at {
                    let v = task.curve.values[at - 1];
                    plot.points(
                        // The task's own name: one legend entry for its curve and its mark.
                        Points::new(name.clone(), vec![[at as f64, v]])
                            .radius(6.0)
                            .color(color),
                    );
                }
                plot.line(Line::new(name, PlotPoints::from(points)).color(color));
            }
        });
}

/// A session's label shorter: `2026-01-05T09:00:00Z · room-2` as `2026-01-05 09:00 · room-2`.
fn short_time(label: &str) -> String {
    let (time, station) = label
        .split_once(" · ")
        .map_or((label, None), |(t, s)| (t, Some(s)));
    let short = match time.get(..16) {
        Some(t) if time.len() >= 16 => t.replacen('T', " ", 1),
        _ => time.to_string(),
    };
    match station {
        Some(s) => format!("{short} · {s}"),
        None => short,
    }
}
