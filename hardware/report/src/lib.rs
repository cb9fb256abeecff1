//! The calibration report: an HTML page with PNG plots, for a person to see where the model
//! fails and what is missing without reading numbers. `rig calibrate report` and the
//! station's workbench ("Open the report") both call [`write`]; [`history`] is the
//! calibration history it draws the error by revision from.

pub mod history;

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use identify::{self, Data, Diagnosis, JointDiagnostics};
use plotters::prelude::*;
use twin::actuator::ActuatorModel;
use twin::joints::Joint;

struct Panel {
    title: String,
    x_label: String,
    y_label: String,
    /// Each series: name, colour, points, drawn as a line (true) or dots.
    series: Vec<(String, RGBColor, Vec<(f64, f64)>, bool)>,
    /// A vertical marker (the estimation / validation split).
    marker: Option<f64>,
}

fn draw_panels(path: &Path, columns: usize, panels: &[Panel]) -> Result<()> {
    let rows = panels.len().div_ceil(columns);
    let root = plots::canvas(path, (560 * columns as u32, 300 * rows as u32))?;
    let areas = root.split_evenly((rows, columns));
    for (area, panel) in areas.iter().zip(panels) {
        let (x0, x1) =
            plots::padded_range(panel.series.iter().flat_map(|s| s.2.iter().map(|p| p.0)));
        let (y0, y1) =
            plots::padded_range(panel.series.iter().flat_map(|s| s.2.iter().map(|p| p.1)));
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, ("sans-serif", 18))
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(64)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(plots::draw_error(path))?;
        chart
            .configure_mesh()
            .x_desc(panel.x_label.as_str())
            .y_desc(panel.y_label.as_str())
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(plots::draw_error(path))?;
        if let Some(x) = panel.marker {
            chart
                .draw_series(LineSeries::new(
                    [(x, y0), (x, y1)],
                    BLACK.mix(0.4).stroke_width(1),
                ))
                .map_err(plots::draw_error(path))?;
        }
        for (name, colour, points, line) in &panel.series {
            let colour = *colour;
            if *line {
                let drawn = chart
                    .draw_series(LineSeries::new(
                        points.iter().copied(),
                        colour.stroke_width(1),
                    ))
                    .map_err(plots::draw_error(path))?;
                // An unnamed series (the second edge of a band) stays out of the legend.
                if !name.is_empty() {
                    drawn
                        .label(name.as_str())
                        .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour));
                }
            } else {
                chart
                    .draw_series(
                        points
                            .iter()
                            .map(|&p| Circle::new(p, 1, colour.mix(0.35).filled())),
                    )
                    .map_err(plots::draw_error(path))?
                    .label(name.as_str())
                    .legend(move |(x, y)| Circle::new((x + 8, y), 3, colour.filled()));
            }
        }
        if panel.series.len() > 1 {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK.mix(0.3))
                .label_font(("sans-serif", 13))
                .draw()
                .map_err(plots::draw_error(path))?;
        }
    }
    root.present().map_err(plots::draw_error(path))?;
    Ok(())
}

fn scaled(xs: &[f64], xscale: f64, ys: &[f64], yscale: f64) -> Vec<(f64, f64)> {
    xs.iter()
        .zip(ys)
        .map(|(x, y)| (x * xscale, y * yscale))
        .collect()
}

fn residual_panels(
    diags: &[JointDiagnostics],
    x_label: &str,
    x_of: impl Fn(&JointDiagnostics) -> (Vec<f64>, f64),
    which: &[Joint],
) -> Vec<Panel> {
    diags
        .iter()
        .filter(|d| which.contains(&d.joint))
        .map(|d| {
            let (scale, unit) = d.joint.display_unit();
            let (xs, xscale) = x_of(d);
            Panel {
                title: format!("{}", d.joint),
                x_label: x_label.to_string(),
                y_label: format!("residual ({unit})"),
                series: vec![(
                    "residual".into(),
                    RED,
                    scaled(&xs, xscale, &d.residual, scale),
                    false,
                )],
                marker: None,
            }
        })
        .collect()
}

/// The recordings a report is about: the ones that estimate (one, or several fitted
/// together), and the one that validates when it is another file.
pub struct Sources<'a> {
    /// At least one.
    pub data: &'a [&'a Path],
    pub validate: Option<&'a Path>,
    pub model: Option<&'a Path>,
}

