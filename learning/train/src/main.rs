//! `train`: offline training and the paper's experiments on the twin.
//!
//! With `--json` a command prints exactly one JSON object on stdout (scripts depend on it);
//! progress goes to stderr. Ctrl-C stops a run cleanly: the last checkpoint and the logs stay.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use learning::env::{EnvConfig, Perturbation, ReachEnv};
use learning::{Curve, Interrupt, checkpoint, ddpg, experts, optimum, ppo, rrt};
use serde_json::json;
use twin::actuator::ActuatorModel;
use twin::board::{EPISODE_STEPS, TargetId};

mod fig6;
mod figures;
mod gail_units;
mod imitation;
mod units;
mod vision;

/// What `train --version` prints: the crate's version and the learners' results revision
/// (`learning::RESULTS_REVISION`), which the sweep scripts record in their stamps.
static VERSION: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    format!(
        "{} (results revision {})",
        env!("CARGO_PKG_VERSION"),
        learning::RESULTS_REVISION
    )
});

#[derive(Parser)]
#[command(
    name = "train",
    version = VERSION.as_str(),
    about = "Train and evaluate the reaching agents on the rig's twin"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct Common {
    /// Actuator model file (TOML, rig-model.md §5); default: the simulated rig's true model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Subcommand)]
enum Command {
    /// PPO on one task.
    Ppo(PpoArgs),
    /// One target-conditioned PPO policy trained on several tasks at once (default all 12),
    /// `--episodes` of each.
    PpoShared(PpoSharedArgs),
    /// DDPG on one task, same nets and protocol.
    Ddpg(DdpgArgs),
    /// RRT (2 mm step, ≤ 2000 vertices), `--runs` runs from `--seed` on.
    Rrt(RrtArgs),
    /// The two synthetic experts' five demonstrations each; `--out` writes them as trajectories.
    Experts(ExpertsArgs),
    /// The best return trajectory optimisation finds on the twin.
    Optimum(OptimumArgs),
    /// Evaluate a saved PPO checkpoint with the mean action.
    Eval(EvalArgs),
    /// The whole Fig. 6 protocol: plots (PNG), table (CSV, Markdown) and raw results (JSON);
    /// with --unit I --units N one share of it, for `train merge`.
    Fig6(Fig6Args),
    /// Assembles the units of a protocol run on several machines (`train fig6 --unit I
    /// --units N --out DIR` each, or `train gail`'s stages with --dir DIR) into the outputs
    /// the one-machine run writes, byte for byte; refuses a missing unit or a unit of another
    /// protocol.
    Merge(MergeArgs),
    /// Benchmarks: environment steps per second; with --bundle also scoring latency.
    Bench(BenchArgs),
    #[command(flatten)]
    Imitation(imitation::ImitationCommand),
    #[command(flatten)]
    Vision(vision::VisionCommand),
}

/// What both PPO commands take.
#[derive(clap::Args)]
struct PpoRunArgs {
    /// Episodes (of each task, for a shared policy).
    #[arg(long, default_value_t = 1500)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Checkpoint directory (default: runs/ppo-TASK-sSEED, or runs/ppo-shared-sSEED). A
    /// per-task run rewrites it after every test; a shared one writes it at the end.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Hyper-parameters as JSON: any subset of the fields of `PpoConfig`, the others keep the
    /// protocol's defaults (`PpoConfig::default`, or `PpoConfig::shared`).
    #[arg(long)]
    config: Option<PathBuf>,
}

#[derive(clap::Args)]
struct PpoArgs {
    #[arg(long)]
    task: TargetId,
    #[command(flatten)]
    run: PpoRunArgs,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct PpoSharedArgs {
    /// Tasks (default all twelve), comma separated.
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<TargetId>,
    #[command(flatten)]
    run: PpoRunArgs,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct DdpgArgs {
    #[arg(long)]
    task: TargetId,
    #[arg(long, default_value_t = 1500)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct RrtArgs {
    #[arg(long)]
    task: TargetId,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 10)]
    runs: u64,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct ExpertsArgs {
    #[arg(long)]
    task: TargetId,
    #[arg(long)]
    out: Option<PathBuf>,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct OptimumArgs {
    #[arg(long)]
    task: TargetId,
    #[arg(long, default_value_t = 300)]
    iterations: usize,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct EvalArgs {
    #[arg(long)]
    checkpoint: PathBuf,
    /// The task to test on: required for a shared policy (`train ppo-shared`), one of its tasks.
    #[arg(long)]
    task: Option<TargetId>,
    /// Print every step: tip distance, action and joints.
    #[arg(long)]
    trace: bool,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct Fig6Args {
    #[arg(long, default_value = "runs/fig6")]
    out: PathBuf,
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    #[arg(long, default_value_t = 1500)]
    episodes: usize,
    /// Tasks (default all twelve), comma separated.
    #[arg(long, value_delimiter = ',')]
    tasks: Vec<TargetId>,
    /// Worker threads (default: the cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Run only this unit of the protocol (0-based; job j is in unit j mod --units), writing
    /// `fig6-unit-I-of-N.json` into --out for `train merge`.
    #[arg(long, requires = "units")]
    unit: Option<usize>,
    /// How many units the protocol is split into.
    #[arg(long, requires = "unit")]
    units: Option<usize>,
    #[command(flatten)]
    common: Common,
}

#[derive(clap::Args)]
struct MergeArgs {
    /// The directory the units wrote into.
    dir: PathBuf,
    /// Where to write `train fig6`'s outputs (default: DIR).
    #[arg(long, conflicts_with_all = ["bundle", "figures"])]
    out: Option<PathBuf>,
    /// Where the bundle of `train gail`'s stages goes (default: DIR/bundle).
    #[arg(long)]
    bundle: Option<PathBuf>,
    /// Where their Fig. 7/8 plots and tables go (default: BUNDLE-figures).
    #[arg(long)]
    figures: Option<PathBuf>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("learner").multiple(true).args(["ppo", "ddpg"])))]
struct BenchArgs {
    #[arg(long, default_value_t = 200_000)]
    steps: usize,
    /// A model bundle whose discriminator to time.
    #[arg(long)]
    bundle: Option<PathBuf>,
    /// Also time a whole PPO run (`--episodes`, `--task`, seed 0) by phase, with the
    /// arithmetic of one minibatch step against the core's peak.
    #[arg(long)]
    ppo: bool,
    /// Also time whole DDPG runs (`--episodes`, `--task`, seed 0), and one gradient step
    /// hand-written (`learning::ddpg_pass`) beside the same step through burn.
    #[arg(long)]
    ddpg: bool,
    #[arg(long, default_value_t = 1500, requires = "learner")]
    episodes: usize,
    #[arg(long, default_value = "T3", requires = "learner")]
    task: TargetId,
    /// Whole runs of each learner to time (the fastest, median and slowest are shown).
    #[arg(long, default_value_t = 5, requires = "learner")]
    runs: usize,
}

/// Scoring latency: one pair through the plain-Rust scorer, a live tick, and the burn batch.
fn bench_scoring(dir: &Path) -> Result<()> {
    use learning::gail::transitions;
    let b = learning::bundle::load(dir)?;
    let scorer = learning::scoring::Scorer::new(&b.discriminator);
    let (task, kinds) = b
        .evaluation
        .iter()
        .next()
        .context("the bundle has no evaluation data")?;
    let target: TargetId = task.parse().map_err(|m: String| anyhow::anyhow!(m))?;
    let episode = kinds["expert"][0].to_episode(target);
    let pairs = transitions(&[&episode]);
    let rounds = 2000;
    let started = Instant::now();
    let mut sink = 0.0;
    for _ in 0..rounds {
        for p in &pairs {
            sink += scorer.score(std::hint::black_box(p));
        }
    }
    let per_pair = started.elapsed().as_secs_f64() / (rounds * pairs.len()) as f64;
    let started = Instant::now();
    for _ in 0..rounds / 10 {
        let mut live = learning::scoring::LiveScore::new(target);
        for q in &episode.positions {
            sink += live.push(&scorer, *q).unwrap_or(0.0);
        }
    }
    let per_tick = started.elapsed().as_secs_f64() / (rounds / 10 * episode.positions.len()) as f64;
    let started = Instant::now();
    for _ in 0..rounds / 10 {
        sink += b
            .discriminator
            .trajectory_score(std::hint::black_box(&pairs));
    }
    let per_batched = started.elapsed().as_secs_f64() / (rounds / 10 * pairs.len()) as f64;
    std::hint::black_box(sink);
    println!(
        "scoring: {:.1} µs per pair (plain Rust), {:.1} µs per live tick, {:.1} µs per pair in a burn batch of {}",
        per_pair * 1e6,
        per_tick * 1e6,
        per_batched * 1e6,
        pairs.len()
    );
    Ok(())
}

fn load_model(path: Option<&Path>) -> Result<ActuatorModel> {
    match path {
        None => Ok(twin::true_model::default_true_model()),
        Some(p) => {
            let model = twin::model_file::load_model(p)?;
            model
                .validate()
                .map_err(|m| anyhow::anyhow!("{}: {m}", p.display()))?;
            Ok(model)
        }
    }
}

fn env_config(common: &Common, task: TargetId) -> Result<EnvConfig> {
    Ok(EnvConfig::nominal(
        load_model(common.model.as_deref())?,
        task,
    ))
}

/// The tasks a `--tasks` list names, or all twelve when it names none.
fn tasks_or_all(tasks: Vec<TargetId>) -> Vec<TargetId> {
    if tasks.is_empty() {
        TargetId::all().collect()
    } else {
        tasks
    }
}

/// A PPO checkpoint's metadata, with the model file the run trained on.
fn ppo_meta(
    tasks: &str,
    seed: u64,
    episodes: usize,
    config: &ppo::PpoConfig,
    common: &Common,
) -> Result<checkpoint::CheckpointMeta> {
    let mut meta = checkpoint::meta("ppo", tasks, seed, episodes, serde_json::to_value(config)?);
    meta.model_file = common.model.as_ref().map(|p| p.display().to_string());
    Ok(meta)
}

fn interrupt_on_ctrl_c() -> Interrupt {
    let interrupt = Interrupt::new();
    let flag = interrupt.clone();
    // Signals are received on a thread of their own, so the message can be printed safely.
    // Installed once per process: every subcommand calls this once.
    if let Ok(mut signals) = signal_hook::iterator::Signals::new([signal_hook::consts::SIGINT]) {
        std::thread::spawn(move || {
            for _ in signals.forever() {
                eprintln!(
                    "\ninterrupted: finishing the current update, keeping the last checkpoint"
                );
                flag.set();
            }
        });
    }
    interrupt
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix} [{elapsed_precise}] {bar:40} {pos}/{len} {msg} (eta {eta})",
        )
        .expect("valid template"),
    );
    pb.set_prefix(what.to_string());
    pb
}

