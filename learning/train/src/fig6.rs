//! The paper's Fig. 6 protocol on our twin: per task, PPO and DDPG for `seeds` seeds ×
//! `episodes` episodes, 10 RRT runs, both synthetic experts' demonstrations and the
//! trajectory-optimisation reference; then learning-curve plots per task set and a table of
//! final returns next to the paper's.
//!
//! Beside the paper's per-task PPO runs, the shared protocol trains one target-conditioned
//! policy per seed on every task at once, with the same `episodes` of each task
//! ([`ppo::train_shared`]); both are reported side by side, with how many seeds reach each
//! target (final distance ≤ [`REACHED_MM`]).
//!
//! Jobs run on a small pool of threads (one per core); each job is deterministic from its task
//! and seed, so the result does not depend on the number of threads, nor on the machine that
//! ran it: the protocol splits into units (`train fig6 --unit I --units N`, job `j` in unit
//! `j mod N`), each written as one file ([`UnitFile`]), and [`merge`] assembles them into the
//! very results the one-machine run gives, refusing a missing unit or one of another protocol.
//! The outputs hold no timing, so a merged run's files are the one-machine run's byte for
//! byte; wall times go to `fig6_timing.json` alone.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use twin::actuator::ActuatorModel;
use twin::board::{TargetId, TaskSet};
use twin::error::FileError;

use learning::env::EnvConfig;
use learning::{Curve, Interrupt, TrainError, ddpg, experts, optimum, ppo, rrt};

use crate::units::{self, Unit};

/// The paper's final returns (Fig. 6 / §IV-B): experts and RRT, per task set.
pub const PAPER_EXPERT: [(TaskSet, f64); 2] = [(TaskSet::Learn, 5197.0), (TaskSet::Play, 3116.0)];
pub const PAPER_RRT: [(TaskSet, f64); 2] = [(TaskSet::Learn, 8505.0), (TaskSet::Play, 4735.0)];

/// A run reaches its target when its mean-action test ends within this distance, mm.
pub const REACHED_MM: f64 = 3.0;

#[derive(Clone, Debug)]
pub struct ProtocolConfig {
    pub model: ActuatorModel,
    pub tasks: Vec<TargetId>,
    pub seeds: u64,
    pub episodes: usize,
    pub rrt_runs: u64,
    pub threads: usize,
    pub ppo: ppo::PpoConfig,
    /// The shared protocol's settings (`envs` a multiple of the task count); `None` leaves
    /// it out.
    pub ppo_shared: Option<ppo::PpoConfig>,
    pub ddpg: ddpg::DdpgConfig,
    pub optimum: optimum::OptimumConfig,
}