pub fn write(
    dir: &Path,
    sources: &Sources<'_>,
    data: &Data<'_>,
    model: &ActuatorModel,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let Some(&data_path) = sources.data.first() else {
        anyhow::bail!("a report needs the recording it is about");
    };
    let model_path = sources.model;
    let m = data.validate;
    let diagnosis: Diagnosis = identify::diagnose_data(model, data);
    let diags = identify::diagnostics_data(&diagnosis.baseline_model, data);
    // On a separate validation file the whole plot is validation: no split to mark.
    let split_time = data.validate_range.start as f64 * m.period;

    // 1. Measured against simulated, with the estimation/validation split marked.
    let overlay: Vec<Panel> = diags
        .iter()
        .map(|d| {
            let (scale, unit) = d.joint.display_unit();
            Panel {
                title: format!("{}: measured and simulated", d.joint),
                x_label: "time (s)".into(),
                y_label: format!("position ({unit})"),
                series: vec![
                    (
                        "measured".into(),
                        BLUE,
                        scaled(&d.time, 1.0, &d.measured, scale),
                        true,
                    ),
                    (
                        "model".into(),
                        RED,
                        scaled(&d.time, 1.0, &d.simulated, scale),
                        true,
                    ),
                ],
                marker: Some(split_time),
            }
        })
        .collect();
    draw_panels(&dir.join("overlay.png"), 2, &overlay)?;
    let all: Vec<Joint> = data.joints().collect();
    let mut over_time = residual_panels(&diags, "time (s)", |d| (d.time.clone(), 1.0), &all);
    for p in &mut over_time {
        p.marker = Some(split_time);
    }
    draw_panels(&dir.join("residual_time.png"), 2, &over_time)?;
    draw_panels(
        &dir.join("residual_velocity.png"),
        2,
        &residual_panels(
            &diags,
            "measured velocity (units/s)",
            |d| (d.velocity.clone(), 1.0),
            &all,
        ),
    )?;
    draw_panels(
        &dir.join("residual_reversal.png"),
        2,
        &residual_panels(
            &diags,
            "time since the command reversed (ms)",
            |d| {
                (
                    d.since_reversal.iter().map(|t| t.min(0.3)).collect(),
                    1000.0,
                )
            },
            &all,
        ),
    )?;
    draw_panels(
        &dir.join("residual_angle.png"),
        2,
        &residual_panels(
            &diags,
            "measured angle (deg)",
            |d| (d.measured.clone(), d.joint.display_unit().0),
            &all,
        ),
    )?;
    draw_panels(
        &dir.join("residual_acceleration.png"),
        2,
        &residual_panels(
            &diags,
            "measured acceleration (units/s²)",
            |d| (d.acceleration.clone(), 1.0),
            &all,
        ),
    )?;
    let lags: Vec<Panel> = diags
        .iter()
        .map(|d| Panel {
            title: format!("{}", d.joint),
            x_label: "lag (ms)".into(),
            y_label: "correlation".into(),
            series: vec![(
                "residual rate vs command".into(),
                BLUE,
                d.command_correlation
                    .iter()
                    .map(|&(l, r)| (l * 1000.0, r))
                    .collect(),
                true,
            )],
            marker: None,
        })
        .collect();
    draw_panels(&dir.join("command_correlation.png"), 2, &lags)?;
    for f in &diagnosis.forces {
        draw_forces(&dir.join(format!("force_{}.png", f.joint)), f, &diagnosis)?;
    }
    draw_candidates(&dir.join("candidates.png"), &diagnosis)?;
    let deflections = deflection_panels(data, &diagnosis.baseline_model);
    if !deflections.is_empty() {
        draw_panels(&dir.join("deflection.png"), 2, &deflections)?;
    }
    let history = read_history(model_path, data_path, dir)?;
    if history.len() > 1 {
        draw_history(&dir.join("history.png"), &history)?;
    }
    let html = page(sources, data, &diagnosis, history.len() > 1);
    twin::error::write_text(&dir.join("index.html"), &html)?;
    Ok(())
}

