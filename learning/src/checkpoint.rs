//! Checkpoints: a directory with the weights (`weights.bpk`, burn-store's burnpack format) and
//! `agent.json` (what the weights mean: algorithm, task, seed, episodes, hyper-parameters, the
//! observation statistics, the curves so far, and the length and FNV-1a hash of the weights).
//!
//! Both files are written atomically, weights first, so an interrupted save leaves the previous
//! checkpoint readable; a weights file that does not match its `agent.json` (a mix of two saves,
//! a truncated copy) is refused on load.

use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::store::{BurnpackStore, ModuleSnapshot};
use burn::tensor::{Bool, Bytes, Int, Tensor};
use serde::{Deserialize, Serialize};
use twin::error::{FileError, read_text, write_atomically};

use crate::env::{ACT_DIM, OBS_DIM};
use crate::nets::training_device;
use crate::normalizer::RunningNormalizer;
use crate::ppo::{ActorCritic, PpoAgent};
use crate::{Curve, TrainError};

pub const FORMAT: &str = "lapsim-checkpoint/1";
pub const WEIGHTS_FILE: &str = "weights.bpk";
pub const META_FILE: &str = "agent.json";

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CheckpointMeta {
    pub format: String,
    pub algorithm: String,
    pub task: String,
    pub seed: u64,
    pub episodes: usize,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub normalizer: RunningNormalizer,
    pub weights_bytes: usize,
    /// FNV-1a 64 of the weights file, hex.
    pub weights_hash: String,
    pub config: serde_json::Value,
    /// The model file the twin ran, if one was given.
    pub model_file: Option<String>,
    pub train_curve: Curve,
    pub test_curve: Curve,
    pub version: String,
}

/// FNV-1a, 64 bit: enough to tell two saves apart; not a security measure.
pub fn fnv1a(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    format!("{h:016x}")
}

/// Gives the parameters the ids 0, 1, 2, … in the order the module visits them, or fresh
/// random ones.
///
/// Why: burn draws a random id for every parameter when a net is built, and burnpack stores
/// it, so the same weights would give other bytes (and another `weights_hash`) on every run.
/// A file holds the numbered ids, so a seeded run writes the same bytes; a loaded module gets
/// fresh random ids again, so that two modules loaded from two files never share one (an
/// optimizer keys its state by id).
struct RenumberParameters {
    next: Option<u64>,
}

impl RenumberParameters {
    fn id(&mut self) -> ParamId {
        match &mut self.next {
            Some(n) => {
                *n += 1;
                ParamId::from(*n - 1)
            }
            None => ParamId::new(),
        }
    }
}

impl ModuleMapper for RenumberParameters {
    fn map_float<const D: usize>(&mut self, mut param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        param.id = self.id();
        param
    }
    fn map_int<const D: usize>(
        &mut self,
        mut param: Param<Tensor<D, Int>>,
    ) -> Param<Tensor<D, Int>> {
        param.id = self.id();
        param
    }
    fn map_bool<const D: usize>(
        &mut self,
        mut param: Param<Tensor<D, Bool>>,
    ) -> Param<Tensor<D, Bool>> {
        param.id = self.id();
        param
    }
}

/// The module's weights as burnpack bytes: the same weights give the same bytes (the
/// parameters' ids are numbered, [`RenumberParameters`]).
pub fn module_bytes<M: Module + ModuleSnapshot>(module: &M) -> Result<Vec<u8>, TrainError> {
    let numbered = module
        .clone()
        .map(&mut RenumberParameters { next: Some(0) });
    let mut store = BurnpackStore::from_bytes(None);
    numbered
        .save_into(&mut store)
        .map_err(|e| TrainError::Checkpoint(format!("cannot serialise the weights: {e}")))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| TrainError::Checkpoint(format!("cannot serialise the weights: {e}")))?;
    Ok(bytes.to_vec())
}