fn report(
    task: TargetId,
    final_return: f64,
    curve: &Curve,
    json_out: bool,
    extra: serde_json::Value,
) {
    if json_out {
        let mut obj = json!({
            "task": task.to_string(),
            "final_test_return": final_return,
            "test_curve": curve.iter().map(|(e, r)| json!([e, r])).collect::<Vec<_>>(),
        });
        if let (Some(o), Some(x)) = (obj.as_object_mut(), extra.as_object()) {
            for (k, v) in x {
                o.insert(k.clone(), v.clone());
            }
        }
        println!("{obj}");
    } else {
        println!("{task}: final test return {final_return:.1}");
        for (e, r) in curve {
            println!("  episode {e:>5}: {r:.1}");
        }
    }
}

fn main() {
    keep_freed_memory();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {e:#}");
        std::process::exit(2);
    }
}

/// Trick (speed): glibc hands every freed block above 128 kB back to the OS and the next
/// allocation faults it in again, zeroed; a training step allocates and frees its tensors
/// thousands of times, and that cost a third of the CPU time of `train ppo` (sys time 0.53 of
/// 2.26 s on 400 episodes). Keeping freed memory in the process removes it; results are the
/// same bit for bit.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters, before any thread is started.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Ppo(args) => run_ppo(args)?,
        Command::PpoShared(args) => run_ppo_shared(args)?,
        Command::Ddpg(args) => run_ddpg(args)?,
        Command::Rrt(args) => run_rrt(args)?,
        Command::Experts(args) => run_experts(args)?,
        Command::Optimum(args) => run_optimum(args)?,
        Command::Eval(args) => run_eval(args)?,
        Command::Fig6(args) => run_fig6(args)?,
        Command::Merge(args) => run_merge(args)?,
        Command::Imitation(c) => imitation::run(c)?,
        Command::Vision(c) => vision::run(c)?,
        Command::Bench(args) => run_bench(args)?,
    }
    Ok(())
}