/// One job of the protocol (tasks by name in the unit files).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Job {
    Ppo(#[serde(with = "task_name")] TargetId, u64),
    /// One shared policy on every task, for one seed.
    PpoShared(u64),
    Ddpg(#[serde(with = "task_name")] TargetId, u64),
    Baselines(#[serde(with = "task_name")] TargetId),
}

mod task_name {
    use serde::{Deserialize, Deserializer, Serializer};
    use twin::board::TargetId;

    pub fn serialize<S: Serializer>(t: &TargetId, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&t.to_string())
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<TargetId, D::Error> {
        String::deserialize(d)?
            .parse()
            .map_err(serde::de::Error::custom)
    }
}

/// What a finished job produced: all the results need of it, and nothing of the machine.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum JobOutcome {
    Ppo {
        train: Curve,
        test: Curve,
        final_distance_mm: f64,
    },
    /// Per task of the protocol, in its order: the test curve and the final distance, mm.
    PpoShared {
        per_task: Vec<(Curve, f64)>,
    },
    Ddpg {
        test: Curve,
    },
    Baselines {
        rrt_returns: Vec<f64>,
        expert_returns: Vec<f64>,
        optimum_return: Option<f64>,
    },
}

/// Every job of the protocol, in the order the one-machine run starts them.
pub fn jobs(config: &ProtocolConfig) -> Vec<Job> {
    let mut jobs = Vec::new();
    // The shared runs are the longest jobs: first, so the pool ends evenly (and, dealt out
    // in turn, they spread over the units).
    if config.ppo_shared.is_some() {
        jobs.extend((0..config.seeds).map(Job::PpoShared));
    }
    for &t in &config.tasks {
        jobs.push(Job::Baselines(t));
        for s in 0..config.seeds {
            jobs.push(Job::Ppo(t, s));
            jobs.push(Job::Ddpg(t, s));
        }
    }
    jobs
}

/// The merge's name for fig6's units.
pub const UNITS: units::Kind = units::Kind {
    prefix: "fig6",
    command: "train fig6",
    output: "table",
};

#[derive(Clone, Debug, Default, Serialize)]
pub struct TaskResults {
    /// The seeds of the per-task PPO runs, in order; `ppo_train`, `ppo_test` and
    /// `ppo_final_distance_mm` follow it (jobs finish in any order, the lists do not).
    pub ppo_seeds: Vec<u64>,
    pub ppo_train: Vec<Curve>,
    pub ppo_test: Vec<Curve>,
    /// Per seed, the final mean-action test's tip–target distance, mm.
    pub ppo_final_distance_mm: Vec<f64>,
    /// The seeds of the shared runs, in order, which the next two lists follow.
    pub ppo_shared_seeds: Vec<u64>,
    /// The shared protocol's test curves on this task, one per seed.
    pub ppo_shared_test: Vec<Curve>,
    pub ppo_shared_final_distance_mm: Vec<f64>,
    /// The seeds of the DDPG runs, in order, which `ddpg_test` follows.
    pub ddpg_seeds: Vec<u64>,
    pub ddpg_test: Vec<Curve>,
    pub rrt_returns: Vec<f64>,
    pub expert_returns: Vec<f64>,
    pub optimum_return: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ProtocolResults {
    pub tasks: BTreeMap<String, TaskResults>,
    /// Kept out of the outputs (they are the same wherever and however fast they ran).
    #[serde(skip)]
    pub wall_seconds: f64,
    pub completed: bool,
}

/// Runs the protocol. `progress(done, total, what)` after each job.
pub fn run(
    config: &ProtocolConfig,
    interrupt: &Interrupt,
    progress: impl Fn(usize, usize, &str) + Sync,
) -> Result<ProtocolResults, TrainError> {
    check(config)?;
    let started = std::time::Instant::now();
    let all = jobs(config);
    let (done, completed) = run_jobs(config, &all, interrupt, progress)?;
    Ok(ProtocolResults {
        tasks: assemble(&config.tasks, done).map_err(|job| foreign_outcome(job, "fig6"))?,
        wall_seconds: started.elapsed().as_secs_f64(),
        completed,
    })
}

fn check(config: &ProtocolConfig) -> Result<(), TrainError> {
    if config.episodes == 0 || config.seeds == 0 {
        return Err(TrainError::Input(
            "episodes and seeds must be at least 1".into(),
        ));
    }
    Ok(())
}

/// `jobs` on the configured threads; the outcomes in `jobs`' order, and whether every job
/// ran (not interrupted).
fn run_jobs(
    config: &ProtocolConfig,
    jobs: &[Job],
    interrupt: &Interrupt,
    progress: impl Fn(usize, usize, &str) + Sync,
) -> Result<(Vec<(Job, JobOutcome)>, bool), TrainError> {
    let outcomes: Mutex<Vec<Option<JobOutcome>>> = Mutex::new(vec![None; jobs.len()]);
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let failure: Mutex<Option<TrainError>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..config.threads.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= jobs.len() || interrupt.is_set() {
                        break;
                    }
                    let job = jobs[i];
                    match run_job(config, job, interrupt) {
                        Ok(outcome) => outcomes.lock().unwrap()[i] = Some(outcome),
                        Err(e) => {
                            *failure.lock().unwrap() = Some(e);
                            interrupt.set();
                        }
                    }
                    let n = finished.fetch_add(1, Ordering::SeqCst) + 1;
                    progress(n, jobs.len(), &describe(job));
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap() {
        return Err(e);
    }
    let outcomes = outcomes.into_inner().unwrap();
    let completed = !interrupt.is_set() && outcomes.iter().all(Option::is_some);
    let done = jobs
        .iter()
        .zip(outcomes)
        .filter_map(|(job, o)| o.map(|o| (*job, o)))
        .collect();
    Ok((done, completed))
}

/// The per-task results from the jobs' outcomes, in any order (each run takes its seed's
/// place in the lists). A job paired with another kind's outcome is given back.
fn assemble(
    tasks: &[TargetId],
    done: Vec<(Job, JobOutcome)>,
) -> Result<BTreeMap<String, TaskResults>, Job> {
    let mut all: BTreeMap<TargetId, TaskResults> = BTreeMap::new();
    for (job, outcome) in done {
        match (job, outcome) {
            (
                Job::Ppo(task, seed),
                JobOutcome::Ppo {
                    train,
                    test,
                    final_distance_mm,
                },
            ) => {
                let r = all.entry(task).or_default();
                let at = seat(&mut r.ppo_seeds, seed);
                r.ppo_train.insert(at, train);
                r.ppo_test.insert(at, test);
                r.ppo_final_distance_mm.insert(at, final_distance_mm);
            }
            (Job::PpoShared(seed), JobOutcome::PpoShared { per_task }) => {
                for (&task, (curve, distance)) in tasks.iter().zip(per_task) {
                    let r = all.entry(task).or_default();
                    let at = seat(&mut r.ppo_shared_seeds, seed);
                    r.ppo_shared_test.insert(at, curve);
                    r.ppo_shared_final_distance_mm.insert(at, distance);
                }
            }
            (Job::Ddpg(task, seed), JobOutcome::Ddpg { test }) => {
                let r = all.entry(task).or_default();
                let at = seat(&mut r.ddpg_seeds, seed);
                r.ddpg_test.insert(at, test);
            }
            (
                Job::Baselines(task),
                JobOutcome::Baselines {
                    rrt_returns,
                    expert_returns,
                    optimum_return,
                },
            ) => {
                let r = all.entry(task).or_default();
                r.rrt_returns = rrt_returns;
                r.expert_returns = expert_returns;
                r.optimum_return = optimum_return;
            }
            (job, _) => return Err(job),
        }
    }
    Ok(all.into_iter().map(|(t, r)| (t.to_string(), r)).collect())
}

fn foreign_outcome(job: Job, place: &str) -> TrainError {
    TrainError::Input(format!(
        "{place}: {} holds the outcome of another kind of job",
        describe(job)
    ))
}

/// The protocol's identity: everything its results depend on (not the threads), this
/// program's version and the learners' results revision. Units of different protocols, or of
/// builds whose results differ, never merge.
pub fn fingerprint(config: &ProtocolConfig) -> String {
    let described = format!(
        "fig6 {} r{} {:?} {:?} {} {} {} {:?} {:?} {:?} {:?}",
        env!("CARGO_PKG_VERSION"),
        learning::RESULTS_REVISION,
        config.model,
        config.tasks,
        config.seeds,
        config.episodes,
        config.rrt_runs,
        config.ppo,
        config.ppo_shared,
        config.ddpg,
        config.optimum,
    );
    // Stable across machines and builds, unlike std's hasher.
    learning::checkpoint::fnv1a(described.as_bytes())
}

/// One unit's share of the protocol, as written to the shared directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct UnitFile {
    /// [`fingerprint`] of the protocol.
    pub protocol: String,
    /// The protocol in words (tasks, seeds, episodes), for the merge's messages.
    pub described: String,
    pub unit: usize,
    pub units: usize,
    pub tasks: Vec<String>,
    /// Every job of the protocol, in order (each unit's share is `j mod units`).
    pub jobs: Vec<Job>,
    /// This unit's jobs with what each produced.
    pub done: Vec<(Job, JobOutcome)>,
    pub wall_seconds: f64,
}

/// The protocol in words for the merge's messages, with the build's version and results
/// revision, so that two units of one protocol from builds that disagree read apart.
fn describe_protocol(config: &ProtocolConfig) -> String {
    format!(
        "tasks {}; {} seeds; {} episodes; {} RRT runs; train {}, results revision {}",
        config
            .tasks
            .iter()
            .map(|t| t.to_string())
            .collect::<Vec<_>>()
            .join(","),
        config.seeds,
        config.episodes,
        config.rrt_runs,
        env!("CARGO_PKG_VERSION"),
        learning::RESULTS_REVISION,
    )
}

/// Runs one unit and writes it into `dir` (whole or not at all: an interrupted or failed
/// unit leaves no file, so the merge names it missing). Returns the file written.
pub fn run_unit(
    config: &ProtocolConfig,
    unit: Unit,
    dir: &Path,
    interrupt: &Interrupt,
    progress: impl Fn(usize, usize, &str) + Sync,
) -> Result<PathBuf, TrainError> {
    check(config)?;
    let started = std::time::Instant::now();
    let all = jobs(config);
    let mine = unit.share(&all);
    let (done, completed) = run_jobs(config, &mine, interrupt, progress)?;
    if !completed {
        return Err(TrainError::Input(format!(
            "interrupted: unit {} of {} not written",
            unit.index, unit.count
        )));
    }
    let file = UnitFile {
        protocol: fingerprint(config),
        described: describe_protocol(config),
        unit: unit.index,
        units: unit.count,
        tasks: config.tasks.iter().map(|t| t.to_string()).collect(),
        jobs: all,
        done,
        wall_seconds: started.elapsed().as_secs_f64(),
    };
    units::write(
        dir,
        &unit.file_name(UNITS.prefix),
        &serde_json::to_string(&file).expect("serialises"),
    )
}

impl units::UnitFile for UnitFile {
    type Job = Job;
    fn stamp(&self) -> units::Stamp<Job> {
        units::Stamp {
            protocol: self.protocol.clone(),
            described: self.described.clone(),
            unit: self.unit,
            units: self.units,
            jobs: self.jobs.clone(),
            done: self.done.iter().map(|(j, _)| *j).collect(),
        }
    }
}

/// The unit files of `dir`, checked to make one whole protocol, assembled into its results
/// (and each unit's wall time, in unit order).
pub fn merge(dir: &Path) -> Result<(ProtocolResults, Vec<f64>), TrainError> {
    let present: Vec<UnitFile> = units::check_whole(dir, &UNITS, units::read(dir, &UNITS)?)?;
    let first = &present[0];
    let count = first.units;
    let tasks: Vec<TargetId> = first
        .tasks
        .iter()
        .map(|t| t.parse().map_err(TrainError::Input))
        .collect::<Result<_, _>>()?;
    let walls = present.iter().map(|u| u.wall_seconds).collect();
    let done = present.iter().flat_map(|u| u.done.clone()).collect();
    let tasks = assemble(&tasks, done).map_err(|job| {
        let unit = Unit::of_job(&first.jobs, &job, count);
        foreign_outcome(
            job,
            &format!(
                "{}",
                dir.join(Unit { index: unit, count }.file_name(UNITS.prefix))
                    .display()
            ),
        )
    })?;
    Ok((
        ProtocolResults {
            tasks,
            wall_seconds: 0.0,
            completed: true,
        },
        walls,
    ))
}

fn describe(job: Job) -> String {
    match job {
        Job::Ppo(t, s) => format!("ppo {t} seed {s}"),
        Job::PpoShared(s) => format!("ppo shared seed {s}"),
        Job::Ddpg(t, s) => format!("ddpg {t} seed {s}"),
        Job::Baselines(t) => format!("rrt, experts, optimum {t}"),
    }
}

/// Where `seed` goes among `seeds` (kept in increasing order), which it then joins: the
/// index at which its run's entries are inserted in the lists that follow those seeds.
fn seat(seeds: &mut Vec<u64>, seed: u64) -> usize {
    let at = seeds.partition_point(|&s| s < seed);
    seeds.insert(at, seed);
    at
}

fn run_job(
    config: &ProtocolConfig,
    job: Job,
    interrupt: &Interrupt,
) -> Result<JobOutcome, TrainError> {
    let env_of = |t: TargetId| EnvConfig::nominal(config.model.clone(), t);
    Ok(match job {
        Job::Ppo(task, seed) => {
            let env = env_of(task);
            let run = ppo::train(
                &config.ppo,
                &env,
                config.episodes,
                seed,
                interrupt,
                |_, _, _| {},
            )?;
            JobOutcome::Ppo {
                train: run.train_curve,
                test: run.test_curve,
                final_distance_mm: run.final_test.final_distance * 1e3,
            }
        }
        Job::PpoShared(seed) => {
            let shared = config
                .ppo_shared
                .as_ref()
                .expect("only queued when configured");
            let envs: Vec<EnvConfig> = config.tasks.iter().map(|&t| env_of(t)).collect();
            let run = ppo::train_shared(
                shared,
                &envs,
                config.episodes,
                seed,
                interrupt,
                |_, _, _| {},
            )?;
            JobOutcome::PpoShared {
                per_task: run
                    .test_curves
                    .into_iter()
                    .zip(&run.final_tests)
                    .map(|(curve, test)| (curve, test.final_distance * 1e3))
                    .collect(),
            }
        }
        Job::Ddpg(task, seed) => {
            let env = env_of(task);
            let run = ddpg::train(
                &config.ddpg,
                &env,
                config.episodes,
                seed,
                interrupt,
                |_, _| {},
            )?;
            JobOutcome::Ddpg {
                test: run.test_curve,
            }
        }
        Job::Baselines(task) => {
            let env = env_of(task);
            let mut rrt_returns = Vec::new();
            for seed in 0..config.rrt_runs {
                let (_, e) = rrt::run(&env, &rrt::RrtConfig::default(), seed)
                    .map_err(|e| TrainError::Input(e.to_string()))?;
                rrt_returns.push(e.episode_return());
            }
            let expert_returns: Vec<f64> = experts::demonstrations(&env)
                .iter()
                .map(|d| d.episode.episode_return())
                .collect();
            let best = optimum::optimise(&env, &config.optimum, interrupt, |_, _| {});
            JobOutcome::Baselines {
                rrt_returns,
                expert_returns,
                optimum_return: Some(best.episode.episode_return()),
            }
        }
    })
}

// ---- Statistics, table and plots ----

use twin::stats::mean_std;

/// Mean and std across curves that share their episode grid (runs of one configuration do).
fn curve_band(curves: &[&Curve]) -> Vec<(f64, f64, f64)> {
    let Some(first) = curves.first() else {
        return Vec::new();
    };
    (0..first.len())
        .filter_map(|i| {
            let ys: Vec<f64> = curves
                .iter()
                .filter_map(|c| c.get(i).map(|p| p.1))
                .collect();
            (ys.len() == curves.len()).then(|| {
                let (m, s) = mean_std(&ys);
                (first[i].0 as f64, m, s)
            })
        })
        .collect()
}

/// Final returns of one task set.
#[derive(Clone, Debug, Serialize)]
pub struct SetSummary {
    pub set: String,
    pub tasks: usize,
    pub ppo_final: (f64, f64),
    /// The shared protocol's final test returns (NaN when it was not run).
    pub ppo_shared_final: (f64, f64),
    pub ddpg_final: (f64, f64),
    pub rrt: (f64, f64),
    pub experts: (f64, f64),
    pub optimum: (f64, f64),
    /// Mean over tasks of (PPO mean final return / optimum return).
    pub ppo_over_optimum: f64,
    pub ppo_shared_over_optimum: f64,
    /// The fewest seeds that reached the target on any one task of the set, and the seeds run.
    pub ppo_fewest_reached: (usize, usize),
    pub ppo_shared_fewest_reached: (usize, usize),
    pub paper_experts: f64,
    pub paper_rrt: f64,
}

fn last(c: &Curve) -> Option<f64> {
    c.last().map(|p| p.1)
}

pub fn summarise(results: &ProtocolResults, set: TaskSet) -> SetSummary {
    let tasks: Vec<&TaskResults> = set
        .targets()
        .iter()
        .filter_map(|t| results.tasks.get(&t.to_string()))
        .collect();
    let collect = |f: &dyn Fn(&TaskResults) -> Vec<f64>| -> Vec<f64> {
        tasks.iter().flat_map(|t| f(t)).collect()
    };
    let ratio = |curves: &dyn Fn(&TaskResults) -> &Vec<Curve>| -> f64 {
        let per_task: Vec<f64> = tasks
            .iter()
            .filter_map(|t| {
                let finals: Vec<f64> = curves(t).iter().filter_map(last).collect();
                let (m, _) = mean_std(&finals);
                t.optimum_return.map(|o| m / o)
            })
            .collect();
        mean_std(&per_task).0
    };
    let fewest = |distances: &dyn Fn(&TaskResults) -> &Vec<f64>| -> (usize, usize) {
        let reached = tasks
            .iter()
            .map(|t| reached(distances(t)))
            .min()
            .unwrap_or(0);
        let runs = tasks.iter().map(|t| distances(t).len()).max().unwrap_or(0);
        (reached, runs)
    };
    let pick = |table: &[(TaskSet, f64); 2]| table.iter().find(|(s, _)| *s == set).unwrap().1;
    SetSummary {
        set: set_name(set).into(),
        tasks: tasks.len(),
        ppo_final: mean_std(&collect(&|t| t.ppo_test.iter().filter_map(last).collect())),
        ppo_shared_final: mean_std(&collect(&|t| {
            t.ppo_shared_test.iter().filter_map(last).collect()
        })),
        ddpg_final: mean_std(&collect(&|t| t.ddpg_test.iter().filter_map(last).collect())),
        rrt: mean_std(&collect(&|t| t.rrt_returns.clone())),
        experts: mean_std(&collect(&|t| t.expert_returns.clone())),
        optimum: mean_std(&collect(&|t| t.optimum_return.into_iter().collect())),
        ppo_over_optimum: ratio(&|t| &t.ppo_test),
        ppo_shared_over_optimum: ratio(&|t| &t.ppo_shared_test),
        ppo_fewest_reached: fewest(&|t| &t.ppo_final_distance_mm),
        ppo_shared_fewest_reached: fewest(&|t| &t.ppo_shared_final_distance_mm),
        paper_experts: pick(&PAPER_EXPERT),
        paper_rrt: pick(&PAPER_RRT),
    }
}

/// How many runs ended within [`REACHED_MM`] of the target.
fn reached(final_distances_mm: &[f64]) -> usize {
    final_distances_mm
        .iter()
        .filter(|d| **d <= REACHED_MM)
        .count()
}

pub fn set_name(set: TaskSet) -> &'static str {
    match set {
        TaskSet::Learn => "A_learn",
        TaskSet::Play => "A_play",
    }
}