/// Loads burnpack bytes into `module`, requiring every tensor to be present and used.
pub fn load_module_bytes<M: Module + ModuleSnapshot>(
    module: &mut M,
    bytes: Vec<u8>,
    path: &Path,
) -> Result<(), TrainError> {
    let mut store = BurnpackStore::from_bytes(Some(Bytes::from_bytes_vec(bytes)));
    let result = module
        .load_from(&mut store)
        .map_err(|e| FileError::new(path, format!("not a weights file for this network: {e}")))?;
    if !result.errors.is_empty() || !result.missing.is_empty() || !result.unused.is_empty() {
        let missing: Vec<&str> = result.missing.iter().map(|(p, _)| p.as_str()).collect();
        return Err(FileError::new(
            path,
            format!(
                "weights do not fit this network (missing {missing:?}, unexpected {:?}, errors {:?})",
                result.unused,
                result.errors.iter().map(|e| e.to_string()).collect::<Vec<_>>()
            ),
        )
        .into());
    }
    // The file's numbered ids would be the same in every module loaded (see
    // `RenumberParameters`).
    *module = module.clone().map(&mut RenumberParameters { next: None });
    Ok(())
}

pub fn weights_path(dir: &Path) -> PathBuf {
    dir.join(WEIGHTS_FILE)
}

pub fn meta_path(dir: &Path) -> PathBuf {
    dir.join(META_FILE)
}

fn io(path: &Path, e: std::io::Error) -> TrainError {
    FileError::new(path, format!("cannot write: {e}")).into()
}

/// Writes a module and its metadata into `dir` (created if needed). `meta.weights_bytes` and
/// `meta.weights_hash` are filled in here.
pub fn save<M: Module + ModuleSnapshot>(
    dir: &Path,
    module: &M,
    mut meta: CheckpointMeta,
) -> Result<(), TrainError> {
    std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
    let bytes = module_bytes(module)?;
    meta.weights_bytes = bytes.len();
    meta.weights_hash = fnv1a(&bytes);
    let wp = weights_path(dir);
    write_atomically(&wp, &bytes).map_err(|e| io(&wp, e))?;
    let mp = meta_path(dir);
    let json = serde_json::to_string_pretty(&meta).expect("metadata serialises");
    write_atomically(&mp, json.as_bytes()).map_err(|e| io(&mp, e))?;
    Ok(())
}

/// Reads and checks `agent.json` and the weights bytes it describes.
pub fn read(dir: &Path) -> Result<(CheckpointMeta, Vec<u8>), TrainError> {
    let mp = meta_path(dir);
    if !dir.is_dir() {
        return Err(FileError::new(dir, "no such checkpoint directory").into());
    }
    let text = read_text(&mp)?;
    let meta: CheckpointMeta = serde_json::from_str(&text).map_err(|e| FileError {
        path: mp.clone(),
        line: Some(e.line()),
        column: Some(e.column()),
        field: None,
        message: format!("not a checkpoint description: {e}"),
    })?;
    if meta.format != FORMAT {
        return Err(FileError::new(
            &mp,
            format!("format `{}`, expected `{FORMAT}`", meta.format),
        )
        .into());
    }
    if meta.obs_dim != OBS_DIM || meta.act_dim != ACT_DIM {
        return Err(FileError::new(
            &mp,
            format!(
                "made for {} observations and {} actions; this build uses {OBS_DIM} and {ACT_DIM}",
                meta.obs_dim, meta.act_dim
            ),
        )
        .into());
    }
    meta.normalizer
        .validate(OBS_DIM)
        .map_err(|m| FileError::new(&mp, m).field("normalizer"))?;
    let wp = weights_path(dir);
    let bytes = std::fs::read(&wp).map_err(|e| FileError::new(&wp, format!("cannot read: {e}")))?;
    if bytes.len() != meta.weights_bytes || fnv1a(&bytes) != meta.weights_hash {
        return Err(FileError::new(
            &wp,
            format!(
                "{} bytes with hash {}, but {META_FILE} describes {} bytes with hash {}: \
                 the weights are truncated or from another save",
                bytes.len(),
                fnv1a(&bytes),
                meta.weights_bytes,
                meta.weights_hash
            ),
        )
        .into());
    }
    Ok((meta, bytes))
}

