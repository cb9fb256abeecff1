//! `train gail` in units, for a cluster. The pipeline's two stages of independent runs split
//! as `train fig6` does (job `j` in unit `j mod N`, one file per unit); the stages between them
//! feed each other and run on one machine; `train merge DIR` then writes the bundle and the
//! figures the one-machine `train gail` writes, every file byte for byte but the manifest's
//! date, command and timings.
//!
//! ```text
//! train gail --stage ppo --unit I --units N --dir DIR ARGS          DIR/gail-ppo-unit-I-of-N.json
//! train gail --stage train --dir DIR ARGS                           DIR/gail-trained/
//! train gail --stage evaluation --unit I --units M --dir DIR ARGS   DIR/gail-evaluation-unit-I-of-M.json
//! train merge DIR [--bundle B] [--figures F]                        the bundle, Fig. 7 and Fig. 8
//! ```
//!
//! - `ppo`: stage 1's runs (every task × PPO seed), each unit's trained agents (weights as
//!   burnpack bytes in hex, observation statistics) with their test returns.
//! - `train`: every PPO unit checked and read, each task's best run kept, then the
//!   demonstrations, behaviour cloning, GAIL and the live score's discriminator; written whole
//!   or not at all into `gail-trained/` (checkpoints and `trained.json`). An interrupt writes
//!   nothing (the one-machine run instead saves a bundle marked incomplete).
//! - `evaluation`: stage 5's tasks (task `i` in unit `i mod M`).
//!
//! ARGS, the protocol (tasks, seed, rounds, PPO episodes, config, model), are the same for
//! every stage, and each stage refuses what an earlier one wrote for another protocol or
//! another build (the fingerprint holds the version and the results revision).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use learning::checkpoint::{self, fnv1a};
use learning::imitation::{self, ImitationConfig, PpoJob, PpoRun, StoredEpisode, Trained};
use learning::normalizer::RunningNormalizer;
use learning::ppo::PpoAgent;
use learning::{Interrupt, TrainError, bundle};
use serde::{Deserialize, Serialize};
use twin::actuator::ActuatorModel;
use twin::board::TargetId;
use twin::error::{FileError, read_text, write_atomically};

use crate::units::{self, Unit};

pub const PPO_UNITS: units::Kind = units::Kind {
    prefix: "gail-ppo",
    command: "train gail --stage ppo",
    output: "stage",
};
pub const EVALUATION_UNITS: units::Kind = units::Kind {
    prefix: "gail-evaluation",
    command: "train gail --stage evaluation",
    output: "bundle",
};
/// The train stage's directory in DIR.
pub const TRAINED: &str = "gail-trained";
const TRAINED_FILE: &str = "trained.json";
const DEMONSTRATIONS_FILE: &str = "demonstrations.json";

/// What every stage's results depend on: the protocol.
pub struct Protocol {
    pub config: ImitationConfig,
    pub model: ActuatorModel,
    /// The model file, as the bundle's manifest records it (`None`: the simulated rig's).
    pub model_file: Option<String>,
    pub tasks: Vec<TargetId>,
    pub seed: u64,
}

impl Protocol {
    /// Everything the results depend on (not the threads), the program's version and the
    /// results revision, hashed: stages of different protocols or builds never meet.
    pub fn fingerprint(&self) -> String {
        fnv1a(
            format!(
                "gail {} r{} {:?} {:?} {} {:?}",
                env!("CARGO_PKG_VERSION"),
                learning::RESULTS_REVISION,
                self.model,
                self.tasks,
                self.seed,
                self.config,
            )
            .as_bytes(),
        )
    }

    /// The protocol in words, for messages.
    pub fn described(&self) -> String {
        format!(
            "tasks {}; seed {}; {} PPO seeds × {} episodes; {} GAIL rounds; train {}, results revision {}",
            task_names(&self.tasks).join(","),
            self.seed,
            self.config.ppo_seeds,
            self.config.ppo_episodes,
            self.config.gail.rounds,
            env!("CARGO_PKG_VERSION"),
            learning::RESULTS_REVISION,
        )
    }
}

fn task_names(tasks: &[TargetId]) -> Vec<String> {
    tasks.iter().map(|t| t.to_string()).collect()
}

