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
        ui.label(format!(
            "tip error {:.2} mm; fit per joint {:.0} / {:.0} / {:.0} / {:.0} %",
            last.comparison.tip_rmse_mm,
            last.comparison.fit_percent[0],
            last.comparison.fit_percent[1],
            last.comparison.fit_percent[2],
            last.comparison.fit_percent[3]
        ));
    }
    // Overlay: measured against the model's free run, one joint.
    egui::ComboBox::from_label("joint")
        .selected_text(Joint::ALL[state.overlay_joint].to_string())
        .show_ui(ui, |ui| {
            for (i, j) in Joint::ALL.iter().enumerate() {
                ui.selectable_value(&mut state.overlay_joint, i, j.to_string());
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
                    if c.significant { "" } else { " (n.s.)" }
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
            .map(|(i, r)| [i as f64, r.comparison.tip_rmse_mm])
            .collect();
        ui.label("tip error per revision (mm)");
        Plot::new("error history").height(120.0).show(ui, |plot| {
            plot.line(Line::new("tip RMSE", PlotPoints::from(pts.clone())));
            plot.points(Points::new("revisions", PlotPoints::from(pts)).radius(3.0));
        });
        for r in &bench.history {
            ui.label(format!("{}: {:.3} mm", r.label, r.comparison.tip_rmse_mm));
        }
    }
    ui.horizontal(|ui| {
        ui.text_edit_singleline(&mut state.model_path);
        if ui.button("save model").clicked() {
            send.workbench
                .write(WorkbenchAction::Save(state.model_path.clone().into()));
        }
    });
}
