//! 3 Practice: the live readout of the trial in progress and the session's trials.

use bevy_egui::egui;

use super::{PanelState, Requests, Shown, palette};
use crate::config::StationConfig;
use crate::practice::Outcome;
use crate::session::{ResumePractice, StartPractice};

pub(super) fn show(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    settings: &StationConfig,
    shown: &Shown,
    send: &mut Requests,
) {
    let readout = &*shown.readout;
    let run = shown.run.as_deref();
    ui.heading("Practice");
    if let Some(why) = &shown.refused.0 {
        ui.colored_label(palette::FAULT, why);
    }
    course_line(ui, shown);
    // The trainee's last recorded trial (its debrief, its path in the scene) until this
    // session has one of its own.
    super::ask_history(state, settings, shown, send);
    let Some(run) = run else {
        ui.label(format!("Trainee: {}", settings.trainee));
        ui.label("Reach each target and hold the tip on it for half a second. Any order.");
        if ui.button("▶ Start practice").clicked() {
            send.start_practice.write(StartPractice);
        }
        last_recorded(ui, settings, shown);
        return;
    };
    if run.ended {
        ui.label("Session complete.");
        if ui.button("▶ New session").clicked() {
            send.start_practice.write(StartPractice);
        }
    }
    if let Some(why) = &run.paused {
        ui.colored_label(palette::FAULT, format!("paused: {why}"));
        if ui.button("clear and continue").clicked() {
            send.resume_practice.write(ResumePractice);
        }
    }
    if let Some(p) = &run.problem {
        ui.colored_label(palette::FAULT, p);
    }
    if !run.practice.has_discriminator() {
        ui.label("no discriminator: scored on time only");
    }
    if readout.last_result.is_none() {
        last_recorded(ui, settings, shown);
    }
    if let Some(last) = &readout.last_result {
        let what = match last.outcome {
            Outcome::Reached => format!("reached {}", last.target.clone().unwrap_or_default()),
            Outcome::TimedOut => "time ran out".to_string(),
            Outcome::Interrupted => {
                format!("interrupted: {}", last.note.clone().unwrap_or_default())
            }
        };
        ui.strong(format!(
            "last trial: {what} in {:.1} s, score {:.1}",
            last.time_s, last.score
        ));
        if let Some(d) = &last.debrief {
            debrief(ui, d);
        }
    }
    let remaining: Vec<String> = run
        .practice
        .remaining()
        .iter()
        .map(|t| t.to_string())
        .collect();
    ui.label(format!("to do: {}", remaining.join(" ")));
    if let Some(live) = &readout.live {
        egui::Grid::new("live").num_columns(2).show(ui, |ui| {
            ui.label("trial");
            ui.label(format!("{}", live.index + 1));
            ui.end_row();
            ui.label("heading for");
            ui.label(live.attempted.map(|t| t.to_string()).unwrap_or_default());
            ui.end_row();
            ui.label("distance");
            ui.label(
                live.distance_m
                    .map(|d| format!("{:.1} mm", d * 1e3))
                    .unwrap_or_default(),
            );
            ui.end_row();
            ui.label("time");
            ui.label(format!(
                "{:.1} / {:.0} s",
                live.elapsed_s, run.practice.rules.timeout_s
            ));
            ui.end_row();
            ui.label("D_w (expert-likeness)");
            ui.label(live.d_w.map(|d| format!("{d:.2}")).unwrap_or("–".into()));
            ui.end_row();
            ui.label("score");
            ui.label(live.score.map(|s| format!("{s:.1}")).unwrap_or("–".into()));
            ui.end_row();
            ui.label("path");
            ui.label(format!("{:.0} mm", live.path_length_m * 1e3));
            ui.end_row();
            ui.label("board contacts");
            ui.label(format!("{}", live.contacts));
            ui.end_row();
        });
    }
    ui.separator();
    super::trials_table(ui, run.practice.results.iter());
}

/// The trainee's last trial in the records, with its debrief.
fn last_recorded(ui: &mut egui::Ui, settings: &StationConfig, shown: &Shown) {
    let Some(Ok(history)) = shown.answers.history_of(&settings.trainee) else {
        return;
    };
    let Some((session, last)) = history.last() else {
        return;
    };
    ui.separator();
    ui.strong(format!(
        "last time ({session}): {} in {:.1} s, score {:.1}",
        last.target.as_deref().unwrap_or("no target"),
        last.time_s,
        last.score
    ));
    if let Some(d) = &last.debrief {
        debrief(ui, d);
    }
}

/// The trainee's course: the step they are on, and what is left of it.
fn course_line(ui: &mut egui::Ui, shown: &Shown) {
    let (Some((course, _)), Some(standing)) = (&shown.course.course, &shown.course.standing) else {
        return;
    };
    ui.strong(format!(
        "Course `{}`: {}",
        course.name,
        standing.words(course)
    ));
    let left: Vec<String> = standing
        .tasks
        .iter()
        .filter(|t| !t.done)
        .map(|t| t.target.to_string())
        .collect();
    if !left.is_empty() {
        ui.label(format!("still to meet on this step: {}", left.join(" ")));
    }
}

/// What the trainee can act on after a trial: where the most of D_w was lost, then each
/// measure outside the experts' range in words, the rest folded away.
fn debrief(ui: &mut egui::Ui, d: &learning::debrief::TrialDebrief) {
    if let Some(stretch) = &d.stretch {
        ui.label(format!("cost the most: {}", stretch.words));
    }
    let (outside, inside): (Vec<_>, Vec<_>) = d.findings.iter().partition(|f| f.outside);
    for f in &outside {
        ui.colored_label(palette::WARNING, &f.words);
    }
    if outside.is_empty() {
        ui.label("every measure within the experts' range");
    }
    egui::CollapsingHeader::new(format!(
        "{} measures within the experts' range",
        inside.len()
    ))
    .id_salt("debrief within")
    .show(ui, |ui| {
        for f in inside {
            ui.label(&f.words);
        }
    });
}