/// A refusal when `found` (read from `place`) belongs to another protocol than `p`.
fn same_protocol(
    p: &Protocol,
    place: &Path,
    found: &str,
    described: &str,
) -> Result<(), TrainError> {
    if found == p.fingerprint() {
        return Ok(());
    }
    Err(TrainError::Input(format!(
        "{} was written for another protocol ({described}, protocol {found}) than this command's ({}, protocol {}): refusing to use it",
        place.display(),
        p.described(),
        p.fingerprint()
    )))
}

// ---- Agents in files ----

/// A PPO agent in a unit file: its observation statistics and its nets' burnpack bytes, hex.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StoredAgent {
    pub normalizer: RunningNormalizer,
    pub weights: String,
}

impl StoredAgent {
    fn of(agent: &PpoAgent) -> Result<StoredAgent, TrainError> {
        let bytes = checkpoint::module_bytes(&agent.nets)?;
        let mut weights = String::with_capacity(bytes.len() * 2);
        for b in bytes {
            weights.push_str(&format!("{b:02x}"));
        }
        Ok(StoredAgent {
            normalizer: agent.normalizer.clone(),
            weights,
        })
    }

    fn agent(&self, place: &Path) -> Result<PpoAgent, TrainError> {
        let text = self.weights.as_bytes();
        if text.len() % 2 != 0 {
            return Err(FileError::new(place, "weights: an odd number of hex digits").into());
        }
        let bytes = text
            .chunks(2)
            .map(|pair| {
                std::str::from_utf8(pair)
                    .ok()
                    .and_then(|d| u8::from_str_radix(d, 16).ok())
            })
            .collect::<Option<Vec<u8>>>()
            .ok_or_else(|| FileError::new(place, "weights: not hex digits"))?;
        checkpoint::ppo_from_bytes(bytes, self.normalizer.clone(), place)
    }
}

// ---- Stage 1: PPO ----

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PpoDone {
    pub job: PpoJob,
    /// The last test return; `None` when the run made no test (it ranks last).
    pub score: Option<f64>,
    pub agent: StoredAgent,
}

/// One unit of the PPO stage, as written into the shared directory.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PpoUnitFile {
    pub protocol: String,
    pub described: String,
    pub unit: usize,
    pub units: usize,
    /// Every PPO run of the protocol, in order.
    pub jobs: Vec<PpoJob>,
    pub done: Vec<PpoDone>,
    pub wall_seconds: f64,
}

impl units::UnitFile for PpoUnitFile {
    type Job = PpoJob;
    fn stamp(&self) -> units::Stamp<PpoJob> {
        units::Stamp {
            protocol: self.protocol.clone(),
            described: self.described.clone(),
            unit: self.unit,
            units: self.units,
            jobs: self.jobs.clone(),
            done: self.done.iter().map(|d| d.job).collect(),
        }
    }
}

fn check_protocol(p: &Protocol) -> Result<(), TrainError> {
    if p.tasks.is_empty() || p.config.ppo_seeds == 0 || p.config.ppo_episodes == 0 {
        return Err(TrainError::Input(
            "imitation needs at least one task, one PPO seed and one PPO episode".into(),
        ));
    }
    Ok(())
}

