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
            let interrupt = interrupt_on_ctrl_c();
            let pb = bar(config.gail.rounds as u64, "imitation");
            let last_stage = std::sync::Mutex::new(String::new());
            let im = imitation::run(
                &config,
                &model,
                &tasks,
                seed,
                threads_or_cores(threads),
                &interrupt,
                |stage, done, total| {
                    // One line per stage on stderr, also when no terminal shows the bar.
                    let mut last = last_stage.lock().unwrap();
                    if *last != stage {
                        pb.suspend(|| eprintln!("imitation: {stage}"));
                        *last = stage.to_string();
                    }
                    pb.set_message(format!("{stage} {done}/{total}"));
                    if stage == "gail" {
                        pb.set_position(done as u64);
                    }
                },
            )?;
            pb.finish_and_clear();
            let command_line: Vec<String> = std::env::args().collect();
            let manifest = bundle::save(
                &dir,
                &im,
                bundle::Provenance {
                    model_file: common.model.as_ref().map(|p| p.display().to_string()),
                    seed,
                    config,
                    command: command_line.join(" "),
                },
            )?;
            let figures_dir = figures_dir.unwrap_or_else(|| {
                let mut name = dir.file_name().unwrap_or_default().to_os_string();
                name.push("-figures");
                dir.with_file_name(name)
            });
            let loaded = bundle::load(&dir).context("re-reading the bundle just written")?;
            let fig8 = figures::fig8(&loaded)?;
            let mut written = figures::write_fig7(&figures_dir, &im.outcomes)?;
            written.extend(figures::write_fig8(&figures_dir, &fig8)?);
            let rows = figures::fig7_rows(&im.outcomes);
            if common.json {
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
