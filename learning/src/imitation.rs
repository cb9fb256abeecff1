//! The imitation pipeline (paper §III-E, §III-F, §IV-C) from nothing to a model bundle:
//!
//! 1. PPO per task (best of a few seeds by test return): reaches, but its roll is arbitrary.
//! 2. Demonstrations per task: both synthetic experts' five demos, plus PPO trajectories
//!    corrected with those demos' roll ([`crate::correction`]).
//! 3. Behaviour cloning per task on the same demonstrations (the paper's comparison).
//! 4. GAIL: one generator per task, started from the task's cloned policy, against one
//!    discriminator on all tasks' demonstrations ([`crate::gail::train_gail`]).
//! 5. Evaluation: 5 trajectories per kind per task, none of them seen in training: expert demos
//!    with indices after the training ones, PPO (uncorrected), PPO corrected with those held-out
//!    experts' roll, GAIL and BC. Run 0 is the nominal dynamics, runs 1–4 the training
//!    perturbation with their own seeds.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use twin::actuator::ActuatorModel;
use twin::board::TargetId;
use twin::joints::JointVector;

use crate::bc::{BcConfig, clone_policy};
use crate::correction::correct;
use crate::env::{
    ACT_DIM, EnvConfig, Episode, Pair, Perturbation, ReachEnv, evaluate, run_episode,
    velocity_to_action,
};
use crate::experts::{DEMOS_PER_EXPERT, ExpertStyle, demonstrate};
use crate::gail::{Discriminator, GailConfig, GailPoint, train_gail, transitions};
use crate::ppo::{self, PpoAgent, PpoConfig};
use crate::{Interrupt, TrainError};

/// Evaluation trajectories per kind per task (Fig. 8 averages 5).
pub const EVALUATION_RUNS: usize = 5;

/// What D_w is trained on, in one sentence an instructor can read (the station's review page
/// and Fig. 8's table show it). It describes [`run`]'s data: change the two together.
pub const D_W_TRAINED_ON: &str = "D_w (0 to 1) is a network trained to grade reaches on all 12 \
    tasks: 1 for synthetic experts of two styles (the wrist held still, turned either way or in \
    their own pattern) and for PPO's reaches with an expert's wrist put in; less for the same \
    expert reaches made later, slower, overshooting, landing off and correcting, or shaking, in \
    proportion to how much; 0 for PPO's uncorrected reaches and a hand left still. It grades \
    motion against synthetic experts, not an instructor's rating of a person.";

/// The trajectory kinds Fig. 8 scores, in its order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Kind {
    Expert,
    PpoCorrected,
    PpoUncorrected,
    Gail,
    Bc,
}

impl Kind {
    pub const ALL: [Kind; 5] = [
        Kind::Expert,
        Kind::PpoCorrected,
        Kind::PpoUncorrected,
        Kind::Gail,
        Kind::Bc,
    ];

    /// The key used in JSON and tables.
    pub fn key(self) -> &'static str {
        match self {
            Kind::Expert => "expert",
            Kind::PpoCorrected => "ppo_corrected",
            Kind::PpoUncorrected => "ppo_uncorrected",
            Kind::Gail => "gail",
            Kind::Bc => "bc",
        }
    }

    /// The label in plots: the experts are synthetic and say so.
    pub fn label(self) -> &'static str {
        match self {
            Kind::Expert => "synthetic experts",
            Kind::PpoCorrected => "PPO corrected",
            Kind::PpoUncorrected => "PPO uncorrected",
            Kind::Gail => "GAIL",
            Kind::Bc => "BC",
        }
    }
}

/// An episode as stored in a bundle: joints at steps 0..=40, actions and task rewards at 0..40.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StoredEpisode {
    pub positions: Vec<JointVector>,
    pub actions: Vec<[f64; ACT_DIM]>,
    pub rewards: Vec<f64>,
}

impl StoredEpisode {
    pub fn from_episode(e: &Episode) -> Self {
        StoredEpisode {
            positions: e.positions.clone(),
            actions: e.actions.clone(),
            rewards: e.rewards.clone(),
        }
    }