/// Runs one unit of the PPO stage and writes it into `dir` (whole, or nothing when
/// interrupted or failed). Returns the file.
pub fn run_ppo_unit(
    p: &Protocol,
    unit: Unit,
    dir: &Path,
    threads: usize,
    interrupt: &Interrupt,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<PathBuf, TrainError> {
    check_protocol(p)?;
    let started = std::time::Instant::now();
    let envs = imitation::environments(&p.model, &p.tasks);
    let jobs = imitation::ppo_jobs(&p.config, p.tasks.len(), p.seed);
    let mine = unit.share(&jobs);
    let runs = imitation::run_ppo_jobs(&p.config, &envs, &mine, threads, interrupt, progress)?;
    let done = runs
        .iter()
        .map(|r| {
            Ok(PpoDone {
                job: r.job,
                score: r.score.is_finite().then_some(r.score),
                agent: StoredAgent::of(&r.agent)?,
            })
        })
        .collect::<Result<_, TrainError>>()?;
    let file = PpoUnitFile {
        protocol: p.fingerprint(),
        described: p.described(),
        unit: unit.index,
        units: unit.count,
        jobs,
        done,
        wall_seconds: started.elapsed().as_secs_f64(),
    };
    units::write(
        dir,
        &unit.file_name(PPO_UNITS.prefix),
        &serde_json::to_string(&file).expect("serialises"),
    )
}

/// Every PPO unit of `dir`, checked to make `p`'s whole stage: the runs in the protocol's job
/// order, and each unit's wall time.
fn read_ppo_units(p: &Protocol, dir: &Path) -> Result<(Vec<PpoRun>, Vec<f64>), TrainError> {
    let read = units::read::<PpoUnitFile>(dir, &PPO_UNITS)?;
    let first_path = read.first().map(|(path, _)| path.clone());
    let present = units::check_whole(dir, &PPO_UNITS, read)?;
    let first = &present[0];
    same_protocol(
        p,
        first_path.as_deref().unwrap_or(dir),
        &first.protocol,
        &first.described,
    )?;
    let count = first.units;
    let mut runs = Vec::new();
    for (u, d) in in_job_order(&present, |u| &u.done) {
        let place = dir.join(
            Unit {
                index: u.unit,
                count,
            }
            .file_name(PPO_UNITS.prefix),
        );
        runs.push(PpoRun {
            job: d.job,
            agent: d.agent.agent(&place)?,
            score: d.score.unwrap_or(f64::NEG_INFINITY),
        });
    }
    let walls = present.iter().map(|u| u.wall_seconds).collect();
    Ok((runs, walls))
}

/// What whole, checked units did (given in unit order, each holding its share `j mod N` in
/// order), in the protocol's job order: job `j` is item `j / N` of unit `j mod N`. With each,
/// its unit.
fn in_job_order<'a, U, D>(
    present: &'a [U],
    done: impl Fn(&'a U) -> &'a [D],
) -> Vec<(&'a U, &'a D)> {
    let count = present.len();
    let total: usize = present.iter().map(|u| done(u).len()).sum();
    (0..total)
        .filter_map(|j| {
            let u = &present[j % count];
            done(u).get(j / count).map(|d| (u, d))
        })
        .collect()
}

// ---- Stages 2–4b: train, on one machine ----

/// `gail-trained/trained.json`: what the train stage produced besides its networks.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainedFile {
    pub protocol: String,
    pub described: String,
    pub tasks: Vec<String>,
    pub seed: u64,
    pub config: ImitationConfig,
    pub model_file: Option<String>,
    /// Each task's PPO seed (its best run).
    pub ppo_seeds: Vec<u64>,
    pub curves: Vec<Vec<learning::gail::GailPoint>>,
    pub discriminator_loss: Vec<f64>,
    pub rounds: usize,
    /// Each PPO unit's wall time, then this stage's stages.
    pub ppo_unit_seconds: Vec<f64>,
    pub stage_seconds: BTreeMap<String, f64>,
}