fn run_ppo(args: PpoArgs) -> Result<()> {
    let PpoArgs {
        task,
        run:
            PpoRunArgs {
                episodes,
                seed,
                checkpoint,
                config,
            },
        common,
    } = args;
    let env = env_config(&common, task)?;
    let dir = checkpoint.unwrap_or_else(|| PathBuf::from(format!("runs/ppo-{task}-s{seed}")));
    let config = ppo_config(config.as_deref(), ppo::PpoConfig::default())?;
    let interrupt = interrupt_on_ctrl_c();
    let pb = bar(episodes as u64, &format!("ppo {task} seed {seed}"));
    let meta = ppo_meta(&task.to_string(), seed, 0, &config, &common)?;
    let mut last_saved = None;
    let mut save_error = None;
    let run = ppo::train(
        &config,
        &env,
        episodes,
        seed,
        &interrupt,
        |done, agent, test| {
            pb.set_position(done as u64);
            if let Some((_, r)) = test.last() {
                pb.set_message(format!("test {r:.0}"));
            }
            // Checkpoint after every test, so an interrupted run keeps its last one.
            if test.len() != last_saved.unwrap_or(usize::MAX) && !test.is_empty() {
                last_saved = Some(test.len());
                let m = checkpoint::CheckpointMeta {
                    episodes: done,
                    test_curve: test.clone(),
                    ..meta.clone()
                };
                if let Err(e) = checkpoint::save_ppo(&dir, agent, m) {
                    save_error = Some(e);
                }
            }
        },
    )?;
    pb.finish_and_clear();
    if let Some(e) = save_error {
        return Err(e).context("saving the checkpoint");
    }
    checkpoint::save_ppo(
        &dir,
        &run.agent,
        checkpoint::CheckpointMeta {
            episodes: run.episodes,
            train_curve: run.train_curve.clone(),
            test_curve: run.test_curve.clone(),
            ..meta
        },
    )?;
    let final_return = run.test_curve.last().map(|p| p.1).unwrap_or(f64::NAN);
    if run.episodes < episodes {
        eprintln!(
            "stopped after {} of {episodes} episodes; checkpoint in {}",
            run.episodes,
            dir.display()
        );
    } else {
        eprintln!("checkpoint in {}", dir.display());
    }
    report(
        task,
        final_return,
        &run.test_curve,
        common.json,
        json!({"episodes": run.episodes, "checkpoint": dir,
               "final_distance_mm": run.final_test.final_distance * 1e3,
               "mean_policy_shift": run.mean_policy_shift}),
    );
    Ok(())
}