    pub fn to_episode(&self, target: TargetId) -> Episode {
        Episode {
            target,
            positions: self.positions.clone(),
            actions: self.actions.clone(),
            rewards: self.rewards.clone(),
            final_distance: f64::NAN,
        }
    }

    pub fn episode_return(&self) -> f64 {
        self.rewards.iter().sum()
    }
}

/// Where an evaluation (or demonstration) rollout runs: the nominal dynamics, or the training
/// perturbation drawn from a seed.
#[derive(Clone, Copy, Debug)]
pub enum Condition {
    Nominal,
    Perturbed(u64),
}

/// Evaluation run `k`'s condition (0 nominal, then perturbed).
pub fn evaluation_condition(k: usize) -> Condition {
    if k == 0 {
        Condition::Nominal
    } else {
        Condition::Perturbed(0xE7A1_0000 + k as u64)
    }
}

/// Training demonstration `i`'s condition for the PPO trajectory it corrects.
fn demonstration_condition(i: usize) -> Condition {
    if i == 0 {
        Condition::Nominal
    } else {
        Condition::Perturbed(0xDE30_0000 + i as u64)
    }
}

/// One episode of `agent`'s mean action under `condition`.
pub fn rollout(env: &EnvConfig, agent: &PpoAgent, condition: Condition) -> Episode {
    match condition {
        Condition::Nominal => evaluate(env, |o, _| agent.mean_action(o)),
        Condition::Perturbed(seed) => {
            let mut e = ReachEnv::new(
                EnvConfig {
                    perturbation: Perturbation::TRAINING,
                    ..env.clone()
                },
                seed,
            );
            run_episode(&mut e, |o, _| agent.mean_action(o))
        }
    }
}

/// A PPO episode with the expert's roll: PPO's pitch, yaw and insertion (positions and
/// actions) bit-for-bit, the expert's roll positions and the actions that move it.
pub fn corrected(ppo: &Episode, expert: &Episode) -> Result<Episode, TrainError> {
    let fixed = correct(&ppo.to_trajectory(), &expert.to_trajectory())
        .map_err(|e| TrainError::Input(format!("correction on {}: {e}", ppo.target)))?;
    let mut out = ppo.clone();
    out.positions = fixed.positions;
    for (a, u) in out.actions.iter_mut().zip(&fixed.commands) {
        a[3] = velocity_to_action(u)[3];
    }
    Ok(out)
}

/// The evaluation expert for run `k`: demos after the training ones, alternating styles.
pub fn held_out_expert(env: &EnvConfig, k: usize) -> Episode {
    let style = ExpertStyle::ALL[k % 2];
    demonstrate(env, style, DEMOS_PER_EXPERT + k / 2).episode
}