fn pm((m, s): (f64, f64)) -> String {
    if m.is_nan() {
        "–".into()
    } else {
        format!("{m:.0} ± {s:.0}")
    }
}

/// The Markdown table (per set, then per task).
pub fn markdown(results: &ProtocolResults, summaries: &[SetSummary]) -> String {
    let mut md = String::from(
        "# Fig. 6 protocol on the twin: final test returns\n\n\
         Mean ± sample std over tasks × seeds (PPO, DDPG), tasks × 10 runs (RRT), tasks × 10 \
         synthetic demonstrations (experts), tasks (optimum). Experts are **synthetic**.\n\n\
         PPO: the paper's protocol, one policy per task and seed. PPO shared: one \
         target-conditioned policy per seed trained on every task at once, with the same \
         episodes of each task. / optimum: the mean over the set's tasks of (mean final return / \
         optimum). Reached: the fewest seeds, over the set's tasks, whose final test ends within \
         3 mm of the target.\n\n\
         | set | PPO | PPO shared | DDPG | RRT | experts (synthetic) | optimum | PPO / optimum | shared / optimum | reached: PPO, shared | paper experts | paper RRT |\n\
         |---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let of = |(n, runs): (usize, usize)| format!("{n}/{runs}");
    for s in summaries {
        md += &format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.2} | {:.2} | {}, {} | {:.0} | {:.0} |\n",
            s.set,
            pm(s.ppo_final),
            pm(s.ppo_shared_final),
            pm(s.ddpg_final),
            pm(s.rrt),
            pm(s.experts),
            pm(s.optimum),
            s.ppo_over_optimum,
            s.ppo_shared_over_optimum,
            of(s.ppo_fewest_reached),
            of(s.ppo_shared_fewest_reached),
            s.paper_experts,
            s.paper_rrt
        );
    }
    md += "\n## Per task\n\nDDPG start: the untrained actor's test return (episode 0), which DDPG's final \
           return is to rise above.\n\n\
           | task | PPO | PPO shared | DDPG | DDPG start | RRT | experts | optimum | PPO / optimum | shared / optimum | reached: PPO, shared |\n\
           |---|---|---|---|---|---|---|---|---|---|---|\n";
    for (task, r) in &results.tasks {
        let ppo: Vec<f64> = r.ppo_test.iter().filter_map(last).collect();
        let shared: Vec<f64> = r.ppo_shared_test.iter().filter_map(last).collect();
        let ddpg: Vec<f64> = r.ddpg_test.iter().filter_map(last).collect();
        let ddpg_start: Vec<f64> = r
            .ddpg_test
            .iter()
            .filter_map(|c| c.first().filter(|p| p.0 == 0).map(|p| p.1))
            .collect();
        let o = r.optimum_return.unwrap_or(f64::NAN);
        md += &format!(
            "| {task} | {} | {} | {} | {} | {} | {} | {o:.0} | {:.2} | {:.2} | {}/{}, {}/{} |\n",
            pm(mean_std(&ppo)),
            pm(mean_std(&shared)),
            pm(mean_std(&ddpg)),
            pm(mean_std(&ddpg_start)),
            pm(mean_std(&r.rrt_returns)),
            pm(mean_std(&r.expert_returns)),
            mean_std(&ppo).0 / o,
            mean_std(&shared).0 / o,
            reached(&r.ppo_final_distance_mm),
            r.ppo_final_distance_mm.len(),
            reached(&r.ppo_shared_final_distance_mm),
            r.ppo_shared_final_distance_mm.len(),
        );
    }
    if !results.completed {
        md += "\nInterrupted: partial results.\n";
    }
    md
}