/// Saves a PPO agent.
pub fn save_ppo(dir: &Path, agent: &PpoAgent, meta: CheckpointMeta) -> Result<(), TrainError> {
    save(
        dir,
        &agent.nets,
        CheckpointMeta {
            normalizer: agent.normalizer.clone(),
            ..meta
        },
    )
}

/// Loads a PPO agent saved by [`save_ppo`].
pub fn load_ppo(dir: &Path) -> Result<(PpoAgent, CheckpointMeta), TrainError> {
    let (meta, bytes) = read(dir)?;
    // PPO, GAIL generators and cloned policies are all the PPO actor-critic.
    if !["ppo", "gail", "bc"].contains(&meta.algorithm.as_str()) {
        return Err(FileError::new(
            &meta_path(dir),
            format!("a `{}` checkpoint, not a PPO policy", meta.algorithm),
        )
        .into());
    }
    let agent = ppo_from_bytes(bytes, meta.normalizer.clone(), &weights_path(dir))?;
    Ok((agent, meta))
}

/// A PPO agent from [`module_bytes`] of its nets and its observation statistics; `path` is
/// where the bytes came from, for the error.
pub fn ppo_from_bytes(
    bytes: Vec<u8>,
    normalizer: RunningNormalizer,
    path: &Path,
) -> Result<PpoAgent, TrainError> {
    normalizer
        .validate(OBS_DIM)
        .map_err(|m| FileError::new(path, m).field("normalizer"))?;
    let mut nets = ActorCritic::new(0, crate::nets::INITIAL_LOG_STD, &training_device());
    load_module_bytes(&mut nets, bytes, path)?;
    Ok(PpoAgent { nets, normalizer })
}