/// The RMS distance (degrees) of an episode's roll to the closest of the reference episodes'
/// roll: how far its handle motion is from any expert's pattern.
pub fn roll_error_deg(episode: &Episode, references: &[Episode]) -> f64 {
    references
        .iter()
        .map(|r| {
            let n = episode.positions.len().min(r.positions.len());
            let ss: f64 = (0..n)
                .map(|i| (episode.positions[i][3] - r.positions[i][3]).powi(2))
                .sum();
            (ss / n.max(1) as f64).sqrt().to_degrees()
        })
        .fold(f64::INFINITY, f64::min)
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImitationConfig {
    /// PPO episodes per seed for the actor that starts each generator.
    pub ppo_episodes: usize,
    /// PPO seeds per task; the best test return is kept.
    pub ppo_seeds: usize,
    pub ppo: PpoConfig,
    pub gail: GailConfig,
    pub bc_epochs: usize,
    pub bc_minibatch: usize,
    pub bc_learning_rate: f64,
    /// What the generators start from (both are the PPO actor network).
    pub generator_start: GeneratorStart,
    /// The live score's discriminator, trained after GAIL ([`crate::skill`]).
    pub skill: crate::skill::SkillConfig,
}

/// Trick: GAIL's generator starts from behaviour cloning of the demonstrations (the usual warm
/// start), so the discriminator's first rewards are about details, not about a policy that is
/// nothing like the demonstrations; `ppo` starts it from the task's PPO actor instead.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
#[serde(rename_all = "snake_case")]
pub enum GeneratorStart {
    Bc,
    Ppo,
}

impl Default for ImitationConfig {
    fn default() -> Self {
        let bc = BcConfig::default();
        ImitationConfig {
            ppo_episodes: 3000,
            ppo_seeds: 2,
            ppo: PpoConfig::default(),
            gail: GailConfig::default(),
            bc_epochs: bc.epochs,
            bc_minibatch: bc.minibatch,
            bc_learning_rate: bc.learning_rate,
            generator_start: GeneratorStart::Bc,
            skill: crate::skill::SkillConfig::default(),
        }
    }
}

impl ImitationConfig {
    pub fn bc(&self) -> BcConfig {
        BcConfig {
            epochs: self.bc_epochs,
            minibatch: self.bc_minibatch,
            learning_rate: self.bc_learning_rate,
        }
    }
}

/// Per-task results (what Fig. 7's table and the roll check read).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TaskOutcome {
    pub task: String,
    pub ppo_seed: u64,
    /// GAIL test points: episodes, task return, D score of that moment.
    pub gail_curve: Vec<GailPoint>,
    /// Task return of each evaluation run, per kind key.
    pub returns: BTreeMap<String, Vec<f64>>,
    /// Roll error (degrees) to the closest held-out expert, per evaluation run, for the
    /// policies (ppo_uncorrected, gail, bc).
    pub roll_error_deg: BTreeMap<String, Vec<f64>>,
}

/// Everything the pipeline produced; [`crate::bundle`] saves it.
pub struct Imitation {
    pub tasks: Vec<TargetId>,
    pub discriminator: Discriminator,
    pub generators: Vec<PpoAgent>,
    pub bc_policies: Vec<PpoAgent>,
    /// Training demonstrations per task (experts, then corrected PPO).
    pub demonstrations: BTreeMap<String, Vec<StoredEpisode>>,
    /// Evaluation trajectories per task per kind key.
    pub evaluation: BTreeMap<String, BTreeMap<String, Vec<StoredEpisode>>>,
    pub outcomes: Vec<TaskOutcome>,
    pub discriminator_loss: Vec<f64>,
    /// GAIL rounds run (fewer than configured when interrupted).
    pub rounds: usize,
    pub completed: bool,
    pub wall_seconds: f64,
    /// Wall time of each stage (ppo, demonstrations, bc, gail, evaluation).
    pub stage_seconds: BTreeMap<String, f64>,
}

/// Maps `f` over `items` on `threads` workers, keeping order.
fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let out: std::sync::Mutex<Vec<Option<R>>> =
        std::sync::Mutex::new((0..items.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    if i >= items.len() {
                        break;
                    }
                    let r = f(&items[i]);
                    out.lock().unwrap()[i] = Some(r);
                }
            });
        }
    });
    out.into_inner()
        .unwrap()
        .into_iter()
        .map(|r| r.expect("every item ran"))
        .collect()
}

/// One PPO run of stage 1: the task (its index among the pipeline's tasks) and the run's seed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PpoJob {
    pub task: usize,
    pub seed: u64,
}

/// Stage 1's runs in the order the pipeline starts them: every task's `ppo_seeds` seeds,
/// `seed · 100 + s`.
pub fn ppo_jobs(config: &ImitationConfig, tasks: usize, seed: u64) -> Vec<PpoJob> {
    (0..tasks)
        .flat_map(|task| {
            (0..config.ppo_seeds as u64).map(move |s| PpoJob {
                task,
                seed: seed * 100 + s,
            })
        })
        .collect()
}

/// A finished stage-1 run: the agent and the test return that ranks it.
pub struct PpoRun {
    pub job: PpoJob,
    pub agent: PpoAgent,
    /// The last test return (−∞ when the run made no test).
    pub score: f64,
}

/// The environments of the pipeline's tasks (nominal dynamics of `model`).
pub fn environments(model: &ActuatorModel, tasks: &[TargetId]) -> Vec<EnvConfig> {
    tasks
        .iter()
        .map(|&t| EnvConfig::nominal(model.clone(), t))
        .collect()
}

