//! `train gail | bc | fig7 | fig8 | score`: the imitation half and the model bundle.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use learning::imitation::{self, ImitationConfig};
use learning::scoring::Scorer;
use learning::{bundle, checkpoint, ppo};
use serde_json::json;
use twin::board::TargetId;
use twin::measurement::Measurement;

use crate::figures;
use crate::gail_units;
use crate::units::Unit;
use crate::{Common, bar, env_config, interrupt_on_ctrl_c, load_model, report};

#[derive(clap::Subcommand)]
pub enum ImitationCommand {
    /// The whole imitation pipeline (PPO → demonstrations → BC → GAIL → evaluation) into a
    /// model bundle, plus Fig. 7 and Fig. 8.
    Gail {
        /// Where the bundle goes (replaced only once the new one is complete).
        #[arg(long, default_value = "runs/bundle")]
        bundle: PathBuf,
        /// Where the Fig. 7/8 plots and tables go (default: BUNDLE-figures).
        #[arg(long)]
        figures: Option<PathBuf>,
        /// Tasks (default all twelve), comma separated.
        #[arg(long, value_delimiter = ',')]
        tasks: Vec<TargetId>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// GAIL rounds (overrides the config).
        #[arg(long)]
        rounds: Option<usize>,
        /// PPO episodes per seed (overrides the config).
        #[arg(long)]
        ppo_episodes: Option<usize>,
        /// Pipeline settings as JSON (any subset of the fields of `ImitationConfig`).
        #[arg(long)]
        config: Option<PathBuf>,
        #[arg(long)]
        threads: Option<usize>,
        /// Run one stage alone, for a cluster (docs/training.md): `ppo` and `evaluation` as
        /// unit --unit I of --units N, `train` once every PPO unit is in --dir; then
        /// `train merge DIR` writes the bundle. Every stage takes the same protocol options.
        #[arg(long, value_enum, requires = "dir", conflicts_with_all = ["bundle", "figures"])]
        stage: Option<Stage>,
        /// The directory the stages share (with --stage).
        #[arg(long, requires = "stage")]
        dir: Option<PathBuf>,
        /// This unit of the stage (0-based; job j is in unit j mod --units).
        #[arg(long, requires = "units")]
        unit: Option<usize>,
        /// How many units the stage is split into.
        #[arg(long, requires = "unit")]
        units: Option<usize>,
        #[command(flatten)]
        common: Common,
    },
    /// Behaviour cloning on one task's demonstrations from a bundle, into a checkpoint.
    Bc {
        #[arg(long)]
        bundle: PathBuf,
        #[arg(long)]
        task: TargetId,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Checkpoint directory (default: runs/bc-TASK-sSEED).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        #[command(flatten)]
        common: Common,
    },
    /// Fig. 7 from a bundle: plots per task set and the table.
    Fig7 {
        #[arg(long)]
        bundle: PathBuf,
        #[arg(long, default_value = "runs/fig7")]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// Fig. 8: the bundle's discriminator on the bundle's evaluation trajectories (no training).
    Fig8 {
        #[arg(long)]
        bundle: PathBuf,
        /// Also write the plot and tables here.
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// Trajectory correction from files: PPO's trajectory with the roll of an expert's
    /// recording (e.g. `rig replay PPO.csv --free roll --record expert.csv`).
    Correct {
        /// The replayed (PPO) trajectory.
        #[arg(long)]
        ppo: PathBuf,
        /// The recording whose roll to take (any uniform period; interpolated onto PPO's).
        #[arg(long)]
        expert: PathBuf,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        json: bool,
    },
    /// D_w of a recorded trajectory (measurement format) for a task, and eq. (6) with --c5/--c6.
    Score {
        #[arg(long)]
        bundle: PathBuf,
        #[arg(long)]
        data: PathBuf,
        #[arg(long)]
        task: TargetId,
        /// Instructor weight on D_w (eq. 6).
        #[arg(long)]
        c5: Option<f64>,
        /// Instructor weight on time (eq. 6).
        #[arg(long)]
        c6: Option<f64>,
        #[arg(long)]
        json: bool,
    },
}

/// A stage of `train gail` run alone ([`crate::gail_units`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Stage {
    /// Stage 1's PPO runs, one unit of them.
    Ppo,
    /// Demonstrations, behaviour cloning, GAIL and the live score, from every PPO unit.
    Train,
    /// Stage 5's evaluation trajectories, one unit of the tasks.
    Evaluation,
}

impl Stage {
    /// As `--stage` takes it.
    fn name(self) -> &'static str {
        match self {
            Stage::Ppo => "ppo",
            Stage::Train => "train",
            Stage::Evaluation => "evaluation",
        }
    }
}