/// Metadata with the fields every save shares filled in.
pub fn meta(
    algorithm: &str,
    task: &str,
    seed: u64,
    episodes: usize,
    config: serde_json::Value,
) -> CheckpointMeta {
    CheckpointMeta {
        format: FORMAT.into(),
        algorithm: algorithm.into(),
        task: task.into(),
        seed,
        episodes,
        obs_dim: OBS_DIM,
        act_dim: ACT_DIM,
        normalizer: RunningNormalizer::new(crate::env::observation_min_std()),
        weights_bytes: 0,
        weights_hash: String::new(),
        config,
        model_file: None,
        train_curve: Vec::new(),
        test_curve: Vec::new(),
        version: env!("CARGO_PKG_VERSION").into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{EnvConfig, evaluate};
    use crate::ppo::{PpoConfig, train};
    use twin::actuator::ActuatorModel;
    use twin::board::TargetId;

    fn task() -> EnvConfig {
        EnvConfig::nominal(ActuatorModel::nominal(), TargetId::new(4).unwrap())
    }

    fn trained() -> PpoAgent {
        let config = task();
        let ppo = PpoConfig {
            envs: 4,
            ..PpoConfig::default()
        };
        train(&ppo, &config, 8, 3, &crate::Interrupt::new(), |_, _, _| {})
            .unwrap()
            .agent
    }

    fn parameter_ids<M: Module>(module: &M) -> Vec<ParamId> {
        struct Ids(Vec<ParamId>);
        impl burn::module::ModuleVisitor for Ids {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                self.0.push(param.id);
            }
        }
        let mut ids = Ids(Vec::new());
        module.visit(&mut ids);
        ids.0
    }

    #[test]
    fn the_same_weights_give_the_same_bytes_and_loaded_modules_fresh_ids() {
        let device = training_device();
        let a = ActorCritic::new(5, crate::nets::INITIAL_LOG_STD, &device);
        let b = ActorCritic::new(5, crate::nets::INITIAL_LOG_STD, &device);
        // Burn drew other ids for the same weights...
        assert_ne!(parameter_ids(&a), parameter_ids(&b));
        // ...which the files do not hold.
        let bytes = module_bytes(&a).unwrap();
        assert_eq!(bytes, module_bytes(&b).unwrap());
        assert_ne!(
            bytes,
            module_bytes(&ActorCritic::new(6, crate::nets::INITIAL_LOG_STD, &device)).unwrap()
        );
        // Two modules loaded from those bytes hold the same weights under ids of their own.
        let path = Path::new("weights.bpk");
        let load = || {
            let mut m = ActorCritic::new(0, crate::nets::INITIAL_LOG_STD, &device);
            load_module_bytes(&mut m, bytes.clone(), path).unwrap();
            m
        };
        let (c, d) = (load(), load());
        assert_eq!(module_bytes(&c).unwrap(), bytes);
        let (ids_c, ids_d) = (parameter_ids(&c), parameter_ids(&d));
        assert_eq!(ids_c.len(), ids_d.len());
        assert!(ids_c.iter().all(|id| !ids_d.contains(id)));
        let numbered: Vec<ParamId> = (0..ids_c.len() as u64).map(ParamId::from).collect();
        assert_ne!(ids_c, numbered);
    }

    #[test]
    fn a_saved_policy_acts_identically_after_loading() {
        let agent = trained();
        let dir = tempfile::tempdir().unwrap();
        save_ppo(
            dir.path(),
            &agent,
            meta("ppo", "T4", 3, 8, serde_json::json!({})),
        )
        .unwrap();
        let (loaded, m) = load_ppo(dir.path()).unwrap();
        assert_eq!(m.task, "T4");
        assert_eq!(loaded.normalizer, agent.normalizer);
        let config = task();
        let run = |a: &PpoAgent| evaluate(&config, |o, _| a.mean_action(o)).actions;
        assert_eq!(run(&agent), run(&loaded));
    }

    #[test]
    fn corrupt_or_mismatched_checkpoints_are_refused_with_the_file_named() {
        let agent = trained();
        let dir = tempfile::tempdir().unwrap();
        save_ppo(
            dir.path(),
            &agent,
            meta("ppo", "T4", 3, 8, serde_json::json!({})),
        )
        .unwrap();
        // Truncated weights.
        let wp = weights_path(dir.path());
        let bytes = std::fs::read(&wp).unwrap();
        std::fs::write(&wp, &bytes[..bytes.len() / 2]).unwrap();
        let e = load_ppo(dir.path()).unwrap_err().to_string();
        assert!(e.contains("weights.bpk") && e.contains("truncated"), "{e}");
        // A broken description names its line and column.
        std::fs::write(&wp, &bytes).unwrap();
        let mp = meta_path(dir.path());
        let text = std::fs::read_to_string(&mp).unwrap();
        std::fs::write(&mp, text.replacen("\"seed\": 3", "\"seed\": -3", 1)).unwrap();
        let e = load_ppo(dir.path()).unwrap_err().to_string();
        assert!(e.contains("agent.json") && e.contains("line"), "{e}");
        // Garbage with a matching hash is still refused by the loader.
        std::fs::write(&mp, &text).unwrap();
        let mut m: CheckpointMeta = serde_json::from_str(&text).unwrap();
        let garbage = vec![7u8; 100];
        m.weights_bytes = garbage.len();
        m.weights_hash = fnv1a(&garbage);
        std::fs::write(&wp, &garbage).unwrap();
        std::fs::write(&mp, serde_json::to_string(&m).unwrap()).unwrap();
        let e = load_ppo(dir.path()).unwrap_err().to_string();
        assert!(e.contains("weights.bpk"), "{e}");
    }
}