/// PPO hyper-parameters from a JSON file of any subset of `PpoConfig`'s fields; the fields it
/// leaves out keep `default`'s values.
fn ppo_config(path: Option<&Path>, default: ppo::PpoConfig) -> Result<ppo::PpoConfig> {
    let Some(p) = path else { return Ok(default) };
    let text = twin::error::read_text(p)?;
    let at =
        |e: serde_json::Error| anyhow::anyhow!("{}:{}:{}: {e}", p.display(), e.line(), e.column());
    // Parsed as a whole first, so an unknown field or a wrong type is named with its line.
    serde_json::from_str::<ppo::PpoConfig>(&text).map_err(at)?;
    let given: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&text).map_err(at)?;
    let mut value = serde_json::to_value(&default)?;
    for (k, v) in given {
        value[k] = v;
    }
    Ok(serde_json::from_value(value)?)
}

fn run_ppo_shared(args: PpoSharedArgs) -> Result<()> {
    let PpoSharedArgs {
        tasks,
        run:
            PpoRunArgs {
                episodes,
                seed,
                checkpoint,
                config,
            },
        common,
    } = args;
    let model = load_model(common.model.as_deref())?;
    let tasks: Vec<EnvConfig> = tasks_or_all(tasks)
        .into_iter()
        .map(|t| EnvConfig::nominal(model.clone(), t))
        .collect();
    let config = ppo_config(config.as_deref(), ppo::PpoConfig::shared(tasks.len()))?;
    let dir = checkpoint.unwrap_or_else(|| PathBuf::from(format!("runs/ppo-shared-s{seed}")));
    let interrupt = interrupt_on_ctrl_c();
    let pb = bar(episodes as u64, &format!("ppo shared seed {seed}"));
    let run = ppo::train_shared(&config, &tasks, episodes, seed, &interrupt, |done, _, _| {
        pb.set_position(done as u64)
    })?;
    pb.finish_and_clear();
    let names: Vec<String> = tasks.iter().map(|t| t.target.to_string()).collect();
    let mut meta = ppo_meta(
        &names.join(","),
        seed,
        run.episodes_per_task,
        &config,
        &common,
    )?;
    meta.train_curve = run.train_curve.clone();
    checkpoint::save_ppo(&dir, &run.agent, meta)?;
    let per_task: Vec<serde_json::Value> = tasks
        .iter()
        .zip(&run.final_tests)
        .zip(&run.test_curves)
        .map(|((t, e), c)| {
            json!({"task": t.target.to_string(), "final_test_return": e.episode_return(),
                   "final_distance_mm": e.final_distance * 1e3, "test_curve": c})
        })
        .collect();
    if common.json {
        println!(
            "{}",
            json!({"episodes_per_task": run.episodes_per_task, "seed": seed, "checkpoint": dir,
                   "tasks": per_task, "wall_s": run.timings.collect_s + run.timings.learn_s + run.timings.test_s,
                   "mean_policy_shift": run.mean_policy_shift})
        );
    } else {
        for (t, e) in tasks.iter().zip(&run.final_tests) {
            println!(
                "{}: final test return {:.1}, final distance {:.2} mm",
                t.target,
                e.episode_return(),
                e.final_distance * 1e3
            );
        }
        eprintln!("checkpoint in {}", dir.display());
    }
    Ok(())
}

fn run_ddpg(args: DdpgArgs) -> Result<()> {
    let DdpgArgs {
        task,
        episodes,
        seed,
        common,
    } = args;
    let env = env_config(&common, task)?;
    let interrupt = interrupt_on_ctrl_c();
    let pb = bar(episodes as u64, &format!("ddpg {task} seed {seed}"));
    let run = ddpg::train(
        &ddpg::DdpgConfig::default(),
        &env,
        episodes,
        seed,
        &interrupt,
        |done, test| {
            pb.set_position(done as u64);
            if let Some((_, r)) = test.last() {
                pb.set_message(format!("test {r:.0}"));
            }
        },
    )?;
    pb.finish_and_clear();
    let final_return = run.test_curve.last().map(|p| p.1).unwrap_or(f64::NAN);
    report(
        task,
        final_return,
        &run.test_curve,
        common.json,
        json!({"episodes": run.episodes}),
    );
    Ok(())
}

fn run_rrt(args: RrtArgs) -> Result<()> {
    let RrtArgs {
        task,
        seed,
        runs,
        common,
    } = args;
    if runs == 0 {
        bail!("--runs must be at least 1");
    }
    let env = env_config(&common, task)?;
    let mut returns = Vec::new();
    let mut vertices = Vec::new();
    for s in seed..seed + runs {
        let (plan, episode) = rrt::run(&env, &rrt::RrtConfig::default(), s)?;
        returns.push(episode.episode_return());
        vertices.push(plan.vertices);
    }
    let (mean, std) = twin::stats::mean_std(&returns);
    if !common.json {
        eprintln!("{runs} RRT runs: return {mean:.0} ± {std:.0}, vertices {vertices:?}");
    }
    report(
        task,
        mean,
        &Vec::new(),
        common.json,
        json!({"returns": returns, "vertices": vertices}),
    );
    Ok(())
}

