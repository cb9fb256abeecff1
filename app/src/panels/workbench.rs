//! Workbench (engineer): load or record a measurement, compare the twin with it, rank the
//! missing effects, add one, watch the error history, save the model. The controls sit in the
//! side panel; [`show_plots`] fills the central area with the plots, large.

use std::sync::Arc;

use bevy_egui::egui;
use egui_plot::{Bar, BarChart, Legend, Line, Plot, PlotPoint, PlotPoints, Points, Text};
use twin::joints::Joint;

use super::{ForceView, PanelState, Requests, Shown, palette};
use crate::lookups::Lookup;
use crate::workbench::{Revision, WorkbenchAction};

pub(super) fn show(ui: &mut egui::Ui, state: &mut PanelState, shown: &Shown, send: &mut Requests) {
    let bench = &*shown.bench;
    ui.heading("Calibration workbench");
    ui.label(
        "Compare the twin with the rig, find the missing effect, add it, watch the error fall.",
    );
    ui.horizontal(|ui| {
        ui.text_edit_singleline(&mut state.measurement_path)
            .on_hover_text("measurement CSV (t, u_*, q_*)");
        if ui
            .button("load")
            .on_hover_text("replace the recordings held by this one")
            .clicked()
        {
            send.workbench
                .write(WorkbenchAction::Load(state.measurement_path.clone().into()));
        }
        if ui
            .button("browse…")
            .on_hover_text("choose the file in the desktop's file dialog")
            .clicked()
        {
            send.workbench.write(WorkbenchAction::Browse { add: false });
        }
    });
    if !bench.recordings.is_empty() {
        ui.horizontal(|ui| {
            let hover = "another recording of the same rig (another day, another excitation): one model is fitted to them all, and the newest judges it";
            if ui.button("add this recording").on_hover_text(hover).clicked() {
                send.workbench.write(WorkbenchAction::AddRecording(
                    state.measurement_path.clone().into(),
                ));
            }
            if ui.button("add…").on_hover_text(hover).clicked() {
                send.workbench.write(WorkbenchAction::Browse { add: true });
            }
        });
    }
    // The measurements loaded last, one click each.
    for path in bench.recent.iter().take(5) {
        let label = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        if ui
            .small_button(format!("open {label}"))
            .on_hover_text(path.display().to_string())
            .clicked()
        {
            state.measurement_path = path.display().to_string();
            send.workbench.write(WorkbenchAction::Load(path.clone()));
        }
    }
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
    if bench.recordings.is_empty() {
        return;
    }
    recordings(ui, bench, send);
    if let Some(last) = bench.history.last() {
        let c = &last.comparison;
        // A joint that never moved has no fit percentage: say so instead of a number.
        let fits: Vec<String> = Joint::ALL
            .into_iter()
            .filter_map(|j| {
                if c.present[j.index()] {
                    Some(format!("{j} {:.0} %", c.fit_percent[j.index()]))
                } else if c.idle[j.index()] {
                    Some(format!("{j} idle"))
                } else {
                    None
                }
            })
            .collect();
        let (value, label) = c.headline();
        ui.label(format!("{label} {value:.3}; fit {}", fits.join(", ")));
    }
    ui.horizontal(|ui| {
        if ui.button("find what is missing").clicked() {
            send.workbench.write(WorkbenchAction::Diagnose);
        }
        if ui
            .button("open the report")
            .on_hover_text("the HTML report of this model on this measurement, in the browser")
            .clicked()
        {
            send.workbench.write(WorkbenchAction::OpenReport);
        }
    });
    if let Some(d) = &bench.diagnosis {
        // The verdict per joint before the candidates: never "nothing missing" while a joint
        // is unexplained.
        for v in &d.verdicts {
            ui.colored_label(
                verdict_colour(v.state),
                format!("{}: {}", v.joint, v.state.name()),
            )
            .on_hover_text(&v.text);
            // A drive that gave way comes before any force: no term of the model can follow it.
            if let Some(g) = &v.gave_way {
                ui.small(g.describe(v.joint));
            }
            // Where a failing joint's force error lines up: the first thing to look at.
            if v.state != identify::VerdictState::Explained
                && let Some(f) = d.forces.iter().find(|f| f.joint == v.joint)
            {
                ui.small(f.summary());
            }
        }
        // Effects the model has that no longer earn their place (or that a look-alike does
        // better), one click to take out or swap.
        for r in d.reexamined.iter().filter(|r| r.offered) {
            ui.horizontal(|ui| {
                let reading = match r.replacement {
                    Some(k) if r.rival => format!("{k} fits better"),
                    _ => "not needed".to_string(),
                };
                ui.label(format!("{} on {}: {reading}", r.effect, r.joint))
                    .on_hover_text(&r.text);
                let label = match r.replacement {
                    Some(k) if r.rival => format!("swap for {k}"),
                    Some(k) => format!("replace by {k}"),
                    None => "take it out".to_string(),
                };
                if ui.button(label).clicked() {
                    send.workbench.write(WorkbenchAction::Remove {
                        effect: r.effect,
                        joint: r.joint,
                        replacement: r.replacement,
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
                // A candidate judged with an effect in its simpler form says so: the
                // button applies the swap with it.
                let add = if c.replaced.is_empty() {
                    ui.button("add")
                } else {
                    let swaps: Vec<String> = c
                        .replaced
                        .iter()
                        .map(|(old, simpler)| format!("{old} → {simpler}"))
                        .collect();
                    ui.button(format!("add ({})", swaps.join(", ")))
                };
                if add.clicked() {
                    send.workbench
                        .write(WorkbenchAction::Add(c.effect, c.joint));
                }
                ui.end_row();
            }
        });
    }
    if let Some(r) = &bench.repeatability {
        repeatability(ui, r, bench.recordings.len());
    }
    if bench.history.len() > 1 {
        for r in &bench.history {
            let (value, label) = r.comparison.headline();
            ui.label(format!("{}: {label} {value:.3}", r.label));
        }
    }
    if let Some(last) = bench.history.last().filter(|r| !r.parameters.is_empty()) {
        fitted_parameters(ui, last);
    }
    // A term of the engineer's own (rig-model.md §3), fitted like a catalogue effect.
    ui.horizontal(|ui| {
        ui.add(egui::TextEdit::singleline(&mut state.term_spec).desired_width(170.0))
            .on_hover_text(
                "JOINT:NAME=EXPRESSION over th, w, u, r, t and other joints' th_J, w_J, u_J, e.g. yaw:ripple=-m*sin(24*th+p)",
            );
        ui.add(egui::TextEdit::singleline(&mut state.term_starts).desired_width(80.0))
            .on_hover_text("a starting value for every parameter of the term, e.g. m=1 p=0");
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

/// The recordings held: which estimate and which validates, one click to change it or set
/// one aside; with two or more, the repeatability check.
fn recordings(ui: &mut egui::Ui, bench: &crate::workbench::Workbench, send: &mut Requests) {
    let several = bench.recordings.len() > 1;
    egui::Grid::new("recordings").striped(true).show(ui, |ui| {
        for (k, r) in bench.recordings.iter().enumerate() {
            let m = &r.measurement;
            let name = std::path::Path::new(&r.name)
                .file_name()
                .map_or_else(|| r.name.clone(), |n| n.to_string_lossy().into_owned());
            ui.label(format!("#{}", k + 1));
            ui.label(name).on_hover_text(&r.name);
            ui.label(format!(
                "{:.1} s at {:.0} ms",
                m.len() as f64 * m.period,
                m.period * 1e3
            ));
            let validates = k == bench.validate_on;
            let role = match (several, validates) {
                (false, _) => "first 70 % estimates, last 30 % validates",
                (true, true) => "validates",
                (true, false) => "estimates",
            };
            ui.label(role);
            if several
                && !validates
                && ui
                    .small_button("validate on this")
                    .on_hover_text("judge the model on this recording; the others estimate it")
                    .clicked()
            {
                send.workbench.write(WorkbenchAction::ValidateOn(k));
            }
            if several && ui.small_button("set aside").clicked() {
                send.workbench.write(WorkbenchAction::RemoveRecording(k));
            }
            ui.end_row();
        }
    });
    if several
        && ui
            .button("check repeatability")
            .on_hover_text(
                "fit the model to each recording alone and compare every parameter with its standard error: agree, disagree (the rig changed, or an effect is missing) or undetermined",
            )
            .clicked()
    {
        send.workbench.write(WorkbenchAction::Repeatability);
    }
}

/// Per parameter, what the recordings say of it, and each recording's own fit.
fn repeatability(ui: &mut egui::Ui, r: &identify::Repeatability, recordings: usize) {
    egui::CollapsingHeader::new("repeatability (each recording fitted alone)")
        .default_open(true)
        .show(ui, |ui| {
            egui::Grid::new("repeatability")
                .striped(true)
                .show(ui, |ui| {
                    ui.strong("joint");
                    ui.strong("parameter");
                    ui.strong("verdict");
                    for k in 0..recordings {
                        ui.strong(format!("#{}", k + 1));
                    }
                    ui.end_row();
                    for p in &r.parameters {
                        ui.label(p.joint.name());
                        ui.label(&p.name);
                        let colour = match p.agreement {
                            identify::Agreement::Agree => palette::EXPLAINED,
                            identify::Agreement::Disagree => palette::MISSING,
                            identify::Agreement::Undetermined => palette::UNEXPLAINED,
                        };
                        ui.colored_label(colour, p.agreement.name())
                            .on_hover_text(&p.text);
                        for f in &p.fits {
                            ui.label(match f {
                                Some(f) if f.is_determined() => {
                                    format!("{:.4} ± {:.1e}", f.value, f.std_error)
                                }
                                Some(f) => format!("{:.4} (no error)", f.value),
                                None => "-".to_string(),
                            });
                        }
                        ui.end_row();
                    }
                });
        });
}

fn verdict_colour(state: identify::VerdictState) -> egui::Color32 {
    match state {
        identify::VerdictState::Explained => palette::EXPLAINED,
        identify::VerdictState::Missing => palette::MISSING,
        identify::VerdictState::Unexplained => palette::UNEXPLAINED,
    }
}

/// The central area while the workbench is open: the verdict per joint on top; measured
/// against the twin for every joint the recording holds (time axes linked); beside each, its
/// force error against the quantity it lines up with best; the candidates as bars and the
/// error by revision below.
/// The ±band of white noise (99 %) over a correlation plot.
fn band_lines(plot: &mut egui_plot::PlotUi, band: f64) {
    plot.hline(egui_plot::HLine::new("99 % band", band));
    plot.hline(egui_plot::HLine::new("99 % band", -band));
}

pub(super) fn show_plots(
    ui: &mut egui::Ui,
    state: &mut PanelState,
    shown: &Shown,
    send: &mut Requests,
) {
    let bench = &*shown.bench;
    let name = bench.recordings_label();
    let Some(m) = bench.shown().map(|r| &r.measurement) else {
        ui.centered_and_justified(|ui| {
            ui.heading(
                "Load a measurement (type its path on the left, press browse…, or drop the CSV on the window) to compare the twin with it.",
            );
        });
        return;
    };
    let key = bench.changes;
    if state.overlay_asked != Some(key) {
        send.lookup.write(Lookup::Overlay {
            key,
            model: bench.model.clone(),
            measurement: Arc::new(m.clone()),
        });
        state.overlay_asked = Some(key);
    }
    let diagnosis = bench.diagnosis.as_ref();
    ui.horizontal_wrapped(|ui| {
        ui.strong(&name);
        if let Some(d) = diagnosis {
            for v in &d.verdicts {
                ui.separator();
                ui.label(
                    egui::RichText::new(format!("{}: {}", v.joint, v.state.name()))
                        .size(18.0)
                        .strong()
                        .color(verdict_colour(v.state)),
                )
                .on_hover_text(&v.text);
            }
        } else {
            ui.label("(press \"find what is missing\" for the verdict per joint)");
        }
    });
    // What the right column's plots are against.
    ui.horizontal_wrapped(|ui| {
        ui.label("force error against:");
        ui.selectable_value(
            &mut state.force_view,
            ForceView::BestAligned,
            "what it lines up with",
        );
        for q in identify::Quantity::ALL {
            ui.selectable_value(&mut state.force_view, ForceView::Against(q), q.name());
        }
        ui.selectable_value(
            &mut state.force_view,
            ForceView::CommandLags,
            "command at lags (residual)",
        );
        ui.selectable_value(
            &mut state.force_view,
            ForceView::Autocorrelation,
            "residual autocorrelation",
        );
    });
    let joints: Vec<Joint> = m.joints().collect();
    let rows = joints.len() as f32 + 1.0;
    // Room for each plot's axis labels and the spacing between plots.
    let height = ((ui.available_height() - 30.0) / rows - 18.0).clamp(80.0, 260.0);
    let overlay = shown.answers.overlay.as_ref().filter(|o| o.key == key);
    ui.columns(2, |columns| {
        // Left: measured against the twin, every joint, time axes linked; the error by revision.
        let ui = &mut columns[0];
        for &j in &joints {
            let (scale, unit) = j.display_unit();
            Plot::new(("measured and twin", j.index()))
                .height(height)
                .legend(Legend::default())
                .link_axis("workbench time", [true, false])
                .y_axis_label(format!("{j} ({unit})"))
                .show(ui, |plot| {
                    if let Some((_, measured, simulated)) =
                        overlay.and_then(|o| o.joints.iter().find(|(k, _, _)| *k == j))
                    {
                        let scaled = |pts: &[[f64; 2]]| -> Vec<[f64; 2]> {
                            pts.iter().map(|p| [p[0], p[1] * scale]).collect()
                        };
                        plot.line(Line::new("measured", PlotPoints::from(scaled(measured))));
                        plot.line(Line::new("twin", PlotPoints::from(scaled(simulated))));
                    }
                });
        }
        let (_, label) = bench.history[0].comparison.headline();
        let pts: Vec<[f64; 2]> = bench
            .history
            .iter()
            .enumerate()
            .map(|(i, r)| [i as f64, r.comparison.headline().0])
            .collect();
        Plot::new("error history")
            .height(height)
            .x_axis_label(format!("revision ({label})"))
            .include_y(0.0)
            .show(ui, |plot| {
                plot.line(Line::new("error", PlotPoints::from(pts.clone())));
                plot.points(Points::new("revisions", PlotPoints::from(pts)).radius(4.0));
            });
        // Right: each joint's force error against what it lines up with; the candidates.
        let ui = &mut columns[1];
        for &j in &joints {
            let (scale, unit) = j.display_unit();
            let Some(f) = diagnosis.and_then(|d| d.forces.iter().find(|f| f.joint == j)) else {
                ui.allocate_ui(egui::vec2(ui.available_width(), height), |ui| {
                    ui.label(format!("{j}: the force error comes with the diagnosis"));
                });
                continue;
            };
            if state.force_view == ForceView::Autocorrelation {
                let Some(w) = diagnosis
                    .and_then(|d| d.verdicts.iter().find(|v| v.joint == j))
                    .map(|v| &v.whiteness)
                else {
                    continue;
                };
                let bars: Vec<Bar> = w
                    .autocorrelation
                    .iter()
                    .map(|&(lag, r)| {
                        Bar::new(lag as f64, r).width(0.7).fill(if r.abs() > w.band {
                            palette::STANDS_OUT
                        } else {
                            palette::BACKGROUND
                        })
                    })
                    .collect();
                Plot::new(("autocorrelation", j.index()))
                    .height(height)
                    .x_axis_label(format!(
                        "{j}: residual autocorrelation by lag (samples), {}/{} outside the 99 % band{}",
                        w.lags_outside,
                        w.autocorrelation.len(),
                        if w.is_white() { " (white)" } else { "" }
                    ))
                    .include_y(1.0)
                    .include_y(-0.2)
                    .show(ui, |plot| {
                        plot.bar_chart(BarChart::new("autocorrelation", bars));
                        band_lines(plot, w.band);
                    });
                continue;
            }
            if state.force_view == ForceView::CommandLags {
                // As MATLAB's `resid`: the residual against the command `lag` earlier.
                let cross: Vec<[f64; 2]> = f
                    .command_cross
                    .iter()
                    .map(|&(lag, r)| [lag * 1000.0, r])
                    .collect();
                let outside = f.command_cross.iter().filter(|(_, r)| r.abs() > f.band).count();
                Plot::new(("command lags", j.index()))
                    .height(height)
                    .legend(Legend::default())
                    .x_axis_label(format!(
                        "{j}: residual vs the command, lag (ms); {outside} of {} lags outside the 99 % band",
                        f.command_cross.len()
                    ))
                    .show(ui, |plot| {
                        plot.line(Line::new("correlation", PlotPoints::from(cross)));
                        band_lines(plot, f.band);
                    });
                continue;
            }
            // The quantity chosen, or the one that lines up best (the largest share when none
            // does).
            let chosen = match state.force_view {
                ForceView::Against(q) => Some(q),
                _ => None,
            };
            let best = chosen
                .or_else(|| f.lined_up().first().map(|a| a.quantity))
                .or_else(|| {
                    f.alignments
                        .iter()
                        .max_by(|a, b| a.share.total_cmp(&b.share))
                        .map(|a| a.quantity)
                })
                .unwrap_or(identify::Quantity::Angle);
            let a = f.alignment(best);
            let ys = if best == identify::Quantity::AngleWithDirection {
                &f.error_with_direction
            } else {
                &f.error
            };
            let xs = f.quantity(best);
            let x_scale = match best {
                identify::Quantity::SinceReversal | identify::Quantity::Time => 1.0,
                _ => scale,
            };
            let stride = (xs.len() / 2000).max(1);
            let points: Vec<[f64; 2]> = xs
                .iter()
                .zip(ys)
                .step_by(stride)
                .map(|(x, y)| [x * x_scale, y * scale])
                .collect();
            let curve: Vec<[f64; 2]> = identify::binned_means(xs, ys)
                .into_iter()
                .map(|(x, y, _)| [x * x_scale, y * scale])
                .collect();
            let colour = if a.lines_up {
                palette::STANDS_OUT
            } else {
                palette::BACKGROUND
            };
            Plot::new(("force error", j.index()))
                .height(height)
                .legend(Legend::default())
                .x_axis_label(format!(
                    "{j}: force error ({unit}/s²) against {}, {:.0} %{}",
                    best.name(),
                    100.0 * a.share,
                    if a.lines_up { ": lines up" } else { "" }
                ))
                .show(ui, |plot| {
                    plot.points(
                        Points::new("force error", PlotPoints::from(points))
                            .radius(1.0)
                            .color(colour),
                    );
                    plot.line(Line::new("binned mean", PlotPoints::from(curve)));
                });
        }
        match diagnosis {
            Some(d) => {
                let top: Vec<_> = d.candidates.iter().take(8).collect();
                let n = top.len();
                let bars: Vec<Bar> = top
                    .iter()
                    .enumerate()
                    .map(|(k, c)| {
                        Bar::new((n - k) as f64, 100.0 * c.improvement.max(0.0))
                            .name(format!("{} on {}", c.effect, c.joint))
                            .fill(if c.significant {
                                palette::STANDS_OUT
                            } else {
                                palette::BACKGROUND
                            })
                    })
                    .collect();
                Plot::new("candidates")
                    .height(height)
                    .x_axis_label(
                        "% of the joint's error each candidate removes (red: significant)",
                    )
                    .show_axes([true, false])
                    .include_x(130.0)
                    .show(ui, |plot| {
                        plot.bar_chart(BarChart::new("candidates", bars).horizontal());
                        for (k, c) in top.iter().enumerate() {
                            plot.text(
                                Text::new(
                                    "names",
                                    PlotPoint::new(
                                        (100.0 * c.improvement).clamp(0.0, 100.0) + 1.5,
                                        (n - k) as f64,
                                    ),
                                    format!(
                                        "{} on {}: {:.0} %",
                                        c.effect,
                                        c.joint,
                                        100.0 * c.improvement
                                    ),
                                )
                                .anchor(egui::Align2::LEFT_CENTER),
                            );
                        }
                    });
            }
            None => {
                ui.label("the ranked candidates come with the diagnosis");
            }
        }
    });
}

/// The last fit's parameters with their standard errors; a fit the data could not resolve
/// says so instead of printing numbers it does not have.
fn fitted_parameters(ui: &mut egui::Ui, revision: &Revision) {
    egui::CollapsingHeader::new("fitted parameters (± standard error)")
        .default_open(true)
        .show(ui, |ui| {
            egui::Grid::new("fitted parameters").show(ui, |ui| {
                for (joint, parameters) in &revision.parameters {
                    ui.label(joint.name());
                    let text: Vec<String> = parameters.iter().map(ToString::to_string).collect();
                    ui.label(text.join(", "));
                    ui.end_row();
                }
            });
            if revision
                .parameters
                .iter()
                .flat_map(|(_, p)| p)
                .any(|p| !p.is_determined())
            {
                ui.label(identify::NOT_DETERMINED_NOTE);
            }
        });
}
