//! Fig. 7 (GAIL under the task reward and under the discriminator, with BC, per task set) and
//! Fig. 8 (the discriminator's score of each kind of trajectory per task), from a bundle.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use twin::board::{TargetId, TaskSet};
use twin::error::FileError;

use crate::fig6::set_name;
use learning::TrainError;
use learning::bundle::Bundle;
use learning::gail::transitions;
use learning::imitation::{Kind, TaskOutcome};
use twin::stats::mean_std;

/// Mean and sample standard deviation.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

impl MeanStd {
    pub fn of(xs: &[f64]) -> Self {
        let (mean, std) = mean_std(xs);
        MeanStd { mean, std }
    }
}

/// Fig. 8: per task, per kind key, the discriminator's `D_w` over the 5 trajectories.
pub type Fig8 = BTreeMap<String, BTreeMap<String, MeanStd>>;

/// Scores the bundle's evaluation trajectories with its discriminator (no training).
pub fn fig8(bundle: &Bundle) -> Result<Fig8, TrainError> {
    let mut out = Fig8::new();
    for (task, kinds) in &bundle.evaluation {
        let target: TargetId = task.parse().map_err(|m: String| {
            FileError::new(
                &bundle.dir.join("evaluation.json"),
                format!("task key: {m}"),
            )
        })?;
        let mut row = BTreeMap::new();
        for k in Kind::ALL {
            let scores: Vec<f64> = kinds[k.key()]
                .iter()
                .map(|e| {
                    let episode = e.to_episode(target);
                    bundle
                        .discriminator
                        .trajectory_score(&transitions(&[&episode]))
                })
                .collect();
            row.insert(k.key().to_string(), MeanStd::of(&scores));
        }
        out.insert(task.clone(), row);
    }
    Ok(out)
}

fn task_order(tasks: impl Iterator<Item = String>) -> Vec<String> {
    let mut v: Vec<String> = tasks.collect();
    v.sort_by_key(|t| {
        t.parse::<TargetId>()
            .map(|t| t.index())
            .unwrap_or(usize::MAX)
    });
    v
}

/// Whether expert and corrected PPO both score above uncorrected PPO (Fig. 8's finding).
pub fn separates(row: &BTreeMap<String, MeanStd>) -> bool {
    let m = |k: Kind| row[k.key()].mean;
    m(Kind::Expert) > m(Kind::PpoUncorrected) && m(Kind::PpoCorrected) > m(Kind::PpoUncorrected)
}

pub fn fig8_markdown(f: &Fig8) -> String {
    let mut s = String::from(
        "# Fig. 8: discriminator score D_w (mean ± std of 5 held-out trajectories)\n\n\
         Experts are synthetic (`synthetic-expert-steady`, `synthetic-expert-brisk`).\n\n",
    );
    s += learning::imitation::D_W_TRAINED_ON;
    s += "\n\n\
         | task | expert | PPO corrected | PPO uncorrected | GAIL | BC | expert, corrected > uncorrected |\n\
         |---|---|---|---|---|---|---|\n";
    for task in task_order(f.keys().cloned()) {
        let row = &f[&task];
        s += &format!("| {task} |");
        for k in Kind::ALL {
            let v = row[k.key()];
            s += &format!(" {:.3} ± {:.3} |", v.mean, v.std);
        }
        s += if separates(row) {
            " yes |\n"
        } else {
            " **no** |\n"
        };
    }
    let n = f.values().filter(|r| separates(r)).count();
    s += &format!("\nSeparated on {n} of {} tasks.\n", f.len());
    s
}

pub fn fig8_csv(f: &Fig8) -> String {
    let mut s = String::from("task");
    for k in Kind::ALL {
        s += &format!(",{0}_mean,{0}_std", k.key());
    }
    s.push('\n');
    for task in task_order(f.keys().cloned()) {
        s += &task;
        for k in Kind::ALL {
            let v = f[&task][k.key()];
            s += &format!(",{},{}", v.mean, v.std);
        }
        s.push('\n');
    }
    s
}

