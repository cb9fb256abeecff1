//! The study (paper §IV-D): each trainee takes a pre-test, trains, and takes a post-test;
//! a test's score is eq. (7), `c7 − Time − c8 · N_f` over the test session's trials; the
//! improvement is post − pre; groups (the station against box training) are compared with a
//! two-sample t-test. Box-group scores are entered by hand.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::db::{Phase, Records, RecordsError, TrialRow};
use crate::stats::{Summary, TTest, student, study_score, welch};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyConfig {
    pub c7: f64,
    pub c8: f64,
}

impl Default for StudyConfig {
    /// The paper's values.
    fn default() -> Self {
        StudyConfig {
            c7: 300.0,
            c8: 100.0,
        }
    }
}

/// Eq. (7) over one test session's trials: total time of all trials, failures = trials that
/// timed out (interrupted trials are neither: the test was disturbed, not failed).
pub fn test_score(config: &StudyConfig, trials: &[TrialRow]) -> f64 {
    let time: f64 = trials
        .iter()
        .filter(|t| t.outcome != "interrupted")
        .map(|t| t.time_s)
        .sum();
    let failures = trials.iter().filter(|t| t.outcome == "timed_out").count();
    study_score(config.c7, config.c8, time, failures)
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TraineeResult {
    pub trainee: String,
    pub group: Option<String>,
    pub pre: Option<f64>,
    pub post: Option<f64>,
    /// post − pre, when both exist.
    pub improvement: Option<f64>,
    /// Practice scores (eq. 6 means per training session), oldest first: the learning curve.
    pub practice_curve: Vec<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupComparison {
    pub a: String,
    pub b: String,
    pub summary_a: Summary,
    pub summary_b: Summary,
    pub student: TTest,
    pub welch: TTest,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StudyResults {
    pub config: StudyConfig,
    pub trainees: Vec<TraineeResult>,
    /// The first two groups (alphabetical) with at least two improvements each.
    pub comparison: Option<GroupComparison>,
}

/// A test's score: the latest station session of that phase, else a score entered by hand.
fn phase_score(
    db: &Records,
    config: &StudyConfig,
    trainee: &str,
    phase: Phase,
) -> Result<Option<f64>, RecordsError> {
    let sessions = db.history(trainee)?;
    let station = sessions
        .iter()
        .rev()
        .find(|(s, trials)| s.phase == phase && !trials.is_empty());
    match station {
        Some((_, trials)) => Ok(Some(test_score(config, trials))),
        None => db.manual_score(trainee, phase),
    }
}

pub fn results(db: &Records, config: &StudyConfig) -> Result<StudyResults, RecordsError> {
    let mut trainees = Vec::new();
    for (name, group) in db.trainees()? {
        let pre = phase_score(db, config, &name, Phase::PreTest)?;
        let post = phase_score(db, config, &name, Phase::PostTest)?;
        let practice_curve = db
            .history(&name)?
            .iter()
            .filter(|(s, t)| s.phase == Phase::Practice && !t.is_empty())
            .map(|(_, t)| t.iter().map(|r| r.score).sum::<f64>() / t.len() as f64)
            .collect();
        trainees.push(TraineeResult {
            improvement: pre.zip(post).map(|(a, b)| b - a),
            trainee: name,
            group,
            pre,
            post,
            practice_curve,
        });
    }
    let mut by_group: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for t in &trainees {
        if let (Some(g), Some(i)) = (&t.group, t.improvement) {
            by_group.entry(g.clone()).or_default().push(i);
        }
    }
    let usable: Vec<(&String, Summary)> = by_group
        .iter()
        .filter_map(|(g, xs)| Summary::of(xs).map(|s| (g, s)))
        .collect();
    let comparison = match usable.as_slice() {
        [(a, sa), (b, sb), ..] => match (student(sa, sb), welch(sa, sb)) {
            (Ok(st), Ok(we)) => Some(GroupComparison {
                a: (*a).clone(),
                b: (*b).clone(),
                summary_a: *sa,
                summary_b: *sb,
                student: st,
                welch: we,
            }),
            _ => None,
        },
        _ => None,
    };
    Ok(StudyResults {
        config: *config,
        trainees,
        comparison,
    })
}

/// Writes `index.html`, `improvement.png` (each trainee's improvement by group, with the
/// group's box plot), `curves.png` (practice learning curves) and `study.json` into `dir`.
pub fn write_report(dir: &Path, study: &StudyResults) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: cannot create: {e}", dir.display()))?;
    let mut written = Vec::new();
    let improvement = dir.join("improvement.png");
    plot_improvement(&improvement, study).map_err(|e| format!("{}: {e}", improvement.display()))?;
    written.push(improvement);
    let curves = dir.join("curves.png");
    plot_curves(&curves, study).map_err(|e| format!("{}: {e}", curves.display()))?;
    written.push(curves);
    let json = dir.join("study.json");
    twin::error::write_text(
        &json,
        &serde_json::to_string_pretty(study).expect("serialises"),
    )
    .map_err(|e| e.to_string())?;
    written.push(json);
    let html = dir.join("index.html");
    twin::error::write_text(&html, &html_report(study)).map_err(|e| e.to_string())?;
    written.push(html);
    Ok(written)
}

fn fmt(x: Option<f64>) -> String {
    x.map_or("—".into(), |v| format!("{v:.1}"))
}

/// Text made safe for HTML, in an element or a quoted attribute (the study report and the
/// station's trainee report).
pub fn html_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn html_report(study: &StudyResults) -> String {
    let mut h = String::from(
        "<!doctype html><meta charset=utf-8><title>Study report</title>\n<h1>Study report</h1>\n",
    );
    h.push_str(&format!(
        "<p>Test score, eq. (7): c7 − time − c8·N<sub>f</sub> with c7 = {}, c8 = {}; improvement = post-test − pre-test.</p>\n",
        study.config.c7, study.config.c8
    ));
    match &study.comparison {
        Some(c) => h.push_str(&format!(
            "<table border=1 cellpadding=4><tr><th>group</th><th>mean improvement</th><th>SD</th><th>n</th></tr>\
             <tr><td>{}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td></tr><tr><td>{}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td></tr></table>\n\
             <p>Student (pooled): t = {:.3}, df = {:.0}, two-sided p = {:.4}. Welch: t = {:.3}, df = {:.1}, p = {:.4}.</p>\n",
            html_escape(&c.a), c.summary_a.mean, c.summary_a.sd, c.summary_a.n,
            html_escape(&c.b), c.summary_b.mean, c.summary_b.sd, c.summary_b.n,
            c.student.t, c.student.df, c.student.p_two_sided, c.welch.t, c.welch.df, c.welch.p_two_sided
        )),
        None => h.push_str("<p>No comparison yet: two groups with at least two trainees with both tests each are needed.</p>\n"),
    }
    h.push_str("<p><img src=improvement.png> <img src=curves.png></p>\n<table border=1 cellpadding=4><tr><th>trainee</th><th>group</th><th>pre</th><th>post</th><th>improvement</th><th>practice sessions</th></tr>\n");
    for t in &study.trainees {
        h.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            html_escape(&t.trainee),
            html_escape(t.group.as_deref().unwrap_or("—")),
            fmt(t.pre),
            fmt(t.post),
            fmt(t.improvement),
            t.practice_curve.len()
        ));
    }
    h.push_str("</table>\n");
    h
}