fn check(config: &ImitationConfig, tasks: &[TargetId]) -> Result<(), TrainError> {
    if tasks.is_empty() || config.ppo_seeds == 0 || config.ppo_episodes == 0 {
        return Err(TrainError::Input(
            "imitation needs at least one task, one PPO seed and one PPO episode".into(),
        ));
    }
    Ok(())
}

/// Stage 1 for `jobs` (all of them, or one unit's share) on `threads` workers, in `jobs`'
/// order. `progress(done, total)` after each run. An interrupt is an error: no run is kept.
pub fn run_ppo_jobs(
    config: &ImitationConfig,
    envs: &[EnvConfig],
    jobs: &[PpoJob],
    threads: usize,
    interrupt: &Interrupt,
    progress: impl Fn(usize, usize) + Sync,
) -> Result<Vec<PpoRun>, TrainError> {
    let done = std::sync::atomic::AtomicUsize::new(0);
    let runs = parallel_map(jobs, threads, |&job| {
        let r = ppo::train(
            &config.ppo,
            &envs[job.task],
            config.ppo_episodes,
            job.seed,
            interrupt,
            |_, _, _| {},
        );
        let n = done.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
        progress(n, jobs.len());
        r.map(|run| PpoRun {
            job,
            score: run.test_curve.last().map_or(f64::NEG_INFINITY, |p| p.1),
            agent: run.agent,
        })
    });
    if interrupt.is_set() {
        return Err(TrainError::Input(
            "interrupted while training PPO; no bundle written".into(),
        ));
    }
    runs.into_iter().collect()
}

/// Each task's best run by test return, with its seed; on a tie the earlier run in `runs`
/// (give them in [`ppo_jobs`]' order). Every task must have a run.
pub fn best_per_task(tasks: usize, runs: Vec<PpoRun>) -> Result<Vec<(u64, PpoAgent)>, TrainError> {
    let mut best: Vec<Option<(u64, f64, PpoAgent)>> = vec![None; tasks];
    for run in runs {
        let slot = best.get_mut(run.job.task).ok_or_else(|| {
            TrainError::Input(format!("a PPO run for task {} of {tasks}", run.job.task))
        })?;
        if slot.as_ref().is_none_or(|b| run.score > b.1) {
            *slot = Some((run.job.seed, run.score, run.agent));
        }
    }
    best.into_iter()
        .enumerate()
        .map(|(i, b)| {
            b.map(|(s, _, a)| (s, a))
                .ok_or_else(|| TrainError::Input(format!("no PPO run for task {i}")))
        })
        .collect()
}

/// Stages 2 to 4b, from each task's PPO agent: what the evaluation needs and the bundle keeps.
pub struct Trained {
    /// Each task's PPO agent (stage 1's best) and its seed.
    pub ppo: Vec<(u64, PpoAgent)>,
    /// Training demonstrations per task (experts, then corrected PPO).
    pub demonstrations: BTreeMap<String, Vec<StoredEpisode>>,
    pub bc_policies: Vec<PpoAgent>,
    pub generators: Vec<PpoAgent>,
    /// GAIL's test points per task.
    pub curves: Vec<Vec<GailPoint>>,
    pub discriminator_loss: Vec<f64>,
    /// GAIL rounds run (fewer than configured when interrupted).
    pub rounds: usize,
    /// The live score's discriminator.
    pub scoring: Discriminator,
}