fn kind_colour(k: Kind) -> RGBColor {
    match k {
        Kind::Expert => RGBColor(200, 30, 30),
        Kind::PpoCorrected => RGBColor(30, 150, 60),
        Kind::PpoUncorrected => RGBColor(40, 90, 200),
        Kind::Gail => RGBColor(220, 150, 0),
        Kind::Bc => RGBColor(130, 50, 170),
    }
}

/// Grouped bars per task with ± std whiskers.
pub fn plot_fig8(path: &Path, f: &Fig8) -> Result<(), TrainError> {
    let tasks = task_order(f.keys().cloned());
    let err = plots::draw_error(path);
    let root = plots::canvas(path, (1100, 520))?;
    let n = tasks.len() as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Discriminator score per task (mean ± std of 5)",
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..n, 0.0..1.15)
        .map_err(&err)?;
    let labels = tasks.clone();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(tasks.len() * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 0.01 {
                labels.get(i).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .y_desc("D_w(τ)")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(&err)?;
    let width = 0.8 / Kind::ALL.len() as f64;
    for (ki, k) in Kind::ALL.into_iter().enumerate() {
        let colour = kind_colour(k);
        let bars: Vec<(f64, MeanStd)> = tasks
            .iter()
            .enumerate()
            .map(|(i, t)| (i as f64 + 0.1 + ki as f64 * width, f[t][k.key()]))
            .collect();
        chart
            .draw_series(bars.iter().map(|(x, v)| {
                Rectangle::new([(*x, 0.0), (x + width * 0.9, v.mean)], colour.filled())
            }))
            .map_err(&err)?
            .label(k.label())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled()));
        chart
            .draw_series(bars.iter().map(|(x, v)| {
                let c = x + width * 0.45;
                PathElement::new(
                    [
                        (c, (v.mean - v.std).max(0.0)),
                        (c, (v.mean + v.std).min(1.0)),
                    ],
                    BLACK.stroke_width(1),
                )
            }))
            .map_err(&err)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}

// ---- Fig. 7 ----

/// One task's Fig. 7 row (means over the 5 evaluation runs).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Fig7Row {
    pub task: String,
    pub ppo_return: f64,
    pub gail_return: f64,
    pub bc_return: f64,
    pub expert_return: f64,
    pub roll_error_ppo_deg: f64,
    pub roll_error_gail_deg: f64,
    pub roll_error_bc_deg: f64,
}

pub fn fig7_rows(outcomes: &[TaskOutcome]) -> Vec<Fig7Row> {
    outcomes
        .iter()
        .map(|o| {
            let r = |k: Kind| mean_std(&o.returns[k.key()]).0;
            let roll = |k: Kind| mean_std(&o.roll_error_deg[k.key()]).0;
            Fig7Row {
                task: o.task.clone(),
                ppo_return: r(Kind::PpoUncorrected),
                gail_return: r(Kind::Gail),
                bc_return: r(Kind::Bc),
                expert_return: r(Kind::Expert),
                roll_error_ppo_deg: roll(Kind::PpoUncorrected),
                roll_error_gail_deg: roll(Kind::Gail),
                roll_error_bc_deg: roll(Kind::Bc),
            }
        })
        .collect()
}

/// The set's rows (in task order) with their means.
fn set_rows(rows: &[Fig7Row], set: TaskSet) -> Vec<&Fig7Row> {
    rows.iter()
        .filter(|r| r.task.parse::<TargetId>().is_ok_and(|t| t.set() == set))
        .collect()
}