/// One joint's force error against each quantity (points, and their binned mean as a line),
/// the free-run residual's autocorrelation and the force error's correlation with the command
/// at lags, each with its 99 % band.
fn draw_forces(path: &Path, f: &identify::ForceDiagnostics, d: &Diagnosis) -> Result<()> {
    let (scale, unit) = f.joint.display_unit();
    let mut panels: Vec<Panel> = identify::Quantity::ALL
        .iter()
        .map(|&q| {
            let (xs, xscale, x_label) = match q {
                identify::Quantity::Angle => (f.quantity(q), scale, format!("angle ({unit})")),
                identify::Quantity::AngleWithDirection => (
                    f.quantity(q),
                    scale,
                    format!("angle ({unit}); error × direction of motion"),
                ),
                identify::Quantity::Velocity => {
                    (f.quantity(q), scale, format!("velocity ({unit}/s)"))
                }
                identify::Quantity::Command => {
                    (f.quantity(q), scale, format!("command ({unit}/s)"))
                }
                identify::Quantity::SinceReversal => (
                    f.quantity(q),
                    1000.0,
                    "time since the command reversed (ms)".to_string(),
                ),
                identify::Quantity::Time => (f.quantity(q), 1.0, "time (s)".to_string()),
            };
            let a = f.alignment(q);
            let clipped: Vec<f64> = if q == identify::Quantity::SinceReversal {
                xs.iter().map(|t| t.min(1.0)).collect()
            } else {
                xs.to_vec()
            };
            let ys = if q == identify::Quantity::AngleWithDirection {
                &f.error_with_direction
            } else {
                &f.error
            };
            let curve: Vec<(f64, f64)> = identify::binned_means(&clipped, ys)
                .into_iter()
                .map(|(x, y, _)| (x * xscale, y * scale))
                .collect();
            Panel {
                title: format!(
                    "{} {}: {:.0} %{}{}",
                    f.joint,
                    q.name(),
                    100.0 * a.share,
                    if a.chance > 0.0 {
                        format!(" (chance {:.0} %)", 100.0 * a.chance)
                    } else {
                        String::new()
                    },
                    if a.lines_up { "  LINES UP" } else { "" }
                ),
                x_label,
                y_label: format!("force error ({unit}/s²)"),
                series: vec![
                    (
                        "force error".into(),
                        if a.lines_up {
                            RED
                        } else {
                            RGBColor(120, 120, 120)
                        },
                        scaled(&clipped, xscale, ys, scale),
                        false,
                    ),
                    ("binned mean".into(), BLACK, curve, true),
                ],
                marker: None,
            }
        })
        .collect();
    let band = |lo: f64, hi: f64, b: f64| {
        vec![
            ("99 % band".to_string(), BLUE, vec![(lo, b), (hi, b)], true),
            (String::new(), BLUE, vec![(lo, -b), (hi, -b)], true),
        ]
    };
    if let Some(v) = d.verdicts.iter().find(|v| v.joint == f.joint) {
        let w = &v.whiteness;
        let last = w.autocorrelation.last().map_or(1.0, |a| a.0 as f64);
        let mut series = vec![(
            "autocorrelation".to_string(),
            RED,
            w.autocorrelation
                .iter()
                .map(|&(lag, r)| (lag as f64, r))
                .collect(),
            true,
        )];
        series.extend(band(1.0, last, w.band));
        panels.push(Panel {
            title: format!(
                "{}: residual autocorrelation ({} lags outside)",
                f.joint, w.lags_outside
            ),
            x_label: "lag (samples)".into(),
            y_label: "autocorrelation".into(),
            series,
            marker: None,
        });
    }
    let (lo, hi) = (
        f.command_cross.first().map_or(0.0, |c| c.0 * 1000.0),
        f.command_cross.last().map_or(0.0, |c| c.0 * 1000.0),
    );
    let mut series = vec![(
        "residual vs earlier command".to_string(),
        RED,
        f.command_cross
            .iter()
            .map(|&(l, r)| (l * 1000.0, r))
            .collect(),
        true,
    )];
    series.extend(band(lo, hi, f.band));
    panels.push(Panel {
        title: format!("{}: cross-correlation with the command", f.joint),
        x_label: "lag (ms)".into(),
        y_label: "correlation".into(),
        series,
        marker: None,
    });
    draw_panels(path, 4, &panels)
}