pub fn csv(summaries: &[SetSummary]) -> String {
    let mut out = String::from(
        "set,ppo_mean,ppo_std,ppo_shared_mean,ppo_shared_std,ddpg_mean,ddpg_std,rrt_mean,rrt_std,experts_mean,experts_std,optimum_mean,ppo_over_optimum,ppo_shared_over_optimum,ppo_fewest_reached,ppo_shared_fewest_reached,seeds,paper_experts,paper_rrt\n",
    );
    for s in summaries {
        out += &format!(
            "{},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.4},{:.4},{},{},{},{},{}\n",
            s.set,
            s.ppo_final.0,
            s.ppo_final.1,
            s.ppo_shared_final.0,
            s.ppo_shared_final.1,
            s.ddpg_final.0,
            s.ddpg_final.1,
            s.rrt.0,
            s.rrt.1,
            s.experts.0,
            s.experts.1,
            s.optimum.0,
            s.ppo_over_optimum,
            s.ppo_shared_over_optimum,
            s.ppo_fewest_reached.0,
            s.ppo_shared_fewest_reached.0,
            s.ppo_fewest_reached.1,
            s.paper_experts,
            s.paper_rrt
        );
    }
    out
}

/// One Fig. 6 panel: PPO train and test mean ± std, DDPG test mean, the expert, RRT and
/// optimum levels.
pub fn plot_set(
    path: &Path,
    results: &ProtocolResults,
    set: TaskSet,
    summary: &SetSummary,
) -> Result<(), TrainError> {
    let tasks: Vec<&TaskResults> = set
        .targets()
        .iter()
        .filter_map(|t| results.tasks.get(&t.to_string()))
        .collect();
    let gather = |f: &dyn Fn(&TaskResults) -> &Vec<Curve>| -> Vec<(f64, f64, f64)> {
        let curves: Vec<&Curve> = tasks.iter().flat_map(|t| f(t).iter()).collect();
        curve_band(&curves)
    };
    let train = gather(&|t| &t.ppo_train);
    let test = gather(&|t| &t.ppo_test);
    let shared = gather(&|t| &t.ppo_shared_test);
    let ddpg = gather(&|t| &t.ddpg_test);
    let x_max = train.last().map(|p| p.0).unwrap_or(1.0).max(1.0);
    let levels = [
        (
            "experts (synthetic)",
            summary.experts.0,
            RGBColor(200, 30, 30),
        ),
        ("RRT", summary.rrt.0, RGBColor(130, 50, 170)),
        ("optimum", summary.optimum.0, RGBColor(60, 60, 60)),
    ];
    let ys: Vec<f64> = train
        .iter()
        .chain(&test)
        .chain(&shared)
        .chain(&ddpg)
        .flat_map(|(_, m, s)| [m - s, m + s])
        .chain(levels.iter().map(|l| l.1))
        .filter(|y| y.is_finite())
        .collect();
    let y_min = ys.iter().cloned().fold(0.0, f64::min);
    let y_max = ys.iter().cloned().fold(1.0, f64::max) * 1.05;
    let err = plots::draw_error(path);
    let root = plots::canvas(path, (900, 560))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("PPO on {} (twin; {} tasks)", summary.set, summary.tasks),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..x_max, y_min..y_max)
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc("episode")
        .y_desc("return")
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(&err)?;
    let band = |c: &Vec<(f64, f64, f64)>, colour: RGBColor| {
        let mut pts: Vec<(f64, f64)> = c.iter().map(|p| (p.0, p.1 + p.2)).collect();
        pts.extend(c.iter().rev().map(|p| (p.0, p.1 - p.2)));
        Polygon::new(pts, colour.mix(0.18).filled())
    };
    let blue = RGBColor(40, 90, 200);
    let green = RGBColor(30, 150, 60);
    let yellow = RGBColor(220, 170, 0);
    let teal = RGBColor(0, 140, 150);
    chart
        .draw_series(std::iter::once(band(&train, blue)))
        .map_err(&err)?;
    chart
        .draw_series(std::iter::once(band(&test, green)))
        .map_err(&err)?;
    chart
        .draw_series(std::iter::once(band(&shared, teal)))
        .map_err(&err)?;
    for (name, c, colour) in [
        ("PPO train", &train, blue),
        ("PPO test", &test, green),
        ("PPO shared test", &shared, teal),
        ("DDPG test", &ddpg, yellow),
    ] {
        chart
            .draw_series(LineSeries::new(
                c.iter().map(|p| (p.0, p.1)),
                colour.stroke_width(2),
            ))
            .map_err(&err)?
            .label(name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
    }
    for (name, level, colour) in levels {
        if level.is_finite() {
            chart
                .draw_series(LineSeries::new(
                    [(0.0, level), (x_max, level)],
                    colour.stroke_width(2),
                ))
                .map_err(&err)?
                .label(format!("{name} {level:.0}"))
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2))
                });
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(&err)?;
    root.present().map_err(&err)?;
    Ok(())
}