fn run_experts(args: ExpertsArgs) -> Result<()> {
    let ExpertsArgs { task, out, common } = args;
    let env = env_config(&common, task)?;
    let demos = experts::demonstrations(&env);
    for d in &demos {
        experts::check(d).map_err(|m| anyhow::anyhow!("{} #{}: {m}", d.style.label(), d.index))?;
    }
    if let Some(dir) = &out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for d in &demos {
            let p = dir.join(format!("{task}-{}-{}.csv", d.style.label(), d.index));
            d.episode.to_trajectory().save(&p)?;
        }
        eprintln!(
            "wrote {} synthetic demonstrations to {}",
            demos.len(),
            dir.display()
        );
    }
    let returns: Vec<f64> = demos.iter().map(|d| d.episode.episode_return()).collect();
    let (mean, _) = twin::stats::mean_std(&returns);
    let per_style: Vec<serde_json::Value> = demos
        .iter()
        .map(|d| json!({"style": d.style.label(), "index": d.index, "return": d.episode.episode_return(), "final_distance_mm": d.episode.final_distance * 1e3}))
        .collect();
    report(
        task,
        mean,
        &Vec::new(),
        common.json,
        json!({"synthetic": true, "demonstrations": per_style}),
    );
    Ok(())
}

fn run_optimum(args: OptimumArgs) -> Result<()> {
    let OptimumArgs {
        task,
        iterations,
        common,
    } = args;
    let env = env_config(&common, task)?;
    let interrupt = interrupt_on_ctrl_c();
    let pb = bar(iterations as u64, &format!("optimum {task}"));
    let settings = optimum::OptimumConfig {
        iterations,
        ..Default::default()
    };
    let r = optimum::optimise(&env, &settings, &interrupt, |i, best| {
        pb.set_position(i as u64);
        pb.set_message(format!("best {best:.0}"));
    });
    pb.finish_and_clear();
    report(
        task,
        r.episode.episode_return(),
        &Vec::new(),
        common.json,
        json!({"warm_start_return": r.warm_start_return, "iterations": r.iterations, "final_distance_mm": r.episode.final_distance * 1e3}),
    );
    Ok(())
}

fn run_eval(args: EvalArgs) -> Result<()> {
    let EvalArgs {
        checkpoint: dir,
        task: asked,
        trace,
        common,
    } = args;
    let (agent, meta) = checkpoint::load_ppo(&dir)?;
    let meta_path = checkpoint::meta_path(&dir);
    // A per-task checkpoint names its task; a shared one lists them, comma separated.
    let trained_on: Vec<TargetId> = meta
        .task
        .split(',')
        .map(str::parse)
        .collect::<std::result::Result<_, String>>()
        .map_err(|m| anyhow::anyhow!("{}: task: {m}", meta_path.display()))?;
    let task = match (asked, trained_on.as_slice()) {
        (None, [only]) => *only,
        (None, _) => bail!(
            "{} is one policy for {}: name the task to test with --task",
            dir.display(),
            meta.task
        ),
        (Some(t), _) if trained_on.contains(&t) => t,
        (Some(t), _) => bail!("{} was trained on {}, not on {t}", dir.display(), meta.task),
    };
    let env = env_config(&common, task)?;
    let episode = ppo::test_episode(&agent, &env);
    let r = episode.episode_return();
    if trace {
        for (t, a) in episode.actions.iter().enumerate() {
            let q = episode.positions[t + 1];
            let d = (twin::kinematics::forward(&q) - task.position()).norm();
            eprintln!(
                "step {t:>2}: distance {:>7.2} mm, reward {:>7.1}, action {:?}, joints {:?}",
                d * 1e3,
                episode.rewards[t],
                a.map(|x| (x * 1000.0).round() / 1000.0),
                q.map(|x| (x * 10000.0).round() / 10000.0)
            );
        }
    }
    report(
        task,
        r,
        &meta.test_curve,
        common.json,
        json!({"episodes": meta.episodes, "seed": meta.seed}),
    );
    Ok(())
}