fn threads_or_cores(threads: Option<usize>) -> usize {
    threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    })
}

fn read_config(path: Option<&Path>) -> Result<ImitationConfig> {
    Ok(match path {
        None => ImitationConfig::default(),
        Some(p) => {
            let text = twin::error::read_text(p)?;
            serde_json::from_str(&text)
                .map_err(|e| anyhow::anyhow!("{}:{}:{}: {e}", p.display(), e.line(), e.column()))?
        }
    })
}

fn command_line() -> String {
    std::env::args().collect::<Vec<_>>().join(" ")
}

/// The progress bar's message, and one line per stage on stderr (also when no terminal shows
/// the bar).
fn show_stage(
    pb: &indicatif::ProgressBar,
    last_stage: &std::sync::Mutex<String>,
    stage: &str,
    done: usize,
    total: usize,
) {
    let mut last = last_stage.lock().unwrap();
    if *last != stage {
        pb.suspend(|| eprintln!("imitation: {stage}"));
        *last = stage.to_string();
    }
    pb.set_message(format!("{stage} {done}/{total}"));
    if stage == "gail" {
        pb.set_position(done as u64);
    }
}

/// Saves the pipeline's result as a bundle at `dir`, writes Fig. 7 and Fig. 8 (into
/// `figures_dir`, default `DIR-figures`) and prints their tables; `train gail` and the merge
/// of its stages end here. Fails, after writing, when GAIL was interrupted.
pub fn write_bundle(
    dir: &Path,
    figures_dir: Option<PathBuf>,
    im: &imitation::Imitation,
    provenance: bundle::Provenance,
    json_out: bool,
) -> Result<()> {
    let manifest = bundle::save(dir, im, provenance)?;
    let figures_dir = figures_dir.unwrap_or_else(|| {
        let mut name = dir.file_name().unwrap_or_default().to_os_string();
        name.push("-figures");
        dir.with_file_name(name)
    });
    let loaded = bundle::load(dir).context("re-reading the bundle just written")?;
    let fig8 = figures::fig8(&loaded)?;
    let mut written = figures::write_fig7(&figures_dir, &im.outcomes)?;
    written.extend(figures::write_fig8(&figures_dir, &fig8)?);
    let rows = figures::fig7_rows(&im.outcomes);
    if json_out {
        println!(
            "{}",
            json!({
                "bundle": dir,
                "wall_seconds": im.wall_seconds,
                "stage_seconds": im.stage_seconds,
                "rounds": im.rounds,
                "completed": im.completed,
                "training_data_hash": manifest.training_data_hash,
                "fig7": rows,
                "fig8": fig8,
                "files": written,
            })
        );
    } else {
        print!("{}", figures::fig7_markdown(&rows));
        println!();
        print!("{}", figures::fig8_markdown(&fig8));
        let stages: Vec<String> = im
            .stage_seconds
            .iter()
            .map(|(k, v)| format!("{k} {v:.0} s"))
            .collect();
        eprintln!(
            "bundle in {} ({} GAIL rounds, {:.0} s: {}); figures in {}",
            dir.display(),
            im.rounds,
            im.wall_seconds,
            stages.join(", "),
            figures_dir.display()
        );
    }
    if !im.completed {
        bail!(
            "interrupted after {} GAIL rounds; the bundle in {} says so (completed: false)",
            im.rounds,
            dir.display()
        );
    }
    Ok(())
}