/// Per joint with a motor-side encoder in the validation recording: the transmission's
/// deflection (motor side less load side, each less its mean: the motor encoder's zero is its
/// own) against the load's acceleration, which is the force the transmission carries per
/// unit of the load's inertia; measured, and as the model has it. A linear spring is a line
/// of slope 1/(2πf)², a dead band a flat stretch across zero, friction in the transmission a
/// loop.
fn deflection_panels(data: &Data<'_>, model: &ActuatorModel) -> Vec<Panel> {
    let m = data.validate;
    let range = data.validate_range.clone();
    let period = m.period;
    // The acceleration over five samples either side, so that encoder noise does not swamp it.
    let acceleration = |q: &[f64], i: usize| {
        let k = 5;
        if i < k || i + k >= q.len() {
            return None;
        }
        Some((q[i + k] - 2.0 * q[i] + q[i - k]) / (k as f64 * period).powi(2))
    };
    let pairs = |load: &[f64], motor: &[f64]| -> Vec<(f64, f64)> {
        let n = range.len().max(1) as f64;
        let mean = range.clone().map(|i| motor[i] - load[i]).sum::<f64>() / n;
        range
            .clone()
            .filter_map(|i| Some((acceleration(load, i)?, motor[i] - load[i] - mean)))
            .collect()
    };
    let mut panels = Vec::new();
    for joint in data.joints() {
        let Some(motor) = &m.motor[joint.index()] else {
            continue;
        };
        let j = joint.index();
        let load: Vec<f64> = m.positions.iter().map(|q| q[j]).collect();
        let (sim_load, sim_motor) = twin::actuator::simulate_joints_sides_from(
            &[model.joint(joint)],
            &[load[0]],
            &[m.initial_reference()[j]],
            &m.commands.iter().map(|u| u[j]).collect::<Vec<_>>(),
            None,
            period,
            true,
        );
        let (scale, unit) = joint.display_unit();
        let scaled_pairs = |p: Vec<(f64, f64)>| -> Vec<(f64, f64)> {
            p.into_iter().map(|(a, d)| (a * scale, d * scale)).collect()
        };
        panels.push(Panel {
            title: format!("{joint}: transmission deflection against the force it carries"),
            x_label: format!("load acceleration ({unit}/s²)"),
            y_label: format!("motor side − load side ({unit})"),
            series: vec![
                (
                    "measured".into(),
                    BLUE,
                    scaled_pairs(pairs(&load, motor)),
                    false,
                ),
                (
                    "model".into(),
                    RED,
                    scaled_pairs(pairs(&sim_load[0], &sim_motor[0])),
                    false,
                ),
            ],
            marker: None,
        });
    }
    panels
}

fn draw_candidates(path: &Path, d: &Diagnosis) -> Result<()> {
    // Best on top: bar k from the top is candidate k.
    let shown: Vec<_> = d.candidates.iter().take(12).collect();
    let n = shown.len().max(1);
    let root = plots::canvas(path, (1120, 60 + 30 * n as u32))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "validation error each candidate removes (red: significant)",
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(34)
        .y_label_area_size(10)
        .build_cartesian_2d(0.0..100.0, 0.0..n as f64)
        .map_err(plots::draw_error(path))?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(0)
        .x_desc("% of the joint's error removed")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(plots::draw_error(path))?;
    for (k, c) in shown.iter().enumerate() {
        let top = (n - k) as f64;
        let width = (100.0 * c.improvement).clamp(0.0, 100.0);
        let colour = if c.significant {
            RGBColor(210, 40, 40)
        } else {
            RGBColor(160, 160, 160)
        };
        chart
            .draw_series([Rectangle::new(
                [(0.0, top - 0.85), (width, top - 0.15)],
                colour.filled(),
            )])
            .map_err(plots::draw_error(path))?;
        let label = format!(
            "{} on {}  {:.0} %",
            c.effect,
            c.joint,
            100.0 * c.improvement
        );
        let x = if width > 60.0 { 1.0 } else { width + 1.0 };
        let style = TextStyle::from(("sans-serif", 14).into_font()).color(if width > 60.0 {
            &WHITE
        } else {
            &BLACK
        });
        chart
            .draw_series([Text::new(label, (x, top - 0.3), style)])
            .map_err(plots::draw_error(path))?;
    }
    root.present().map_err(plots::draw_error(path))?;
    Ok(())
}

