//! A printable report of one trainee (`index.html` with its plots, like the study report):
//! who and where they are on their course, their learning curves, each task's gate and what
//! holds them back, their CUSUM per task with the crossings, and their last session trial by
//! trial with each debrief. Written by `station records report` and by the review page's
//! button (through the lookups worker); nothing here reads a database or the models.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use records::courses::CourseBook;
use records::cusum::CusumTest;
use records::study::html_escape;

use crate::gates::{CONSECUTIVE, Gate, progress};
use crate::lab::trainee_row;
use crate::lookups::History;
use crate::practice::{Outcome, TrialResult};

/// What the report is made of.
pub struct ReportInput<'a> {
    pub trainee: &'a str,
    pub group: Option<String>,
    pub history: &'a History,
    pub courses: &'a CourseBook,
    pub gates: &'a [Gate],
    pub test: &'a CusumTest,
    /// Where the records were read (said in the report).
    pub place: &'a str,
}

/// Writes the report into `dir` (made if needed): `index.html`, `curves.png`, `cusum.png`.
/// The files written. A trainee without trials is an error, not an empty report.
pub fn write(dir: &Path, input: &ReportInput<'_>) -> Result<Vec<PathBuf>, String> {
    if input.history.is_empty() {
        return Err(format!(
            "{}: no recorded trials for {:?}",
            input.place, input.trainee
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: cannot create: {e}", dir.display()))?;
    let row = trainee_row(
        input.trainee,
        input.group.clone(),
        input.history,
        input.courses,
        input.gates,
        input.test,
    );
    let mut written = Vec::new();
    let curves = dir.join("curves.png");
    plot_curves(&curves, input.history).map_err(|e| format!("{}: {e}", curves.display()))?;
    written.push(curves);
    let cusum = dir.join("cusum.png");
    plot_cusum(&cusum, &row, input.test).map_err(|e| format!("{}: {e}", cusum.display()))?;
    written.push(cusum);
    let html = html(input, &row);
    plots::put(dir, "index.html", &html, &mut written).map_err(|e| e.to_string())?;
    Ok(written)
}

fn html(input: &ReportInput<'_>, row: &crate::lab::TraineeRow) -> String {
    let mut h = format!(
        "<!doctype html><meta charset=utf-8><title>{name}: training report</title>\n\
         <style>body{{font-family:sans-serif;max-width:60em;margin:1em auto}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #999;padding:3px 6px;text-align:left}}\
         .miss{{color:#a05000}}.good{{color:#207020}}img{{max-width:100%}}\
         @media print{{h2{{page-break-before:auto}}img{{page-break-inside:avoid}}}}</style>\n\
         <h1>{name}: training report</h1>\n",
        name = html_escape(input.trainee)
    );
    h.push_str(&format!(
        "<p>Group: {}. {} trials in {} sessions; the last on {}. Records: {}. Written {}.</p>\n",
        html_escape(input.group.as_deref().unwrap_or("none")),
        row.trials,
        row.sessions,
        html_escape(row.last_session.as_deref().unwrap_or("–")),
        html_escape(input.place),
        twin::clock::now_rfc3339_utc()
    ));
    match &row.course {
        Some((course, step)) => h.push_str(&format!(
            "<p>Course <b>{}</b>: {}.</p>\n",
            html_escape(course),
            html_escape(step)
        )),
        None => h.push_str("<p>No course assigned.</p>\n"),
    }
    h.push_str(&format!(
        "<h2>Learning curves</h2>\n<p>Each trial's time, D_w and score (eq. 6), across sessions; hollow marks did not reach their target. {}</p>\n<img src=curves.png alt=\"learning curves\">\n",
        html_escape(learning::imitation::D_W_TRAINED_ON)
    ));

    h.push_str(&format!(
        "<h2>Proficiency gates</h2>\n<p>Each task's gate is the experts' time, score and motion measures (mean ± 2 SD), every part met on {CONSECUTIVE} attempts in a row.</p>\n\
         <table><tr><th>task</th><th>time ≤</th><th>score ≥</th><th>attempts</th><th>progress</th><th>holding back (last 5)</th></tr>\n"
    ));
    let trials: Vec<TrialResult> = input.history.iter().map(|(_, t)| t.clone()).collect();
    for gate in input.gates {
        let p = progress(gate, &trials);
        if p.attempts == 0 {
            continue;
        }
        let standing = if p.passed {
            "<span class=good>passed</span>".to_string()
        } else {
            format!("{} of {CONSECUTIVE}", p.streak)
        };
        let back = p.holding_back.map_or(String::new(), |(m, n)| {
            format!(
                "<span class=miss>{} ({n} of {})</span>",
                html_escape(&m.words()),
                p.attempts.min(5)
            )
        });
        h.push_str(&format!(
            "<tr><td>{}</td><td>{:.1} s</td><td>{:.0}</td><td>{}</td><td>{standing}</td><td>{back}</td></tr>\n",
            gate.target, gate.max_time_s, gate.min_score, p.attempts
        ));
    }
    h.push_str("</table>\n");

    let s = &input.test.settings;
    let proficient: Vec<String> = row.proficient().iter().map(|t| t.to_string()).collect();
    h.push_str(&format!(
        "<h2>CUSUM per task</h2>\n<p>An attempt fails when it misses any part of its task's gate. Acceptable failure rate {:.2}, unacceptable {:.2}: up by {:.3} per failure, down by {:.3} per success; proficient once the curve has fallen h = {:.2} below its highest point, a limit at which {:.1} % of simulated trainees at the unacceptable rate and {:.0} % at the acceptable one are called proficient within {} attempts (α = {}). Proficient on: {}.</p>\n<img src=cusum.png alt=\"CUSUM per task\">\n",
        s.acceptable,
        s.unacceptable,
        1.0 - input.test.s,
        input.test.s,
        input.test.h,
        100.0 * input.test.false_call_rate,
        100.0 * input.test.detection_rate,
        s.horizon,
        s.alpha,
        if proficient.is_empty() { "no task yet".to_string() } else { proficient.join(", ") }
    ));

    // The last session, trial by trial, with what each debrief found.
    let last_session = input
        .history
        .last()
        .map(|(s, _)| s.clone())
        .unwrap_or_default();
    h.push_str(&format!(
        "<h2>Last session ({})</h2>\n<table><tr><th>#</th><th>task</th><th>result</th><th>time</th><th>D_w</th><th>score</th><th>where it cost the most</th><th>outside the experts' range</th></tr>\n",
        html_escape(&last_session)
    ));
    for (k, (_, t)) in input
        .history
        .iter()
        .filter(|(s, _)| *s == last_session)
        .enumerate()
    {
        let result = match t.outcome {
            Outcome::Reached => "reached",
            Outcome::TimedOut => "timed out",
            Outcome::Interrupted => "interrupted",
        };
        let (stretch, outside) = match &t.debrief {
            Some(d) => (
                d.stretch
                    .as_ref()
                    .map_or(String::new(), |s| html_escape(&s.words)),
                d.findings
                    .iter()
                    .filter(|f| f.outside)
                    .map(|f| html_escape(&f.words))
                    .collect::<Vec<_>>()
                    .join("<br>"),
            ),
            None => (String::new(), String::new()),
        };
        h.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{result}</td><td>{:.1} s</td><td>{}</td><td>{:.1}</td><td>{stretch}</td><td class=miss>{outside}</td></tr>\n",
            k + 1,
            html_escape(t.target.as_deref().unwrap_or("–")),
            t.time_s,
            t.d_w.map_or("–".into(), |d| format!("{d:.2}")),
            t.score
        ));
    }
    h.push_str("</table>\n");
    h
}

type PlotResult = Result<(), Box<dyn std::error::Error>>;

/// Time, D_w and score per trial, three panels over one x axis, a line at each session start.
fn plot_curves(path: &Path, history: &History) -> PlotResult {
    let root = plots::canvas(path, (900, 720))?;
    let panels = root.split_evenly((3, 1));
    let n = history.len().max(2) as f64;
    let starts: Vec<f64> = (0..history.len())
        .filter(|&i| i == 0 || history[i - 1].0 != history[i].0)
        .map(|i| i as f64 + 0.5)
        .collect();
    let series: [(&str, &dyn Fn(&TrialResult) -> Option<f64>); 3] = [
        ("time (s)", &|t| Some(t.time_s)),
        ("D_w", &|t| t.d_w),
        ("score (eq. 6)", &|t| Some(t.score)),
    ];
    for (area, (label, value)) in panels.iter().zip(series) {
        let values: Vec<(f64, f64, bool)> = history
            .iter()
            .enumerate()
            .filter_map(|(i, (_, t))| {
                value(t).map(|v| (i as f64 + 1.0, v, t.outcome == Outcome::Reached))
            })
            .collect();
        let (lo, hi) = plots::padded_range(values.iter().map(|v| v.1));
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(56)
            .build_cartesian_2d(0.5..n + 0.5, lo..hi)?;
        chart
            .configure_mesh()
            .x_desc("trial, across sessions")
            .y_desc(label)
            .draw()?;
        for x in &starts {
            chart.draw_series([PathElement::new(
                [(*x, lo), (*x, hi)],
                RGBColor(180, 180, 180),
            )])?;
        }
        chart.draw_series(LineSeries::new(
            values.iter().map(|v| (v.0, v.1)),
            BLUE.stroke_width(1),
        ))?;
        chart.draw_series(values.iter().map(|&(x, y, reached)| {
            if reached {
                Circle::new((x, y), 3, BLUE.filled())
            } else {
                Circle::new((x, y), 4, RED.stroke_width(1))
            }
        }))?;
    }
    root.present()?;
    Ok(())
}

/// The CUSUM of every task attempted, the crossings filled.
fn plot_cusum(path: &Path, row: &crate::lab::TraineeRow, test: &CusumTest) -> PlotResult {
    let root = plots::canvas(path, (900, 480))?;
    let longest = row
        .tasks
        .iter()
        .map(|t| t.curve.values.len())
        .max()
        .unwrap_or(1)
        .max(2);
    let (lo, hi) = plots::padded_range(
        row.tasks
            .iter()
            .flat_map(|t| t.curve.values.iter().copied())
            .chain([0.0]),
    );
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!(
                "CUSUM per task (h = {:.2}; filled: proficient from there)",
                test.h
            ),
            ("sans-serif", 18),
        )
        .margin(10)
        .x_label_area_size(32)
        .y_label_area_size(48)
        .build_cartesian_2d(0.0..longest as f64, lo..hi)?;
    chart
        .configure_mesh()
        .x_desc("attempt at the task")
        .y_desc("CUSUM")
        .draw()?;
    for (k, task) in row.tasks.iter().enumerate() {
        let colour = Palette99::pick(k).to_rgba();
        let points: Vec<(f64, f64)> = std::iter::once((0.0, 0.0))
            .chain(
                task.curve
                    .values
                    .iter()
                    .enumerate()
                    .map(|(i, v)| (i as f64 + 1.0, *v)),
            )
            .collect();
        let name = task.target.to_string();
        chart
            .draw_series(LineSeries::new(points, colour.stroke_width(2)))?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 16, y)], colour.stroke_width(2)));
        if let Some(at) = task.curve.proficient_at {
            let v = task.curve.values[at - 1];
            chart.draw_series([Circle::new((at as f64, v), 6, colour.filled())])?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use records::cusum::CusumSettings;
    use twin::board::TargetId;

    fn trial(target: &str, time_s: f64, outcome: Outcome) -> TrialResult {
        TrialResult {
            outcome,
            d_w: Some(0.4),
            ..TrialResult::reached_for_tests(target, time_s, 40.0 - time_s)
        }
    }

    #[test]
    fn a_report_names_the_trainee_their_gates_and_their_last_session_and_draws_its_plots() {
        let dir = tempfile::tempdir().unwrap();
        let gate = Gate {
            target: TargetId::new(1).unwrap(),
            max_time_s: 3.0,
            min_score: 30.0,
            experts: 5,
            limits: Vec::new(),
        };
        let history: History = vec![
            (
                "2026-01-01T09:00:00Z".into(),
                trial("T1", 5.0, Outcome::Reached),
            ),
            (
                "2026-01-02T09:00:00Z".into(),
                trial("T1", 2.0, Outcome::Reached),
            ),
            (
                "2026-01-02T09:00:00Z".into(),
                trial("T2", 30.0, Outcome::TimedOut),
            ),
        ];
        let test = CusumTest::new(CusumSettings::default()).unwrap();
        let input = ReportInput {
            trainee: "A. <Resident>",
            group: Some("station".into()),
            history: &history,
            courses: &CourseBook::default(),
            gates: std::slice::from_ref(&gate),
            test: &test,
            place: "records.sqlite",
        };
        let written = write(dir.path(), &input).unwrap();
        assert_eq!(written.len(), 3);
        for p in &written {
            assert!(std::fs::metadata(p).unwrap().len() > 500, "{}", p.display());
        }
        let html = std::fs::read_to_string(dir.path().join("index.html")).unwrap();
        assert!(
            html.contains("A. &lt;Resident&gt;: training report"),
            "escaped name"
        );
        assert!(html.contains("3 trials in 2 sessions"));
        // T1: one slow, one good: 1 of 2, time held them back once.
        assert!(
            html.contains("<td>T1</td><td>3.0 s</td><td>30</td><td>2</td><td>1 of 2</td>"),
            "{html}"
        );
        assert!(html.contains("time (1 of 2)"));
        // The last session's two trials, the timed-out one said so.
        assert!(html.contains("Last session (2026-01-02T09:00:00Z)"));
        assert!(html.contains("<td>2</td><td>T2</td><td>timed out</td>"));
        // Nothing to report on: an error, no files.
        let empty = tempfile::tempdir().unwrap();
        let none: History = Vec::new();
        let e = write(
            empty.path(),
            &ReportInput {
                history: &none,
                ..input
            },
        )
        .unwrap_err();
        assert!(e.contains("no recorded trials"), "{e}");
        assert!(std::fs::read_dir(empty.path()).unwrap().next().is_none());
    }
}