/// `train gail --stage …`: one stage alone into `dir`.
fn run_stage(
    stage: Stage,
    protocol: &gail_units::Protocol,
    dir: &Path,
    unit: Option<usize>,
    units: Option<usize>,
    threads: usize,
    json_out: bool,
) -> Result<()> {
    let started = std::time::Instant::now();
    let unit = match (stage, unit, units) {
        (Stage::Train, None, None) => None,
        (Stage::Train, _, _) => bail!("--stage train runs whole on one machine: no --unit/--units"),
        (_, Some(i), Some(n)) => Some(Unit::new(i, n)?),
        (_, _, _) => bail!("--stage ppo and --stage evaluation need --unit I --units N"),
    };
    let interrupt = interrupt_on_ctrl_c();
    let pb = bar(0, "imitation");
    let written = match (stage, unit) {
        (Stage::Ppo, Some(unit)) => {
            gail_units::run_ppo_unit(protocol, unit, dir, threads, &interrupt, |done, total| {
                pb.set_length(total as u64);
                pb.set_position(done as u64);
                pb.set_message("ppo");
            })?
        }
        (Stage::Evaluation, Some(unit)) => {
            gail_units::run_evaluation_unit(protocol, unit, dir, threads)?
        }
        _ => {
            let last_stage = std::sync::Mutex::new(String::new());
            gail_units::run_train(protocol, dir, threads, &interrupt, |stage, done, total| {
                show_stage(&pb, &last_stage, stage, done, total)
            })?
        }
    };
    pb.finish_and_clear();
    let seconds = started.elapsed().as_secs_f64();
    if json_out {
        println!(
            "{}",
            json!({"stage": stage.name(), "unit": unit.map(|u| u.index), "units": unit.map(|u| u.count), "protocol": protocol.fingerprint(), "wall_seconds": seconds, "written": written})
        );
    } else {
        let which = unit.map_or(String::new(), |u| {
            format!(" unit {} of {}", u.index, u.count)
        });
        eprintln!(
            "stage {}{which} in {seconds:.0} s: wrote {}",
            stage.name(),
            written.display()
        );
    }
    Ok(())
}