pub fn fig7_markdown(rows: &[Fig7Row]) -> String {
    let mut s = String::from(
        "# Fig. 7: GAIL and BC against PPO and the synthetic experts\n\n\
         Returns are the task (PPO) reward, mean of 5 held-out runs (nominal + 4 perturbed). Roll error: RMS \
         distance of the handle (roll) to the closest held-out synthetic expert, degrees.\n\n\
         | task | PPO | GAIL | BC | experts (synthetic) | roll err PPO | roll err GAIL | roll err BC |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let line = |name: &str, r: &[&Fig7Row]| -> String {
        let m =
            |f: &dyn Fn(&Fig7Row) -> f64| mean_std(&r.iter().map(|x| f(x)).collect::<Vec<_>>()).0;
        format!(
            "| {name} | {:.0} | {:.0} | {:.0} | {:.0} | {:.1} | {:.1} | {:.1} |\n",
            m(&|x| x.ppo_return),
            m(&|x| x.gail_return),
            m(&|x| x.bc_return),
            m(&|x| x.expert_return),
            m(&|x| x.roll_error_ppo_deg),
            m(&|x| x.roll_error_gail_deg),
            m(&|x| x.roll_error_bc_deg),
        )
    };
    for r in rows {
        s += &line(&r.task, &[r]);
    }
    for set in [TaskSet::Learn, TaskSet::Play] {
        let r = set_rows(rows, set);
        if !r.is_empty() {
            s += &line(&format!("**{} mean**", set_name(set)), &r);
        }
    }
    s
}

pub fn fig7_csv(rows: &[Fig7Row]) -> String {
    let mut s = String::from(
        "task,ppo_return,gail_return,bc_return,expert_return,roll_error_ppo_deg,roll_error_gail_deg,roll_error_bc_deg\n",
    );
    for r in rows {
        s += &format!(
            "{},{},{},{},{},{},{},{}\n",
            r.task,
            r.ppo_return,
            r.gail_return,
            r.bc_return,
            r.expert_return,
            r.roll_error_ppo_deg,
            r.roll_error_gail_deg,
            r.roll_error_bc_deg
        );
    }
    s
}

/// Two panels for a task set: GAIL's test return (task reward) with BC, PPO and expert levels;
/// and the discriminator's score of GAIL's test trajectory during training.
pub fn plot_fig7(
    path: &Path,
    outcomes: &[TaskOutcome],
    rows: &[Fig7Row],
    set: TaskSet,
) -> Result<(), TrainError> {
    let tasks: Vec<&TaskOutcome> = outcomes
        .iter()
        .filter(|o| o.task.parse::<TargetId>().is_ok_and(|t| t.set() == set))
        .collect();
    if tasks.is_empty() {
        return Err(TrainError::Input(format!(
            "no {} tasks in the bundle",
            set_name(set)
        )));
    }
    let points = tasks[0].gail_curve.len();
    let curve = |f: &dyn Fn(&learning::gail::GailPoint) -> f64| -> Vec<(f64, f64)> {
        (0..points)
            .map(|i| {
                let x = tasks[0].gail_curve[i].episodes as f64;
                (
                    x,
                    mean_std(
                        &tasks
                            .iter()
                            .map(|t| f(&t.gail_curve[i]))
                            .collect::<Vec<_>>(),
                    )
                    .0,
                )
            })
            .collect()
    };
    let returns = curve(&|p| p.task_return);
    let scores = curve(&|p| p.d_score);
    let r = set_rows(rows, set);
    let level =
        |f: &dyn Fn(&Fig7Row) -> f64| mean_std(&r.iter().map(|x| f(x)).collect::<Vec<_>>()).0;
    let levels = [
        ("BC", level(&|x| x.bc_return), kind_colour(Kind::Bc)),
        (
            "experts (synthetic)",
            level(&|x| x.expert_return),
            kind_colour(Kind::Expert),
        ),
        (
            "PPO",
            level(&|x| x.ppo_return),
            kind_colour(Kind::PpoUncorrected),
        ),
    ];
    let x_max = returns.last().map(|p| p.0).unwrap_or(1.0).max(1.0);
    let ys: Vec<f64> = returns
        .iter()
        .map(|p| p.1)
        .chain(levels.iter().map(|l| l.1))
        .collect();
    let y_min = ys.iter().cloned().fold(0.0, f64::min);
    let y_max = ys.iter().cloned().fold(1.0, f64::max) * 1.08;
    let err = plots::draw_error(path);
    let root = plots::canvas(path, (900, 760))?;
    let (top, bottom) = root.split_vertically(440);
    let gail_colour = kind_colour(Kind::Gail);
    let mut chart = ChartBuilder::on(&top)
        .caption(
            format!(
                "GAIL on {} ({} tasks): task (PPO) reward",
                set_name(set),
                tasks.len()
            ),
            ("sans-serif", 19),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..x_max, y_min..y_max)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc("generator episodes per task")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("return")
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(&err)?;
    chart
        .draw_series(LineSeries::new(
            returns.clone(),
            gail_colour.stroke_width(2),
        ))
        .map_err(&err)?
        .label("GAIL test")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], gail_colour.stroke_width(2)));
    for (name, value, colour) in levels {
        chart
            .draw_series(LineSeries::new(
                [(0.0, value), (x_max, value)],
                colour.stroke_width(2),
            ))
            .map_err(&err)?
            .label(format!("{name} {value:.0}"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 12))
        .draw()
        .map_err(&err)?;
    let mut chart = ChartBuilder::on(&bottom)
        .caption(
            "under the discriminator: D_w of the GAIL test trajectory",
            ("sans-serif", 17),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..x_max, 0.0..1.0)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc("generator episodes per task")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_desc("D_w")
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(&err)?;
    chart
        .draw_series(LineSeries::new(scores, gail_colour.stroke_width(2)))
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}