/// Stages 2 (demonstrations), 3 (behaviour cloning), 4 (GAIL) and 4b (the live score's
/// discriminator). `stage_done(name)` after each.
#[allow(clippy::too_many_arguments)]
pub fn train_from_ppo(
    config: &ImitationConfig,
    envs: &[EnvConfig],
    tasks: &[TargetId],
    seed: u64,
    ppo_agents: Vec<(u64, PpoAgent)>,
    threads: usize,
    interrupt: &Interrupt,
    progress: impl Fn(&str, usize, usize) + Sync,
    mut stage_done: impl FnMut(&str),
) -> Result<Trained, TrainError> {
    // ---- 2. Demonstrations: experts + corrected PPO ----
    let demo_sets: Vec<(Vec<Episode>, Vec<Episode>)> =
        parallel_map(&(0..tasks.len()).collect::<Vec<_>>(), threads, |&i| {
            let env = &envs[i];
            let experts: Vec<Episode> = crate::experts::demonstrations(env)
                .into_iter()
                .map(|d| d.episode)
                .collect();
            let mut set = experts.clone();
            let mut uncorrected = Vec::new();
            for (k, expert) in experts.iter().enumerate() {
                let ppo_episode = rollout(env, &ppo_agents[i].1, demonstration_condition(k));
                set.push(corrected(&ppo_episode, expert).expect("episodes share the control grid"));
                uncorrected.push(ppo_episode);
            }
            (set, uncorrected)
        });
    // Also among the negatives: a hand that never moves. Every demonstration starts with a
    // reaction time of standing still, and without this the discriminator rated a trainee
    // idling at home as a perfect demonstration (D_w = 1.00 on the station).
    let idle: Vec<Episode> = envs
        .iter()
        .map(|e| evaluate(e, |_, _| [0.0; ACT_DIM]))
        .collect();
    let reference_negatives: Vec<Pair> = demo_sets
        .iter()
        .flat_map(|(_, u)| transitions(&u.iter().collect::<Vec<_>>()))
        .chain(transitions(&idle.iter().collect::<Vec<_>>()))
        .collect();
    let demo_sets: Vec<Vec<Episode>> = demo_sets.into_iter().map(|(d, _)| d).collect();
    progress("demonstrations", tasks.len(), tasks.len());
    stage_done("demonstrations");
    let demo_pairs: Vec<Pair> = demo_sets
        .iter()
        .flat_map(|set| transitions(&set.iter().collect::<Vec<_>>()))
        .collect();

    // ---- 3. Behaviour cloning ----
    let bc_config = config.bc();
    let bc_policies: Vec<PpoAgent> =
        parallel_map(&(0..tasks.len()).collect::<Vec<_>>(), threads, |&i| {
            let demos: Vec<&Episode> = demo_sets[i].iter().collect();
            clone_policy(&demos, &bc_config, seed.wrapping_add(0xBC + i as u64))
        });
    progress("bc", tasks.len(), tasks.len());
    stage_done("bc");

    // ---- 4. GAIL ----
    let starts: Vec<(EnvConfig, PpoAgent)> = envs
        .iter()
        .cloned()
        .zip((0..tasks.len()).map(|i| match config.generator_start {
            GeneratorStart::Bc => bc_policies[i].clone(),
            GeneratorStart::Ppo => ppo_agents[i].1.clone(),
        }))
        .collect();
    let gail = train_gail(
        &config.gail,
        &starts,
        &demo_pairs,
        &reference_negatives,
        None,
        seed,
        threads,
        interrupt,
        |r, _| progress("gail", r, config.gail.rounds),
    )?;
    stage_done("gail");

    // ---- 4b. The live score's discriminator: skill, not resemblance (crate::skill) ----
    // GAIL's discriminator did its job (the generators' reward); the station scores trainees
    // with one trained on graded expert trials, the demonstrations (label 1) and what GAIL
    // already refused, PPO's uncorrected reaches and the idle hand (label 0).
    let skill_reaches = crate::skill::training_reaches(tasks, &config.skill, seed);
    let scoring = crate::skill::train_skill_discriminator(
        &skill_reaches,
        &demo_pairs,
        &reference_negatives,
        &config.skill,
        seed,
    );
    progress("skill", 1, 1);
    stage_done("skill");
    Ok(Trained {
        ppo: ppo_agents,
        demonstrations: tasks
            .iter()
            .zip(&demo_sets)
            .map(|(t, set)| {
                (
                    t.to_string(),
                    set.iter().map(StoredEpisode::from_episode).collect(),
                )
            })
            .collect(),
        bc_policies,
        generators: gail.generators,
        curves: gail.curves,
        discriminator_loss: gail.discriminator_loss,
        rounds: gail.rounds,
        scoring,
    })
}