/// Checks the PPO units, keeps each task's best run and trains from them; writes
/// `dir/gail-trained/` whole or not at all.
pub fn run_train(
    p: &Protocol,
    dir: &Path,
    threads: usize,
    interrupt: &Interrupt,
    progress: impl Fn(&str, usize, usize) + Sync,
) -> Result<PathBuf, TrainError> {
    check_protocol(p)?;
    let (runs, ppo_unit_seconds) = read_ppo_units(p, dir)?;
    let ppo = imitation::best_per_task(p.tasks.len(), runs)?;
    let envs = imitation::environments(&p.model, &p.tasks);
    let mut stage_seconds = BTreeMap::new();
    let mut stage_started = std::time::Instant::now();
    let trained = imitation::train_from_ppo(
        &p.config,
        &envs,
        &p.tasks,
        p.seed,
        ppo,
        threads,
        interrupt,
        progress,
        |name| {
            stage_seconds.insert(name.to_string(), stage_started.elapsed().as_secs_f64());
            stage_started = std::time::Instant::now();
        },
    )?;
    if interrupt.is_set() || trained.rounds != p.config.gail.rounds {
        return Err(TrainError::Input(format!(
            "interrupted after {} GAIL rounds: the train stage wrote nothing",
            trained.rounds
        )));
    }
    let file = TrainedFile {
        protocol: p.fingerprint(),
        described: p.described(),
        tasks: task_names(&p.tasks),
        seed: p.seed,
        config: p.config.clone(),
        model_file: p.model_file.clone(),
        ppo_seeds: trained.ppo.iter().map(|(s, _)| *s).collect(),
        curves: trained.curves.clone(),
        discriminator_loss: trained.discriminator_loss.clone(),
        rounds: trained.rounds,
        ppo_unit_seconds,
        stage_seconds,
    };
    let out = dir.join(TRAINED);
    bundle::write_directory(&out, |staging| {
        for (i, t) in file.tasks.iter().enumerate() {
            let meta =
                |algorithm: &str| checkpoint::meta(algorithm, t, 0, 0, serde_json::Value::Null);
            checkpoint::save_ppo(&staging.join("ppo").join(t), &trained.ppo[i].1, meta("ppo"))?;
            checkpoint::save_ppo(
                &staging.join("generators").join(t),
                &trained.generators[i],
                meta("gail"),
            )?;
            checkpoint::save_ppo(
                &staging.join("bc").join(t),
                &trained.bc_policies[i],
                meta("bc"),
            )?;
        }
        bundle::save_discriminator(&staging.join("discriminator"), &trained.scoring)?;
        write_json(&staging.join(DEMONSTRATIONS_FILE), &trained.demonstrations)?;
        write_json(&staging.join(TRAINED_FILE), &file)
    })?;
    Ok(out)
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), TrainError> {
    let text = serde_json::to_string(value).expect("serialises");
    write_atomically(path, text.as_bytes())
        .map_err(|e| FileError::new(path, format!("cannot write: {e}")).into())
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path, what: &str) -> Result<T, TrainError> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|e| {
        FileError::new(
            path,
            format!("not {what} (line {}, column {}): {e}", e.line(), e.column()),
        )
        .into()
    })
}

/// The train stage's output read back: its file and the stages' results.
fn read_trained(dir: &Path) -> Result<(TrainedFile, Trained), TrainError> {
    let root = dir.join(TRAINED);
    if !root.is_dir() {
        return Err(FileError::new(
            &root,
            "missing: run `train gail --stage train --dir DIR` (after the PPO units) first",
        )
        .into());
    }
    let file: TrainedFile = read_json(&root.join(TRAINED_FILE), "the train stage's record")?;
    let n = file.tasks.len();
    if file.ppo_seeds.len() != n || file.curves.len() != n {
        return Err(FileError::new(
            &root.join(TRAINED_FILE),
            format!(
                "{n} tasks but {} PPO seeds and {} GAIL curves",
                file.ppo_seeds.len(),
                file.curves.len()
            ),
        )
        .into());
    }
    let mut ppo = Vec::new();
    let mut generators = Vec::new();
    let mut bc_policies = Vec::new();
    for (t, seed) in file.tasks.iter().zip(&file.ppo_seeds) {
        ppo.push((*seed, checkpoint::load_ppo(&root.join("ppo").join(t))?.0));
        generators.push(checkpoint::load_ppo(&root.join("generators").join(t))?.0);
        bc_policies.push(checkpoint::load_ppo(&root.join("bc").join(t))?.0);
    }
    let trained = Trained {
        ppo,
        demonstrations: read_json(&root.join(DEMONSTRATIONS_FILE), "demonstrations")?,
        bc_policies,
        generators,
        curves: file.curves.clone(),
        discriminator_loss: file.discriminator_loss.clone(),
        rounds: file.rounds,
        scoring: bundle::load_discriminator(&root.join("discriminator"))?,
    };
    Ok((file, trained))
}

// ---- Stage 5: evaluation ----

/// One unit of the evaluation stage: its tasks' trajectories by kind.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvaluationUnitFile {
    pub protocol: String,
    pub described: String,
    pub unit: usize,
    pub units: usize,
    /// Every task of the protocol, in order (the jobs of this stage).
    pub jobs: Vec<String>,
    pub done: Vec<(String, BTreeMap<String, Vec<StoredEpisode>>)>,
    pub wall_seconds: f64,
}

impl units::UnitFile for EvaluationUnitFile {
    type Job = String;
    fn stamp(&self) -> units::Stamp<String> {
        units::Stamp {
            protocol: self.protocol.clone(),
            described: self.described.clone(),
            unit: self.unit,
            units: self.units,
            jobs: self.jobs.clone(),
            done: self.done.iter().map(|(t, _)| t.clone()).collect(),
        }
    }
}