fn run_fig6(args: Fig6Args) -> Result<()> {
    let Fig6Args {
        out,
        seeds,
        episodes,
        tasks,
        threads,
        unit,
        units,
        common,
    } = args;
    if episodes == 0 || seeds == 0 {
        bail!("--episodes and --seeds must be at least 1");
    }
    let unit = match (unit, units) {
        (Some(i), Some(n)) => Some(units::Unit::new(i, n)?),
        _ => None,
    };
    let model = load_model(common.model.as_deref())?;
    let tasks = tasks_or_all(tasks);
    let threads = threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let ppo_shared = Some(ppo::PpoConfig::shared(tasks.len()));
    let config = fig6::ProtocolConfig {
        model,
        tasks,
        seeds,
        episodes,
        rrt_runs: 10,
        threads,
        ppo: ppo::PpoConfig::default(),
        ppo_shared,
        ddpg: ddpg::DdpgConfig::default(),
        optimum: optimum::OptimumConfig::default(),
    };
    let interrupt = interrupt_on_ctrl_c();
    let pb = bar(0, "fig6");
    let progress = |done: usize, total: usize, what: &str| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
        pb.set_message(what.to_string());
    };
    if let Some(unit) = unit {
        let started = Instant::now();
        let written = fig6::run_unit(&config, unit, &out, &interrupt, progress)?;
        pb.finish_and_clear();
        let seconds = started.elapsed().as_secs_f64();
        if common.json {
            println!(
                "{}",
                json!({"unit": unit.index, "units": unit.count, "protocol": fig6::fingerprint(&config), "wall_seconds": seconds, "file": written})
            );
        } else {
            eprintln!(
                "unit {} of {} in {seconds:.0} s: wrote {}",
                unit.index,
                unit.count,
                written.display()
            );
        }
        return Ok(());
    }
    let results = fig6::run(&config, &interrupt, progress)?;
    pb.finish_and_clear();
    let mut written = fig6::write_outputs(&out, &results)?;
    written.push(fig6::write_timing(
        &out,
        &json!({"wall_seconds": results.wall_seconds, "threads": config.threads}),
    )?);
    let summaries: Vec<fig6::SetSummary> =
        [twin::board::TaskSet::Learn, twin::board::TaskSet::Play]
            .into_iter()
            .map(|s| fig6::summarise(&results, s))
            .filter(|s| s.tasks > 0)
            .collect();
    if common.json {
        println!(
            "{}",
            json!({"wall_seconds": results.wall_seconds, "completed": results.completed, "summaries": summaries, "files": written})
        );
    } else {
        print!("{}", fig6::markdown(&results, &summaries));
        eprintln!("wall time {:.0} s", results.wall_seconds);
        for p in &written {
            eprintln!("wrote {}", p.display());
        }
    }
    if !results.completed {
        bail!("interrupted: partial results written to {}", out.display());
    }
    Ok(())
}