pub fn run(command: ImitationCommand) -> Result<()> {
    match command {
        ImitationCommand::Gail {
            bundle: dir,
            figures: figures_dir,
            tasks,
            seed,
            rounds,
            ppo_episodes,
            config,
            threads,
            stage,
            dir: stages_dir,
            unit,
            units,
            common,
        } => {
            let mut config = read_config(config.as_deref())?;
            if let Some(r) = rounds {
                config.gail.rounds = r;
            }
            if let Some(e) = ppo_episodes {
                config.ppo_episodes = e;
            }
            let model = load_model(common.model.as_deref())?;
            let tasks: Vec<TargetId> = if tasks.is_empty() {
                TargetId::all().collect()
            } else {
                tasks
            };
            let threads = threads_or_cores(threads);
            if let (Some(stage), Some(stages_dir)) = (stage, stages_dir) {
                let protocol = gail_units::Protocol {
                    config,
                    model,
                    model_file: common.model.as_ref().map(|p| p.display().to_string()),
                    tasks,
                    seed,
                };
                return run_stage(
                    stage,
                    &protocol,
                    &stages_dir,
                    unit,
                    units,
                    threads,
                    common.json,
                );
            }
            let interrupt = interrupt_on_ctrl_c();
            let pb = bar(config.gail.rounds as u64, "imitation");
            let last_stage = std::sync::Mutex::new(String::new());
            let im = imitation::run(
                &config,
                &model,
                &tasks,
                seed,
                threads,
                &interrupt,
                |stage, done, total| show_stage(&pb, &last_stage, stage, done, total),
            )?;
            pb.finish_and_clear();
            let provenance = bundle::Provenance {
                model_file: common.model.as_ref().map(|p| p.display().to_string()),
                seed,
                config,
                command: command_line(),
            };
            write_bundle(&dir, figures_dir, &im, provenance, common.json)?;
        }
        ImitationCommand::Bc {
            bundle: dir,
            task,
            seed,
            checkpoint: out,
            common,
        } => {
            let b = bundle::load(&dir)?;
            let demos = bundle::load_demonstrations(&b)?;
            let set = demos.get(&task.to_string()).with_context(|| {
                format!(
                    "{}: the bundle has no demonstrations for {task}",
                    dir.display()
                )
            })?;
            let episodes: Vec<_> = set.iter().map(|e| e.to_episode(task)).collect();
            let refs: Vec<_> = episodes.iter().collect();
            let agent = learning::bc::clone_policy(&refs, &b.manifest.config.bc(), seed);
            let mse = learning::bc::mse(&agent, &learning::bc::pairs(&refs));
            let env = env_config(&common, task)?;
            let r = ppo::test_return(&agent, &env);
            let out = out.unwrap_or_else(|| PathBuf::from(format!("runs/bc-{task}-s{seed}")));
            let mut meta = checkpoint::meta(
                "bc",
                &task.to_string(),
                seed,
                0,
                serde_json::to_value(b.manifest.config.bc_epochs)?,
            );
            meta.test_curve = vec![(0, r)];
            checkpoint::save_ppo(&out, &agent, meta)?;
            eprintln!("checkpoint in {}", out.display());
            report(
                task,
                r,
                &Vec::new(),
                common.json,
                json!({"mse": mse, "demonstrations": refs.len(), "checkpoint": out}),
            );
        }
        ImitationCommand::Fig7 {
            bundle: dir,
            out,
            json: json_out,
        } => {
            let b = bundle::load(&dir)?;
            let written = figures::write_fig7(&out, &b.results.outcomes)?;
            let rows = figures::fig7_rows(&b.results.outcomes);
            if json_out {
                println!("{}", json!({"rows": rows, "files": written}));
            } else {
                print!("{}", figures::fig7_markdown(&rows));
                for p in &written {
                    eprintln!("wrote {}", p.display());
                }
            }
        }
        ImitationCommand::Fig8 {
            bundle: dir,
            out,
            json: json_out,
        } => {
            let b = bundle::load(&dir)?;
            let f = figures::fig8(&b)?;
            if let Some(out) = &out {
                for p in figures::write_fig8(out, &f)? {
                    eprintln!("wrote {}", p.display());
                }
            }
            if json_out {
                println!("{}", serde_json::to_string(&f)?);
            } else {
                print!("{}", figures::fig8_markdown(&f));
            }
        }
        ImitationCommand::Correct {
            ppo,
            expert,
            out,
            json: json_out,
        } => {
            let p = twin::trajectory::Trajectory::load(&ppo)?;
            let e = twin::trajectory::Trajectory::load(&expert)?;
            let fixed = learning::correction::correct(&p, &e)
                .map_err(|m| anyhow::anyhow!("{} with {}: {m}", ppo.display(), expert.display()))?;
            fixed.save(&out)?;
            let change = (fixed
                .positions
                .iter()
                .zip(&p.positions)
                .map(|(a, b)| (a[3] - b[3]).powi(2))
                .sum::<f64>()
                / fixed.len() as f64)
                .sqrt()
                .to_degrees();
            if json_out {
                println!(
                    "{}",
                    json!({"samples": fixed.len(), "duration_s": fixed.duration(), "roll_change_rms_deg": change, "out": out})
                );
            } else {
                eprintln!(
                    "wrote {} ({} samples; roll changed by {change:.1}° RMS)",
                    out.display(),
                    fixed.len()
                );
            }
        }
        ImitationCommand::Score {
            bundle: dir,
            data,
            task,
            c5,
            c6,
            json: json_out,
        } => {
            let b = bundle::load(&dir)?;
            if !b.manifest.tasks.contains(&task.to_string()) {
                bail!(
                    "{}: the bundle was trained on {:?}, not {task}",
                    dir.display(),
                    b.manifest.tasks
                );
            }
            let m = Measurement::load(&data)?;
            let scorer = Scorer::new(&b.discriminator);
            let s = scorer
                .score_measurement(&m, task)
                .map_err(|e| anyhow::anyhow!("{}: {e}", data.display()))?;
            let weighted = match (c5, c6) {
                (Some(c5), Some(c6)) => Some(s.live_score(c5, c6)),
                (None, None) => None,
                _ => bail!("give both --c5 and --c6 for the eq. (6) score"),
            };
            if json_out {
                let mut obj = json!({"d_w": s.d_w, "time_s": s.time_s});
                if let Some(v) = weighted {
                    obj["score"] = json!(v);
                }
                println!("{obj}");
            } else {
                println!(
                    "{task}: D_w = {:.4} over {} pairs, time {:.2} s",
                    s.d_w, s.pairs, s.time_s
                );
                if let Some(v) = weighted {
                    println!("eq. (6) score = {v:.3}");
                }
            }
        }
    }
    Ok(())
}