/// (revision, tip RMSE mm) from the calibration history beside the model, the report or the
/// data, whichever has one. A history that cannot be read is an error naming its line.
fn read_history(
    model_path: Option<&Path>,
    data_path: &Path,
    dir: &Path,
) -> Result<Vec<(f64, f64)>> {
    let mut candidates = Vec::new();
    if let Some(m) = model_path {
        candidates.push(history::path_beside(m));
    }
    candidates.push(dir.join(history::FILE_NAME));
    candidates.push(history::path_beside(data_path));
    let Some(path) = candidates.iter().find(|p| p.is_file()) else {
        return Ok(Vec::new());
    };
    Ok(history::read(path)?
        .iter()
        .filter_map(|r| Some((r.revision as f64, r.validation.tip_rmse_mm?)))
        .collect())
}

fn draw_history(path: &Path, history: &[(f64, f64)]) -> Result<()> {
    let panel = Panel {
        title: "tool-tip validation error by model revision".into(),
        x_label: "revision".into(),
        y_label: "tip RMSE (mm)".into(),
        series: vec![("tip RMSE".into(), BLUE, history.to_vec(), true)],
        marker: None,
    };
    draw_panels(path, 1, &[panel])
}

fn page(sources: &Sources<'_>, data: &Data<'_>, d: &Diagnosis, with_history: bool) -> String {
    let m = data.estimate;
    let mut h = String::new();
    let esc = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>Calibration report</title>\
         <style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}}\
         .verdict{{font-size:1.4em;padding:.6em 1em;border-radius:6px}}.missing{{background:#fde2e2}}.ok{{background:#e2f5e2}}\
         table{{border-collapse:collapse}}td,th{{padding:.25em .8em;border-bottom:1px solid #ddd;text-align:right}}\
         td:first-child,th:first-child{{text-align:left}}img{{max-width:100%}}figcaption{{color:#555;margin-bottom:2em}}</style></head><body>"
    );
    let names: Vec<String> = sources
        .data
        .iter()
        .map(|p| format!("<code>{}</code>", esc(&p.display().to_string())))
        .collect();
    let samples = m.len() + data.more_estimates.iter().map(|e| e.len()).sum::<usize>();
    let joints: Vec<&str> = data.joints().map(|j| j.name()).collect();
    let _ = write!(
        h,
        "<h1>Calibration report</h1><p>{} {}: {} samples at {} ms ({:.1} s) of {}.",
        if names.len() > 1 {
            "Measurements"
        } else {
            "Measurement"
        },
        names.join(" + "),
        samples,
        m.period * 1000.0,
        samples as f64 * m.period,
        joints.join(", ")
    );
    match sources.validate {
        Some(v) => {
            let _ = write!(
                h,
                " Parameters are estimated on the whole of {}; errors are of a free-run simulation of <code>{}</code> ({} samples), a recording the fit never saw.</p>",
                if names.len() > 1 {
                    "each, each simulated from its own start"
                } else {
                    "it"
                },
                esc(&v.display().to_string()),
                data.validate.len()
            );
        }
        None => {
            let _ = write!(
                h,
                " Errors are of a free-run simulation on the last 30&nbsp;% of the file; parameters are estimated on the first 70&nbsp;%.</p>"
            );
        }
    }
    // The data, the validation file and the model the diagnosis ran on, so that the
    // command fits the term onto this model.
    let data_arg = format!(
        "{}{}{}",
        sources
            .data
            .iter()
            .map(|p| p.display().to_string())
            .collect::<Vec<_>>()
            .join(" --data "),
        sources
            .validate
            .map(|v| format!(" --validate {}", v.display()))
            .unwrap_or_default(),
        sources
            .model
            .map(|m| format!(" --model {}", m.display()))
            .unwrap_or_default()
    );
    // The verdicts first: per joint, whether the model as given explains it.
    let _ = write!(h, "<h2>Verdict per joint</h2>");
    for v in &d.verdicts {
        let class = match v.state {
            identify::VerdictState::Explained => "ok",
            _ => "missing",
        };
        let _ = write!(
            h,
            "<p class=\"verdict {class}\"><b>{}</b>: {}.<br><small>{}</small></p>",
            v.joint,
            v.state.name(),
            esc(&v.text)
        );
    }
    // Where each joint's force error lines up: failing joints first.
    let _ = write!(
        h,
        "<h2>Where the force error lines up</h2><p>The force error is the measured acceleration (a smoothing differentiator) minus the model's acceleration at the measured state. Unlike the position residual it does not pile up into drift, so a missing force shows against the quantity it depends on: red points and <b>LINES UP</b> mark a quantity whose binned mean (black) carries at least 10&nbsp;% of the error's variance, twice what chance gives. The last panels are the residual's autocorrelation and its correlation with the command at lags, with the 99&nbsp;% band of white noise (blue).</p>"
    );
    let mut order: Vec<&identify::ForceDiagnostics> = d.forces.iter().collect();
    let failing = |j: Joint| {
        d.verdicts
            .iter()
            .any(|v| v.joint == j && v.state != identify::VerdictState::Explained)
    };
    order.sort_by_key(|f| !failing(f.joint));
    for f in order {
        let class = if failing(f.joint) { "missing" } else { "ok" };
        let _ = write!(
            h,
            "<p class=\"verdict {class}\"><b>{}</b>: {}.</p><figure><img src=\"force_{}.png\" alt=\"force error of {}\"></figure>",
            f.joint,
            esc(&f.summary()),
            f.joint,
            f.joint
        );
    }
    if !d.suggestions.is_empty() {
        let _ = write!(
            h,
            "<h2>What to add where the catalogue falls short</h2><p>The equation error (the measured acceleration minus the model's at the measured state) regressed on families of terms; each is fitted with the rest of its joint, and the error it leaves is the prediction.</p><table><tr><th>joint</th><th>error removed</th><th>what it means</th><th>the command</th></tr>"
        );

        for s in &d.suggestions {
            let _ = write!(
                h,
                "<tr><td>{}</td><td>{:.0} %</td><td>{}</td><td><code>{}</code></td></tr>",
                s.joint,
                100.0 * s.improvement,
                esc(&s.text),
                esc(&s.command(&data_arg))
            );
        }
        let _ = write!(h, "</table>");
    }
    let significant: Vec<_> = d.candidates.iter().filter(|c| c.significant).collect();
    match significant.first() {
        Some(top) => {
            let _ = write!(
                h,
                "<p class=\"verdict missing\">Missing: <b>{}</b> on <b>{}</b>.<br><small>Evidence: {}.</small></p>",
                top.effect,
                top.joint,
                esc(&top.evidence)
            );
            if significant.len() > 1 {
                let others: Vec<String> = significant[1..]
                    .iter()
                    .map(|c| format!("{} on {}", c.effect, c.joint))
                    .collect();
                let _ = write!(
                    h,
                    "<p>Also significant: {}. Add the top one, refit, and look again: effects can mask each other.</p>",
                    esc(&others.join(", "))
                );
            }
            let _ = write!(
                h,
                "<p>Next step: <code>rig calibrate fit --data {} --add {}:{} --out NEW.toml</code></p>",
                esc(&data_arg),
                top.effect,
                top.joint
            );
        }
        None => {
            // No candidate passing is not proof that the model explains the data: say what
            // was tested and what remains.
            let _ = write!(
                h,
                "<p>No effect of the catalogue removes a significant share of the error{}.</p>",
                if d.verdicts
                    .iter()
                    .all(|v| v.state == identify::VerdictState::Explained)
                {
                    ", and none needs to: every joint is at its noise floor with a white residual"
                } else {
                    ". A joint marked unexplained above still has an error well above its noise floor or a structured residual: look at the residual plots below for what it lines up with, and add a term of your own with <code>--add-term</code>"
                }
            );
        }
    }
    if !d.reexamined.is_empty() {
        let _ = write!(
            h,
            "<h2>The effects the model has, tested again</h2><p>Each effect taken out (or replaced by its simpler form) and the joint refitted. One whose removal costs less than {:.0}&nbsp;% of the error no longer earns its place.</p><ul>",
            100.0 * identify::REMOVE_BELOW
        );
        for r in &d.reexamined {
            let command = if r.offered {
                format!(
                    "<br><code>rig calibrate fit --data {} --remove {}:{}{} --out NEW.toml</code>",
                    esc(&data_arg),
                    r.effect,
                    r.joint,
                    r.replacement
                        .map(|k| format!(" --add {k}:{}", r.joint))
                        .unwrap_or_default()
                )
            } else {
                String::new()
            };
            let _ = write!(
                h,
                "<li>{}{}{command}</li>",
                if r.offered { "<b>offered:</b> " } else { "" },
                esc(&r.text)
            );
        }
        h.push_str("</ul>");
    }
    let _ = write!(
        h,
        "<h2>Where the model stands</h2><table><tr><th>joint</th><th>RMSE</th><th>fit</th><th>motor side RMSE</th></tr>"
    );
    for j in d.baseline.joints() {
        let (scale, unit) = j.display_unit();
        let motor = match d.baseline.motor_rmse[j.index()] {
            Some(e) => format!("{:.4} {unit}", e * scale),
            None => "no motor-side encoder".to_string(),
        };
        let _ = write!(
            h,
            "<tr><td>{j}</td><td>{:.4} {unit}</td><td>{:.1} %</td><td>{motor}</td></tr>",
            d.baseline.rmse[j.index()] * scale,
            d.baseline.fit_percent[j.index()]
        );
    }
    match d.baseline.tip_rmse_mm {
        Some(tip) => {
            let _ = write!(h, "<tr><td>tool tip</td><td>{tip:.3} mm</td><td></td></tr></table>");
        }
        None => h.push_str("</table><p>No tool-tip error: the recording does not hold every joint that moves the tip.</p>"),
    }
    let figures = [
        (
            "candidates.png",
            "Each effect the model lacks, added and fitted in turn: how much of its joint's validation error it removes. Red bars pass both tests (at least 10 % less error and an AIC drop of 10).",
        ),
        (
            "overlay.png",
            "Measured (blue) and simulated (red) positions; the vertical line splits estimation from validation.",
        ),
        (
            "residual_time.png",
            "Residual over time. Drift means a gain or friction error; spikes at reversals suggest backlash or friction.",
        ),
        (
            "residual_velocity.png",
            "Residual against velocity. A step at zero speed is dry (Coulomb) friction; a bump near zero that fades with speed is Stribeck friction.",
        ),
        (
            "residual_reversal.png",
            "Residual against the time since the command reversed. A burst in the first tens of ms is backlash.",
        ),
        (
            "command_correlation.png",
            "Correlation of the residual's rate with the command at each lag. A peak away from zero lag is a transport delay.",
        ),
        (
            "residual_angle.png",
            "Residual against angle. A sine-shaped trend over the whole range is a gravity load; a fast ripple that repeats with the angle is cogging.",
        ),
        (
            "residual_acceleration.png",
            "Residual against acceleration. Errors that grow only at large accelerations are saturation (accel_limit).",
        ),
    ];
    let _ = write!(h, "<h2>What the residual shows</h2>");
    for (file, caption) in figures {
        let _ = write!(
            h,
            "<figure><img src=\"{file}\" alt=\"{file}\"><figcaption>{caption}</figcaption></figure>"
        );
    }
    if d.baseline.motor_rmse.iter().any(Option::is_some) {
        let _ = write!(
            h,
            "<h2>The transmission, from both encoders</h2><figure><img src=\"deflection.png\" alt=\"deflection\"><figcaption>The motor-side encoder less the joint's (each less its mean) against the load's acceleration, the force the transmission carries per unit of the load's inertia: measured (blue) and the model's (red). A stiff transmission is flat; a spring is a line of slope 1/(2πf)²; a dead band is a flat stretch across zero; friction in the transmission opens a loop.</figcaption></figure>"
        );
    }
    if with_history {
        let _ = write!(
            h,
            "<h2>Model revisions</h2><figure><img src=\"history.png\" alt=\"history\"><figcaption>Tool-tip validation error of each model revision written by <code>rig calibrate fit --out</code>.</figcaption></figure>"
        );
    }
    let _ = write!(
        h,
        "<h2>All candidates</h2><table><tr><th>effect</th><th>joint</th><th>error removed</th><th>AIC change</th><th>evidence</th></tr>"
    );
    for c in &d.candidates {
        let _ = write!(
            h,
            "<tr><td>{}{}</td><td>{}</td><td>{:.1} %</td><td>{:.1}</td><td style=\"text-align:left\">{}</td></tr>",
            if c.significant { "★ " } else { "" },
            c.effect,
            c.joint,
            100.0 * c.improvement,
            c.aic_change,
            esc(&c.evidence)
        );
    }
    h.push_str("</table></body></html>\n");
    h
}
