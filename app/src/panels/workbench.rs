//! Workbench (engineer): load or record a measurement, compare the twin with it, rank the
//! missing effects, add one, watch the error history, save the model.

use std::sync::Arc;

use bevy_egui::egui;
use egui_plot::{Legend, Line, Plot, PlotPoints, Points};
use twin::joints::Joint;

use super::{PanelState, Requests, Shown};
use crate::lookups::Lookup;
use crate::workbench::WorkbenchAction;

pub(super) fn show(ui: &mut egui::Ui, state: &mut PanelState, shown: &Shown, send: &mut Requests) {
    let bench = &*shown.bench;
    ui.heading("Calibration workbench");
    ui.label(
        "Compare the twin with the rig, find the missing effect, add it, watch the error fall.",
    );
    ui.horizontal(|ui| {
        ui.text_edit_singleline(&mut state.measurement_path)
            .on_hover_text("measurement CSV (t, u_*, q_*)");
        if ui.button("load").clicked() {
            send.workbench
                .write(WorkbenchAction::Load(state.measurement_path.clone().into()));
        }
    });
    if ui
        .button("record 30 s of standard excitation on the rig")
        .clicked()
    {
        send.workbench
            .write(WorkbenchAction::Record { seconds: 30.0 });
    }
    if let Some(b) = &bench.busy {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label(b);
        });
    }
    if let Some(m) = &bench.message {
        ui.label(m);
    }
    let Some((name, m)) = &bench.measurement else {
        return;
    };
    ui.label(format!(
        "{name}: {} samples at {:.0} ms",
        m.len(),
        m.period * 1e3
    ));
    if let Some(last) = bench.history.last() {
        let c = &last.comparison;
        let fits: Vec<String> = c
            .joints()
            .map(|j| format!("{j} {:.0} %", c.fit_percent[j.index()]))
            .collect();
        let (value, label) = c.headline();
        ui.label(format!("{label} {value:.3}; fit {}", fits.join(", ")));
    }
    // Overlay: measured against the model's free run, one joint the recording holds.
    if !m.has(Joint::ALL[state.overlay_joint]) {
        state.overlay_joint = m.joints().next().map_or(0, |j| j.index());
    }
    egui::ComboBox::from_label("joint")
        .selected_text(Joint::ALL[state.overlay_joint].to_string())
        .show_ui(ui, |ui| {
            for j in m.joints() {
                ui.selectable_value(&mut state.overlay_joint, j.index(), j.to_string());
            }
        });
    let key = (bench.history.len(), state.overlay_joint);
    if state.overlay_asked != Some(key) {
        send.lookup.write(Lookup::Overlay {
            key,
            model: bench.model.clone(),
            measurement: Arc::new(m.clone()),
        });
        state.overlay_asked = Some(key);
    }
    match &shown.answers.overlay {
        Some(overlay) if overlay.key == key => {
            Plot::new("overlay")
                .height(160.0)
                .legend(Legend::default())
                .show(ui, |plot| {
                    plot.line(Line::new(
                        "measured",
                        PlotPoints::from(overlay.measured.clone()),
                    ));
                    plot.line(Line::new(
                        "twin",
                        PlotPoints::from(overlay.simulated.clone()),
                    ));
                });
        }
        _ => {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("simulating the twin on the measured commands…");
            });
        }
    }
    if ui.button("find what is missing").clicked() {
        send.workbench.write(WorkbenchAction::Diagnose);
    }
    if let Some(d) = &bench.diagnosis {
        // The verdict per joint before the candidates: never "nothing missing" while a joint
        // is unexplained.
        for v in &d.verdicts {
            let colour = match v.state {
                identify::VerdictState::Explained => egui::Color32::from_rgb(60, 150, 60),
                identify::VerdictState::Missing => egui::Color32::from_rgb(200, 120, 20),
                identify::VerdictState::Unexplained => egui::Color32::from_rgb(200, 50, 50),
            };
            ui.colored_label(colour, format!("{}: {}", v.joint, v.state.name()))
                .on_hover_text(&v.text);
            // Where a failing joint's force error lines up: the first thing to look at.
            if v.state != identify::VerdictState::Explained
                && let Some(f) = d.forces.iter().find(|f| f.joint == v.joint)
            {
                ui.small(f.summary());
            }
        }
        // Effects the model has that no longer earn their place, one click to take out.
        for r in d.reexamined.iter().filter(|r| r.offered) {
            ui.horizontal(|ui| {
                ui.label(format!("{} on {}: not needed", r.effect, r.joint))
                    .on_hover_text(&r.text);
                let label = match r.simpler {
                    Some(k) => format!("replace by {k}"),
                    None => "take it out".to_string(),
                };
                if ui.button(label).clicked() {
                    send.workbench.write(WorkbenchAction::Remove {
                        effect: r.effect,
                        joint: r.joint,
                        simpler: r.simpler,
                    });
                }
            });
        }
        // Terms of the engineer's own where the catalogue falls short, one click to add.
        for sg in &d.suggestions {
            ui.horizontal(|ui| {
                ui.label(format!("{}: {:.0} %", sg.joint, 100.0 * sg.improvement))
                    .on_hover_text(format!("{}\n{}", sg.text, sg.expr));
                if ui.button("add this term").clicked() {
                    send.workbench.write(WorkbenchAction::AddTerm {
                        spec: format!("{}:{}={}", sg.joint, sg.name, sg.expr),
                        starts: sg
                            .params
                            .iter()
                            .map(|(n, v)| format!("{n}={v:e}"))
                            .collect::<Vec<_>>()
                            .join(" "),
                    });
                }
            });
        }
        egui::Grid::new("candidates").striped(true).show(ui, |ui| {
            ui.strong("effect");
            ui.strong("joint");
            ui.strong("error removed");
            ui.strong("");
            ui.end_row();
            for c in d.candidates.iter().take(6) {
                ui.label(c.effect.to_string());
                ui.label(c.joint.to_string());
                ui.label(format!(
                    "{:.0} %{}",
                    100.0 * c.improvement,
                    if c.significant {
                        ""
                    } else if !c.plausible() {
                        " (implausible)"
                    } else {
                        " (n.s.)"
                    }
                ))
                .on_hover_text(&c.evidence);
                if ui.button("add").clicked() {
                    send.workbench
                        .write(WorkbenchAction::Add(c.effect, c.joint));
                }
                ui.end_row();
            }
        });
    }
    if bench.history.len() > 1 {
        let pts: Vec<[f64; 2]> = bench
            .history
            .iter()
            .enumerate()
            .map(|(i, r)| [i as f64, r.comparison.headline().0])
            .collect();
        let label = bench.history[0].comparison.headline().1;
        ui.label(format!("{label} per revision"));
        Plot::new("error history").height(120.0).show(ui, |plot| {
            plot.line(Line::new("error", PlotPoints::from(pts.clone())));
            plot.points(Points::new("revisions", PlotPoints::from(pts)).radius(3.0));
        });
        for r in &bench.history {
            let (value, label) = r.comparison.headline();
            ui.label(format!("{}: {label} {value:.3}", r.label));
        }
    }
    // A term of the engineer's own (rig-model.md §3), fitted like a catalogue effect.
    ui.horizontal(|ui| {
        ui.text_edit_singleline(&mut state.term_spec).on_hover_text(
            "JOINT:NAME=EXPRESSION over th, w, u, r, t, e.g. yaw:ripple=-m*sin(24*th+p)",
        );
        ui.text_edit_singleline(&mut state.term_starts)
            .on_hover_text("starting values, e.g. m=1 p=0 (every other parameter starts at 1)");
        if ui.button("add term").clicked() {
            send.workbench.write(WorkbenchAction::AddTerm {
                spec: state.term_spec.clone(),
                starts: state.term_starts.clone(),
            });
        }
    });
    ui.horizontal(|ui| {
        ui.text_edit_singleline(&mut state.model_path);
        if ui.button("save model").clicked() {
            send.workbench
                .write(WorkbenchAction::Save(state.model_path.clone().into()));
        }
    });
}