fn run_merge(args: MergeArgs) -> Result<()> {
    let MergeArgs {
        dir,
        out,
        bundle,
        figures,
        json,
    } = args;
    if gail_units::holds_stages(&dir) {
        if out.is_some() {
            bail!(
                "{}: holds train gail's stages, whose merge writes --bundle and --figures, not --out",
                dir.display()
            );
        }
        let merged = gail_units::merge(&dir)?;
        let bundle = bundle.unwrap_or_else(|| dir.join("bundle"));
        eprintln!(
            "merged train gail's stages ({} units, {:.0} s of work in all) from {}",
            merged.units,
            merged.imitation.wall_seconds,
            dir.display()
        );
        let provenance = learning::bundle::Provenance {
            model_file: merged.model_file,
            seed: merged.seed,
            config: merged.provenance_config,
            command: std::env::args().collect::<Vec<_>>().join(" "),
        };
        return imitation::write_bundle(&bundle, figures, &merged.imitation, provenance, json);
    }
    if bundle.is_some() || figures.is_some() {
        bail!(
            "{}: --bundle and --figures are for train gail's stages, and the directory holds none",
            dir.display()
        );
    }
    let out = out.unwrap_or_else(|| dir.clone());
    let (results, walls) = fig6::merge(&dir)?;
    let mut written = fig6::write_outputs(&out, &results)?;
    let total: f64 = walls.iter().sum();
    written.push(fig6::write_timing(
        &out,
        &json!({"units": walls.len(), "unit_wall_seconds": walls, "sum_wall_seconds": total}),
    )?);
    if json {
        println!(
            "{}",
            json!({"units": walls.len(), "unit_wall_seconds": walls, "files": written})
        );
    } else {
        eprintln!(
            "merged {} units ({total:.0} s of work in all) from {}",
            walls.len(),
            dir.display()
        );
        for p in &written {
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(())
}

/// Times `runs` whole runs of `train` (at least one), fastest first; refuses runs of one seed
/// that end on different final returns (bit for bit), as a benchmark of a learner that is not
/// deterministic would compare unlike work.
fn time_runs<R>(
    runs: usize,
    final_return: impl Fn(&R) -> f64,
    mut train: impl FnMut() -> Result<R>,
) -> Result<Vec<(f64, R)>> {
    let mut timed = Vec::new();
    for _ in 0..runs.max(1) {
        let started = Instant::now();
        let run = train()?;
        timed.push((started.elapsed().as_secs_f64(), run));
    }
    let first = final_return(&timed[0].1).to_bits();
    if timed
        .iter()
        .any(|(_, r)| final_return(r).to_bits() != first)
    {
        bail!("the runs of one seed ended differently: training is not deterministic");
    }
    timed.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(timed)
}

/// A whole PPO run timed by phase, `runs` times (the VM this runs on varies from run to run,
/// so the fastest, the median and the slowest are shown). The arithmetic of one minibatch step
/// is counted from the nets' shapes (a multiply-add is 2 FLOP): the forward passes of the
/// policy and the value net, the backward passes (the weight gradients of every layer and the
/// input gradient of every layer but the first), and Adam's dozen operations per parameter.
fn bench_ppo(episodes: usize, task: TargetId, runs: usize) -> Result<()> {
    use learning::env::{ACT_DIM, OBS_DIM};
    use learning::nets::HIDDEN;
    let config = ppo::PpoConfig::default();
    let env = EnvConfig::nominal(twin::true_model::default_true_model(), task);
    let final_return = |run: &ppo::PpoRun| run.test_curve.last().map_or(f64::NAN, |p| p.1);
    let timed = time_runs(runs, final_return, || {
        Ok(ppo::train(
            &config,
            &env,
            episodes,
            0,
            &Interrupt::new(),
            |_, _, _| {},
        )?)
    })?;
    let (total, run) = &timed[0];
    let t = &run.timings;
    let steps = (run.episodes * EPISODE_STEPS) as f64;
    println!(
        "ppo: {} episodes on {task} (seed 0, final test return {:.0}, the same in all {} runs): fastest {total:.2} s, median {:.2} s, slowest {:.2} s",
        run.episodes,
        final_return(run),
        timed.len(),
        timed[timed.len() / 2].0,
        timed[timed.len() - 1].0,
    );
    println!(
        "  fastest run: rollouts {:.2} s ({:.0} env steps/s with the policy), learning {:.2} s, tests {:.2} s",
        t.collect_s,
        steps / t.collect_s,
        t.learn_s,
        t.test_s
    );
    let (b, i, h, a) = (
        config.minibatch as f64,
        OBS_DIM as f64,
        HIDDEN as f64,
        ACT_DIM as f64,
    );
    // (inputs, outputs) of the policy's two layers, then the value net's.
    let layers = [(i, h), (h, a), (i, h), (h, 1.0)];
    let forward: f64 = layers.iter().map(|(n, m)| 2.0 * b * n * m).sum();
    // Weight gradients of all four layers, input gradients of the two second layers.
    let backward = forward + 2.0 * b * h * (a + 1.0);
    let params: f64 = layers.iter().map(|(n, m)| n * m + m).sum::<f64>() + a;
    let adam = 12.0 * params;
    let flop = forward + backward + adam;
    let per_minibatch = t.learn_s / t.minibatches.max(1) as f64;
    println!(
        "  {} minibatch steps of {} samples (learning::ppo_pass): {:.0} µs each with their share of the update; arithmetic {:.2} MFLOP each (forward {:.2}, backward {:.2}, Adam {:.2} over {params:.0} parameters)",
        t.minibatches,
        config.minibatch,
        per_minibatch * 1e6,
        flop / 1e6,
        forward / 1e6,
        backward / 1e6,
        adam / 1e6
    );
    match core_clock_ghz() {
        Some(ghz) => {
            // AVX2: two 8-lane multiplies and two 8-lane adds (or two FMAs) per cycle.
            let peak = 32.0 * ghz * 1e9;
            println!(
                "  at this core's AVX2 peak (32 FLOP/cycle × {ghz:.2} GHz = {:.0} GFLOP/s) a step needs {:.0} µs: measured is {:.1}× that, {:.1} GFLOP/s",
                peak / 1e9,
                flop / peak * 1e6,
                per_minibatch / (flop / peak),
                flop / per_minibatch / 1e9
            );
        }
        None => {
            println!("  (no clock rate in /proc/cpuinfo: the distance to the peak is not shown)")
        }
    }
    // The same step through burn's autodiff and optimiser, as the learner took it before
    // `ppo_pass`, on a minibatch of the same shape.
    let burn_step = bench_burn_step(config.minibatch, 200);
    println!(
        "  the same step through burn (autodiff, Adam): {:.0} µs each, {:.1}× the hand-written step's time",
        burn_step * 1e6,
        burn_step / per_minibatch
    );
    println!("  goal: the whole run ≤ 1 s on one core; run under `taskset -c 0` for one core");
    Ok(())
}

/// Seconds per minibatch step of loss (1) through burn: forward, autodiff, clipped Adam.
fn bench_burn_step(minibatch: usize, steps: usize) -> f64 {
    use burn::grad_clipping::GradientClippingConfig;
    use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
    use learning::env::{ACT_DIM, OBS_DIM};
    use learning::ppo_pass::Minibatch;
    let config = ppo::PpoConfig::default();
    let mut nets = ppo::ActorCritic::new(
        0,
        config.initial_log_std,
        &learning::nets::training_device(),
    );
    let mut optimizer: ModuleOptimizer = AdamConfig::new()
        .with_epsilon(1e-5)
        .with_grad_clipping(Some(GradientClippingConfig::Norm(config.max_grad_norm)))
        .init();
    let mut rng = twin::noise::NoiseSource::new(1);
    let mut column = |n: usize, scale: f64| -> Vec<f32> {
        (0..n).map(|_| (scale * rng.gaussian()) as f32).collect()
    };
    let observations = column(minibatch * OBS_DIM, 1.0);
    let actions = column(minibatch * ACT_DIM, 0.4);
    let old_log_probs = column(minibatch, 1.0);
    let advantages = column(minibatch, 1.0);
    let targets = column(minibatch, 2.0);
    let batch = Minibatch {
        observations: &observations,
        actions: &actions,
        old_log_probs: &old_log_probs,
        advantages: &advantages,
        targets: &targets,
    };
    let loss = config.loss_weights();
    let started = Instant::now();
    for _ in 0..steps {
        let grads = ppo::tensor_loss(&nets, &batch, loss).backward();
        let grads = GradientsParams::from_grads(grads, &nets);
        nets = optimizer.step(config.learning_rate, nets, grads);
    }
    started.elapsed().as_secs_f64() / steps as f64
}

/// Whole DDPG runs (seed 0), their gradient steps, and one step hand-written beside burn's.
fn bench_ddpg(episodes: usize, task: TargetId, runs: usize) -> Result<()> {
    use learning::ddpg_pass::{ActorWeights, Batch, CriticWeights, Learner};
    use learning::env::{ACT_DIM, OBS_DIM};
    let config = ddpg::DdpgConfig::default();
    let env = EnvConfig::nominal(twin::true_model::default_true_model(), task);
    let final_return = |run: &ddpg::DdpgRun| run.test_curve.last().map_or(f64::NAN, |p| p.1);
    let timed = time_runs(runs, final_return, || {
        Ok(ddpg::train(
            &config,
            &env,
            episodes,
            0,
            &Interrupt::new(),
            |_, _| {},
        )?)
    })?;
    let gradient_steps = timed[0].1.gradient_steps;
    println!(
        "ddpg: {episodes} episodes on {task} (seed 0, final test return {:.0}, the same in all {} runs): fastest {:.2} s, median {:.2} s, slowest {:.2} s; {gradient_steps} gradient steps of {} samples",
        final_return(&timed[0].1),
        timed.len(),
        timed[0].0,
        timed[timed.len() / 2].0,
        timed[timed.len() - 1].0,
        config.batch,
    );
    // One step on a random minibatch of the run's shape, hand-written and through burn.
    let device = learning::nets::training_device();
    let mut rng = twin::noise::NoiseSource::new(3);
    let actor = ddpg::Actor {
        net: learning::nets::PolicyNet::new(OBS_DIM, ACT_DIM, &mut rng, &device),
    };
    let critic = ddpg::Critic {
        net: learning::nets::ValueNet::new(OBS_DIM + ACT_DIM, &mut rng, &device),
    };
    let mut column = |n: usize, scale: f64| -> Vec<f32> {
        (0..n).map(|_| (scale * rng.gaussian()) as f32).collect()
    };
    let n = config.batch;
    let (s, a, r, s2) = (
        column(n * OBS_DIM, 1.0),
        column(n * ACT_DIM, 0.5),
        column(n, 1.0),
        column(n * OBS_DIM, 1.0),
    );
    let batch = Batch {
        observations: &s,
        actions: &a,
        rewards: &r,
        next_observations: &s2,
    };
    let (gamma, lr) = (config.gamma as f32, config.learning_rate);
    let steps = 500;
    let mut learner = Learner::new(ActorWeights::of(&actor), CriticWeights::of(&critic));
    let started = Instant::now();
    for _ in 0..steps {
        std::hint::black_box(learner.step(&batch, gamma, lr));
    }
    let hand = started.elapsed().as_secs_f64() / steps as f64;
    let mut tensors = ddpg::TensorStep::new(actor, critic);
    let started = Instant::now();
    for _ in 0..steps / 5 {
        std::hint::black_box(tensors.step(&batch, gamma, lr));
    }
    let burn_step = started.elapsed().as_secs_f64() / (steps / 5) as f64;
    println!(
        "  one gradient step (targets, critic and actor with their Adam steps): {:.0} µs hand-written (learning::ddpg_pass), {:.0} µs through burn, {:.1}×; {:.2} s of the fastest run at the hand-written rate",
        hand * 1e6,
        burn_step * 1e6,
        burn_step / hand,
        gradient_steps as f64 * hand
    );
    Ok(())
}

/// The first core's clock from /proc/cpuinfo, where the OS gives one.
fn core_clock_ghz() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    text.lines()
        .find(|l| l.starts_with("cpu MHz"))
        .and_then(|l| l.split(':').nth(1))
        .and_then(|v| v.trim().parse::<f64>().ok())
        .map(|mhz| mhz / 1000.0)
}

fn run_bench(args: BenchArgs) -> Result<()> {
    let BenchArgs {
        steps,
        bundle,
        ppo,
        ddpg,
        episodes,
        task,
        runs,
    } = args;
    if let Some(dir) = bundle {
        bench_scoring(&dir)?;
    }
    if ppo {
        bench_ppo(episodes, task, runs)?;
    }
    if ddpg {
        bench_ddpg(episodes, task, runs)?;
    }
    let env_cfg = EnvConfig {
        model: twin::true_model::default_true_model(),
        target: TargetId::new(3).expect("T3"),
        perturbation: Perturbation::TRAINING,
    };
    let mut env = ReachEnv::new(env_cfg, 1);
    let started = Instant::now();
    let mut n = 0;
    while n < steps {
        env.reset();
        for t in 0..EPISODE_STEPS {
            let a = [0.5, -0.5, 0.2, (t as f64 * 0.3).sin()];
            std::hint::black_box(env.step(&a));
        }
        n += EPISODE_STEPS;
    }
    let s = started.elapsed().as_secs_f64();
    println!(
        "{n} environment steps (50 ms each, with observation and reward) in {s:.3} s: {:.0} steps/s",
        n as f64 / s
    );
    Ok(())
}