/// Stage 5 for one task: [`EVALUATION_RUNS`] trajectories of each kind, by kind key.
pub fn evaluate_task(
    env: &EnvConfig,
    ppo: &PpoAgent,
    generator: &PpoAgent,
    bc: &PpoAgent,
) -> BTreeMap<String, Vec<StoredEpisode>> {
    let mut by_kind: BTreeMap<String, Vec<StoredEpisode>> = BTreeMap::new();
    let mut keep = |kind: Kind, e: &Episode| {
        by_kind
            .entry(kind.key().to_string())
            .or_default()
            .push(StoredEpisode::from_episode(e));
    };
    for k in 0..EVALUATION_RUNS {
        let condition = evaluation_condition(k);
        let expert = held_out_expert(env, k);
        let ppo_episode = rollout(env, ppo, condition);
        let fixed = corrected(&ppo_episode, &expert).expect("same control grid");
        keep(Kind::Expert, &expert);
        keep(Kind::PpoCorrected, &fixed);
        keep(Kind::PpoUncorrected, &ppo_episode);
        keep(Kind::Gail, &rollout(env, generator, condition));
        keep(Kind::Bc, &rollout(env, bc, condition));
    }
    by_kind
}

/// Stage 5 for every task of `trained`, on `threads` workers, in task order.
pub fn evaluate_tasks(
    envs: &[EnvConfig],
    trained: &Trained,
    task_indices: &[usize],
    threads: usize,
) -> Vec<BTreeMap<String, Vec<StoredEpisode>>> {
    parallel_map(task_indices, threads, |&i| {
        evaluate_task(
            &envs[i],
            &trained.ppo[i].1,
            &trained.generators[i],
            &trained.bc_policies[i],
        )
    })
}

/// The pipeline's result from its stages' outputs: `evaluation[i]` is task `i`'s
/// [`evaluate_task`]. `completed` when GAIL ran every configured round.
pub fn assemble(
    tasks: &[TargetId],
    trained: Trained,
    evaluation: Vec<BTreeMap<String, Vec<StoredEpisode>>>,
    completed: bool,
    wall_seconds: f64,
    stage_seconds: BTreeMap<String, f64>,
) -> Result<Imitation, TrainError> {
    let mut stored_evaluation = BTreeMap::new();
    let mut outcomes = Vec::new();
    for ((i, task), by_kind) in tasks.iter().enumerate().zip(evaluation) {
        let task = task.to_string();
        for kind in Kind::ALL {
            if by_kind.get(kind.key()).is_none_or(|v| v.is_empty()) {
                return Err(TrainError::Input(format!(
                    "{task}: no `{}` evaluation trajectories",
                    kind.key()
                )));
            }
        }
        let episodes_of = |kind: Kind| -> Vec<Episode> {
            by_kind[kind.key()]
                .iter()
                .map(|e| e.to_episode(tasks[i]))
                .collect()
        };
        let experts = episodes_of(Kind::Expert);
        let returns = by_kind
            .iter()
            .map(|(k, v)| {
                (
                    k.clone(),
                    v.iter().map(StoredEpisode::episode_return).collect(),
                )
            })
            .collect();
        let roll = [Kind::PpoUncorrected, Kind::Gail, Kind::Bc]
            .into_iter()
            .map(|kind| {
                let errors = episodes_of(kind)
                    .iter()
                    .map(|e| roll_error_deg(e, &experts))
                    .collect();
                (kind.key().to_string(), errors)
            })
            .collect();
        outcomes.push(TaskOutcome {
            task: task.clone(),
            ppo_seed: trained.ppo[i].0,
            gail_curve: trained.curves[i].clone(),
            returns,
            roll_error_deg: roll,
        });
        stored_evaluation.insert(task, by_kind);
    }
    if outcomes.len() != tasks.len() {
        return Err(TrainError::Input(format!(
            "evaluation of {} tasks for {} tasks",
            outcomes.len(),
            tasks.len()
        )));
    }
    Ok(Imitation {
        tasks: tasks.to_vec(),
        discriminator: trained.scoring,
        generators: trained.generators,
        bc_policies: trained.bc_policies,
        demonstrations: trained.demonstrations,
        evaluation: stored_evaluation,
        outcomes,
        discriminator_loss: trained.discriminator_loss,
        rounds: trained.rounds,
        completed,
        wall_seconds,
        stage_seconds,
    })
}