/// Writes Fig. 7's plots (one per task set present) and tables into `dir`.
pub fn write_fig7(dir: &Path, outcomes: &[TaskOutcome]) -> Result<Vec<PathBuf>, TrainError> {
    std::fs::create_dir_all(dir).map_err(|e| FileError::new(dir, format!("cannot create: {e}")))?;
    let rows = fig7_rows(outcomes);
    let mut written = Vec::new();
    plots::put(dir, "fig7_table.md", &fig7_markdown(&rows), &mut written)?;
    plots::put(dir, "fig7_table.csv", &fig7_csv(&rows), &mut written)?;
    for set in [TaskSet::Learn, TaskSet::Play] {
        if !set_rows(&rows, set).is_empty() {
            let p = dir.join(format!("fig7_{}.png", set_name(set)));
            plot_fig7(&p, outcomes, &rows, set)?;
            written.push(p);
        }
    }
    Ok(written)
}

/// Writes Fig. 8's plot and tables into `dir`.
pub fn write_fig8(dir: &Path, f: &Fig8) -> Result<Vec<PathBuf>, TrainError> {
    std::fs::create_dir_all(dir).map_err(|e| FileError::new(dir, format!("cannot create: {e}")))?;
    let mut written = Vec::new();
    plots::put(dir, "fig8_table.md", &fig8_markdown(f), &mut written)?;
    plots::put(dir, "fig8_table.csv", &fig8_csv(f), &mut written)?;
    let p = dir.join("fig8.png");
    plot_fig8(&p, f)?;
    written.push(p);
    Ok(written)
}

/// A training loss curve (the segmenter's report), with a 25-step moving average.
pub fn plot_loss(path: &Path, losses: &[f64]) -> Result<(), TrainError> {
    let err = plots::draw_error(path);
    let root = plots::canvas(path, (800, 400))?;
    let y_max = losses
        .iter()
        .cloned()
        .filter(|v| v.is_finite())
        .fold(1e-3, f64::max)
        * 1.05;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "segmenter training loss (weighted cross-entropy)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..losses.len().max(1) as f64, 0.0..y_max)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("loss")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(&err)?;
    chart
        .draw_series(LineSeries::new(
            losses.iter().enumerate().map(|(i, l)| (i as f64, *l)),
            RGBColor(160, 180, 220).stroke_width(1),
        ))
        .map_err(&err)?;
    let window = 25;
    let smooth: Vec<(f64, f64)> = (0..losses.len())
        .map(|i| {
            let lo = i.saturating_sub(window - 1);
            let slice = &losses[lo..=i];
            (i as f64, slice.iter().sum::<f64>() / slice.len() as f64)
        })
        .collect();
    chart
        .draw_series(LineSeries::new(
            smooth,
            RGBColor(30, 70, 180).stroke_width(2),
        ))
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}