/// Runs one unit of the evaluation stage from `dir/gail-trained/` and writes it into `dir`.
pub fn run_evaluation_unit(
    p: &Protocol,
    unit: Unit,
    dir: &Path,
    threads: usize,
) -> Result<PathBuf, TrainError> {
    let started = std::time::Instant::now();
    let (file, trained) = read_trained(dir)?;
    same_protocol(
        p,
        &dir.join(TRAINED).join(TRAINED_FILE),
        &file.protocol,
        &file.described,
    )?;
    let envs = imitation::environments(&p.model, &p.tasks);
    let indices = unit.share(&(0..p.tasks.len()).collect::<Vec<_>>());
    let evaluated = imitation::evaluate_tasks(&envs, &trained, &indices, threads);
    let out = EvaluationUnitFile {
        protocol: file.protocol,
        described: file.described,
        unit: unit.index,
        units: unit.count,
        jobs: file.tasks.clone(),
        done: indices
            .iter()
            .map(|&i| file.tasks[i].clone())
            .zip(evaluated)
            .collect(),
        wall_seconds: started.elapsed().as_secs_f64(),
    };
    units::write(
        dir,
        &unit.file_name(EVALUATION_UNITS.prefix),
        &serde_json::to_string(&out).expect("serialises"),
    )
}

// ---- The merge ----

/// Whether `dir` holds `train gail`'s stages (rather than another command's units).
pub fn holds_stages(dir: &Path) -> bool {
    dir.join(TRAINED).is_dir()
        || std::fs::read_dir(dir).is_ok_and(|entries| {
            entries.filter_map(|e| e.ok()).any(|e| {
                e.file_name()
                    .to_str()
                    .is_some_and(|n| n.starts_with("gail-") && n.ends_with(".json"))
            })
        })
}

/// What the merge assembled: the pipeline's result, what the manifest records of it, and
/// the work's wall time per stage (summed over units).
pub struct Merged {
    pub imitation: imitation::Imitation,
    pub provenance_config: ImitationConfig,
    pub seed: u64,
    pub model_file: Option<String>,
    pub units: usize,
}

/// Assembles the train stage and every evaluation unit of `dir` into the pipeline's result.
pub fn merge(dir: &Path) -> Result<Merged, TrainError> {
    let (file, trained) = read_trained(dir)?;
    let tasks: Vec<TargetId> = file
        .tasks
        .iter()
        .map(|t| {
            t.parse().map_err(|m: String| {
                TrainError::from(
                    FileError::new(&dir.join(TRAINED).join(TRAINED_FILE), m).field("tasks"),
                )
            })
        })
        .collect::<Result<_, _>>()?;
    let read = units::read::<EvaluationUnitFile>(dir, &EVALUATION_UNITS)?;
    let first_path = read.first().map(|(path, _)| path.clone());
    let present = units::check_whole(dir, &EVALUATION_UNITS, read)?;
    let first = &present[0];
    if first.protocol != file.protocol || first.jobs != file.tasks {
        return Err(TrainError::Input(format!(
            "{} is an evaluation of another protocol ({}, protocol {}) than {} ({}, protocol {}): refusing to merge them",
            first_path.as_deref().unwrap_or(dir).display(),
            first.described,
            first.protocol,
            dir.join(TRAINED).display(),
            file.described,
            file.protocol
        )));
    }
    let evaluation: Vec<BTreeMap<String, Vec<StoredEpisode>>> = in_job_order(&present, |u| &u.done)
        .into_iter()
        .map(|(_, (_, by_kind))| by_kind.clone())
        .collect();
    let mut stage_seconds = file.stage_seconds.clone();
    stage_seconds.insert("ppo".into(), file.ppo_unit_seconds.iter().sum());
    stage_seconds.insert(
        "evaluation".into(),
        present.iter().map(|u| u.wall_seconds).sum(),
    );
    let wall_seconds = stage_seconds.values().sum();
    let completed = trained.rounds == file.config.gail.rounds;
    let imitation = imitation::assemble(
        &tasks,
        trained,
        evaluation,
        completed,
        wall_seconds,
        stage_seconds,
    )?;
    Ok(Merged {
        imitation,
        provenance_config: file.config,
        seed: file.seed,
        model_file: file.model_file,
        units: file.ppo_unit_seconds.len() + present.len(),
    })
}