/// Writes the plots, the tables and the raw results into `dir`.
/// The run's wall times, beside the outputs and apart from them (`fig6_timing.json`).
pub fn write_timing(dir: &Path, timing: &serde_json::Value) -> Result<PathBuf, TrainError> {
    let mut written = Vec::new();
    plots::put(dir, "fig6_timing.json", &timing.to_string(), &mut written)?;
    Ok(written.remove(0))
}

/// The tables, plots and raw results: no timing in them, so the same protocol gives the same
/// bytes on one machine or merged from units.
pub fn write_outputs(dir: &Path, results: &ProtocolResults) -> Result<Vec<PathBuf>, TrainError> {
    std::fs::create_dir_all(dir).map_err(|e| FileError::new(dir, format!("cannot create: {e}")))?;
    let summaries: Vec<SetSummary> = [TaskSet::Learn, TaskSet::Play]
        .into_iter()
        .map(|s| summarise(results, s))
        .filter(|s| s.tasks > 0)
        .collect();
    let mut written = Vec::new();
    plots::put(
        dir,
        "fig6_table.md",
        &markdown(results, &summaries),
        &mut written,
    )?;
    plots::put(dir, "fig6_table.csv", &csv(&summaries), &mut written)?;
    plots::put(
        dir,
        "fig6_results.json",
        &serde_json::to_string(&serde_json::json!({"results": results, "summaries": summaries}))
            .expect("serialises"),
        &mut written,
    )?;
    for (set, s) in [TaskSet::Learn, TaskSet::Play]
        .into_iter()
        .filter_map(|set| {
            summaries
                .iter()
                .find(|s| s.set == set_name(set))
                .map(|s| (set, s))
        })
    {
        let p = dir.join(format!("fig6_{}.png", set_name(set)));
        plot_set(&p, results, set, s)?;
        written.push(p);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn task(
        finals: &[f64],
        distances: &[f64],
        shared: &[f64],
        shared_distances: &[f64],
        optimum: f64,
    ) -> TaskResults {
        let curves = |f: &[f64]| f.iter().map(|r| vec![(0, -2000.0), (1500, *r)]).collect();
        TaskResults {
            ppo_test: curves(finals),
            ppo_final_distance_mm: distances.to_vec(),
            ppo_shared_test: curves(shared),
            ppo_shared_final_distance_mm: shared_distances.to_vec(),
            optimum_return: Some(optimum),
            ..TaskResults::default()
        }
    }

    /// Runs that finish out of order still land in seed order, with their seeds beside them.
    #[test]
    fn results_follow_the_seeds_whatever_order_the_jobs_finish_in() {
        let (mut seeds, mut finals) = (Vec::new(), Vec::new());
        for seed in [3u64, 0, 2, 1] {
            let at = seat(&mut seeds, seed);
            finals.insert(at, seed as f64 * 10.0);
        }
        assert_eq!(seeds, [0, 1, 2, 3]);
        assert_eq!(finals, [0.0, 10.0, 20.0, 30.0]);
    }

    #[test]
    fn the_summary_counts_reaching_seeds_on_the_weakest_task_of_each_protocol() {
        let mut tasks = BTreeMap::new();
        tasks.insert(
            "T8".to_string(),
            task(
                &[1000.0, 3000.0],
                &[2.0, 8.0],
                &[20000.0, 22000.0],
                &[0.2, 0.3],
                24000.0,
            ),
        );
        tasks.insert(
            "T9".to_string(),
            task(
                &[500.0, 700.0],
                &[10.0, 12.0],
                &[18000.0, 20000.0],
                &[0.4, 3.5],
                21000.0,
            ),
        );
        let results = ProtocolResults {
            tasks,
            wall_seconds: 1.0,
            completed: true,
        };
        let s = summarise(&results, TaskSet::Play);
        assert_eq!(s.tasks, 2);
        // T9 has no reaching per-task seed; its shared seed at 3.5 mm misses.
        assert_eq!(s.ppo_fewest_reached, (0, 2));
        assert_eq!(s.ppo_shared_fewest_reached, (1, 2));
        let ratio = (21000.0 / 24000.0 + 19000.0 / 21000.0) / 2.0;
        assert!((s.ppo_shared_over_optimum - ratio).abs() < 1e-12);
        assert!((s.ppo_shared_final.0 - 20000.0).abs() < 1e-9);
        let md = markdown(&results, &[s]);
        assert!(md.contains("0/2, 1/2"), "{md}");
        assert!(md.contains("| T8 |") && md.contains("1/2, 2/2 |"), "{md}");
    }
}