type PlotResult = Result<(), Box<dyn std::error::Error>>;

fn plot_improvement(path: &Path, study: &StudyResults) -> PlotResult {
    use plotters::prelude::*;
    let mut groups: BTreeMap<String, Vec<f64>> = BTreeMap::new();
    for t in &study.trainees {
        if let Some(i) = t.improvement {
            groups
                .entry(t.group.clone().unwrap_or_else(|| "no group".into()))
                .or_default()
                .push(i);
        }
    }
    let names: Vec<String> = groups.keys().cloned().collect();
    let all: Vec<f64> = groups.values().flatten().copied().collect();
    let (lo, hi) = all
        .iter()
        .fold((0.0f64, 1.0f64), |(a, b), &x| (a.min(x), b.max(x)));
    let pad = 0.1 * (hi - lo).max(1.0);
    let root = plots::canvas(path, (640, 420))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("improvement (post − pre) by group", ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(
            -0.5..(names.len().max(1) as f64 - 0.5),
            (lo - pad)..(hi + pad),
        )?;
    chart
        .configure_mesh()
        .x_labels(names.len().max(1))
        .x_label_formatter(&|x| names.get(x.round() as usize).cloned().unwrap_or_default())
        .y_desc("score points")
        .draw()?;
    let colours = [
        RGBColor(40, 90, 200),
        RGBColor(200, 90, 40),
        RGBColor(40, 160, 80),
    ];
    for (k, (_, xs)) in groups.iter().enumerate() {
        let colour = colours[k % colours.len()];
        let mut sorted = xs.clone();
        sorted.sort_by(f64::total_cmp);
        let q = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
        let x = k as f64;
        // Box plot: quartiles as a box, median as a bar, whiskers to the extremes.
        chart.draw_series([Rectangle::new(
            [(x - 0.2, q(0.25)), (x + 0.2, q(0.75))],
            colour.mix(0.25).filled(),
        )])?;
        chart.draw_series([
            PathElement::new(
                [(x - 0.2, q(0.5)), (x + 0.2, q(0.5))],
                colour.stroke_width(3),
            ),
            PathElement::new([(x, sorted[0]), (x, q(0.25))], colour.stroke_width(1)),
            PathElement::new(
                [(x, q(0.75)), (x, *sorted.last().unwrap())],
                colour.stroke_width(1),
            ),
        ])?;
        chart.draw_series(sorted.iter().enumerate().map(|(i, &y)| {
            Circle::new(
                (x + 0.3 * ((i % 5) as f64 / 5.0 - 0.4), y),
                3,
                colour.filled(),
            )
        }))?;
    }
    root.present()?;
    Ok(())
}

fn plot_curves(path: &Path, study: &StudyResults) -> PlotResult {
    use plotters::prelude::*;
    let longest = study
        .trainees
        .iter()
        .map(|t| t.practice_curve.len())
        .max()
        .unwrap_or(0)
        .max(2);
    let ys: Vec<f64> = study
        .trainees
        .iter()
        .flat_map(|t| t.practice_curve.clone())
        .collect();
    let (lo, hi) = ys
        .iter()
        .fold((0.0f64, 1.0f64), |(a, b), &x| (a.min(x), b.max(x)));
    let root = plots::canvas(path, (640, 420))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "practice: mean trial score (eq. 6) per session",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(1.0..longest as f64, lo..hi * 1.05)?;
    chart
        .configure_mesh()
        .x_desc("session")
        .y_desc("score")
        .draw()?;
    for (k, t) in study.trainees.iter().enumerate() {
        let colour = Palette99::pick(k);
        chart.draw_series(LineSeries::new(
            t.practice_curve
                .iter()
                .enumerate()
                .map(|(i, y)| (i as f64 + 1.0, *y)),
            colour.stroke_width(2),
        ))?;
    }
    root.present()?;
    Ok(())
}