/// Runs the whole pipeline on one machine. `progress(stage, done, total)` reports each step.
pub fn run(
    config: &ImitationConfig,
    model: &ActuatorModel,
    tasks: &[TargetId],
    seed: u64,
    threads: usize,
    interrupt: &Interrupt,
    progress: impl Fn(&str, usize, usize) + Sync,
) -> Result<Imitation, TrainError> {
    check(config, tasks)?;
    let started = std::time::Instant::now();
    let mut stage_seconds = BTreeMap::new();
    let mut stage_started = std::time::Instant::now();
    let mut stage_done = |name: &str| {
        stage_seconds.insert(name.to_string(), stage_started.elapsed().as_secs_f64());
        stage_started = std::time::Instant::now();
    };
    let envs = environments(model, tasks);

    // ---- 1. PPO per task, best of `ppo_seeds` ----
    let jobs = ppo_jobs(config, tasks.len(), seed);
    let runs = run_ppo_jobs(config, &envs, &jobs, threads, interrupt, |n, total| {
        progress("ppo", n, total)
    })?;
    stage_done("ppo");
    let ppo_agents = best_per_task(tasks.len(), runs)?;

    // ---- 2–4b. Demonstrations, behaviour cloning, GAIL, the live score ----
    let trained = train_from_ppo(
        config,
        &envs,
        tasks,
        seed,
        ppo_agents,
        threads,
        interrupt,
        &progress,
        &mut stage_done,
    )?;

    // ---- 5. Evaluation ----
    let all: Vec<usize> = (0..tasks.len()).collect();
    let evaluation = evaluate_tasks(&envs, &trained, &all, threads);
    progress("evaluation", tasks.len(), tasks.len());
    stage_done("evaluation");
    let completed = trained.rounds == config.gail.rounds;
    assemble(
        tasks,
        trained,
        evaluation,
        completed,
        started.elapsed().as_secs_f64(),
        stage_seconds,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(t: usize) -> EnvConfig {
        EnvConfig::nominal(
            twin::true_model::default_true_model(),
            TargetId::new(t).unwrap(),
        )
    }

    #[test]
    fn a_corrected_episode_keeps_ppo_bit_for_bit_and_moves_like_the_expert_roll() {
        let env = env(4);
        let ppo = evaluate(&env, |_, t| [0.5, -0.4, 0.2, (t as f64 * 0.7).cos()]);
        let expert = held_out_expert(&env, 1);
        let fixed = corrected(&ppo, &expert).unwrap();
        for t in 0..ppo.actions.len() {
            for j in 0..3 {
                assert_eq!(fixed.actions[t][j].to_bits(), ppo.actions[t][j].to_bits());
                assert_eq!(
                    fixed.positions[t][j].to_bits(),
                    ppo.positions[t][j].to_bits()
                );
            }
            assert_eq!(fixed.positions[t][3], expert.positions[t][3]);
            // The roll action is the one that moves the roll from sample t to t + 1.
            let u =
                (expert.positions[t + 1][3] - expert.positions[t][3]) / twin::board::CONTROL_PERIOD;
            assert!(
                (fixed.actions[t][3] - velocity_to_action(&[0.0, 0.0, 0.0, u])[3]).abs() < 1e-12
            );
        }
        assert_eq!(fixed.rewards, ppo.rewards, "the reward cannot see the roll");
        assert!(roll_error_deg(&fixed, &[expert.clone()]) < 1e-9);
        assert!(roll_error_deg(&ppo, &[expert]) > 5.0);
    }

    #[test]
    fn evaluation_experts_are_not_training_demonstrations() {
        let env = env(2);
        let training: Vec<Episode> = crate::experts::demonstrations(&env)
            .into_iter()
            .map(|d| d.episode)
            .collect();
        for k in 0..EVALUATION_RUNS {
            let e = held_out_expert(&env, k);
            assert!(
                training.iter().all(|d| d.positions != e.positions),
                "run {k}"
            );
        }
    }
}
