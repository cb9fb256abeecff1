//! The model bundle the station loads: one directory with everything the imitation pipeline
//! produced and a manifest that pins it down.
//!
//! ```text
//! BUNDLE/manifest.json            format, date, versions, tasks, training-data hash, config,
//!                                 and the size and FNV-1a hash of every other file
//! BUNDLE/discriminator/           checkpoint (weights.bpk + agent.json with its normaliser)
//! BUNDLE/generators/T0 … T11/     GAIL generators, PPO-policy checkpoints (`train eval` reads them)
//! BUNDLE/bc/T0 … T11/             the behaviour-cloning policies (Fig. 7's comparison)
//! BUNDLE/demonstrations.json      the training demonstrations (experts + corrected PPO)
//! BUNDLE/evaluation.json          5 held-out trajectories per kind per task (Fig. 8)
//! BUNDLE/results.json             Fig. 7's curves, returns and roll errors
//! ```
//!
//! A bundle is written into a sibling temporary directory and renamed into place, so an
//! interrupted save never leaves a half bundle under the name. Loading checks every file the
//! manifest lists (present, same size, same hash) before reading any weights, and names the
//! file that is missing or does not match.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use twin::board::TargetId;
use twin::error::{FileError, read_text, write_atomically};

use crate::checkpoint::{self, CheckpointMeta, fnv1a};
use crate::gail::Discriminator;
use crate::imitation::{Imitation, ImitationConfig, Kind, StoredEpisode, TaskOutcome};
use crate::nets::{DiscriminatorNet, training_device};
use crate::ppo::PpoAgent;
use crate::{Curve, TrainError};

pub const FORMAT: &str = "lapsim-bundle/1";
pub const MANIFEST: &str = "manifest.json";
const DISCRIMINATOR_DIR: &str = "discriminator";
const DEMONSTRATIONS: &str = "demonstrations.json";
const EVALUATION: &str = "evaluation.json";
const RESULTS: &str = "results.json";

/// Size and hash of one file of the bundle.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FileEntry {
    pub bytes: u64,
    pub fnv1a: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub format: String,
    /// When the bundle was written (UTC).
    pub created: String,
    /// `learning` crate version, burn version, checkpoint format.
    pub versions: BTreeMap<String, String>,
    pub tasks: Vec<String>,
    /// FNV-1a of `demonstrations.json`: what the discriminator and BC were trained on.
    pub training_data_hash: String,
    /// The actuator model file the twin ran (`None`: the simulated rig's true model).
    pub model_file: Option<String>,
    pub seed: u64,
    pub config: ImitationConfig,
    pub gail_rounds: usize,
    /// False when GAIL was interrupted before its last round.
    pub completed: bool,
    /// The command that produced it.
    pub command: String,
    /// How long the pipeline took, and each stage. Kept here with the date, so that every
    /// other file of a seeded run is the same bytes each time.
    #[serde(default)]
    pub wall_seconds: f64,
    #[serde(default)]
    pub stage_seconds: BTreeMap<String, f64>,
    /// Every other file, relative to the bundle, with its size and hash.
    pub files: BTreeMap<String, FileEntry>,
}

/// Fig. 7's data and the summary numbers, as saved in `results.json`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct BundleResults {
    pub outcomes: Vec<TaskOutcome>,
    pub discriminator_loss: Vec<f64>,
}

/// A loaded bundle.
pub struct Bundle {
    pub dir: PathBuf,
    pub manifest: Manifest,
    pub discriminator: Discriminator,
    pub generators: BTreeMap<TargetId, PpoAgent>,
    pub evaluation: BTreeMap<String, BTreeMap<String, Vec<StoredEpisode>>>,
    pub results: BundleResults,
}

fn io(path: &Path, e: std::io::Error) -> TrainError {
    FileError::new(path, format!("cannot write: {e}")).into()
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), TrainError> {
    let text = serde_json::to_string(value).expect("bundle data serialises");
    write_atomically(path, text.as_bytes()).map_err(|e| io(path, e))
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, TrainError> {
    let text = read_text(path)?;
    serde_json::from_str(&text).map_err(|e| {
        FileError::new(
            path,
            format!("line {}, column {}: {e}", e.line(), e.column()),
        )
        .into()
    })
}

fn discriminator_meta(d: &Discriminator) -> CheckpointMeta {
    let mut meta = checkpoint::meta(
        "gail-discriminator",
        "all",
        0,
        0,
        serde_json::json!({"hidden": [256, 128], "activation": "leaky_relu", "slope": crate::nets::LEAKY_SLOPE}),
    );
    meta.normalizer = d.normalizer.clone();
    meta
}

fn policy_meta(algorithm: &str, task: &str, curve: Curve) -> CheckpointMeta {
    let mut meta = checkpoint::meta(algorithm, task, 0, 0, serde_json::Value::Null);
    meta.test_curve = curve;
    meta
}

/// Files under `dir`, relative, sorted.
fn list_files(dir: &Path) -> Result<Vec<String>, TrainError> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<String>) -> std::io::Result<()> {
        for entry in std::fs::read_dir(dir)? {
            let path = entry?.path();
            if path.is_dir() {
                walk(root, &path, out)?;
            } else {
                let rel = path.strip_prefix(root).expect("under root");
                out.push(rel.to_string_lossy().replace('\\', "/"));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out).map_err(|e| io(dir, e))?;
    out.sort();
    Ok(out)
}

fn entry_of(path: &Path) -> Result<FileEntry, TrainError> {
    let bytes =
        std::fs::read(path).map_err(|e| FileError::new(path, format!("cannot read: {e}")))?;
    Ok(FileEntry {
        bytes: bytes.len() as u64,
        fnv1a: fnv1a(&bytes),
    })
}

/// What the manifest records besides the files.
pub struct Provenance {
    pub model_file: Option<String>,
    pub seed: u64,
    pub config: ImitationConfig,
    pub command: String,
}

/// Writes `imitation` as a bundle at `dir` (replacing a bundle already there only once the new
/// one is complete).
pub fn save(
    dir: &Path,
    imitation: &Imitation,
    provenance: Provenance,
) -> Result<Manifest, TrainError> {
    write_directory(dir, |staging| write_into(staging, imitation, provenance))
}

/// Writes a directory whole or not at all: `fill` writes into a sibling staging directory,
/// which is then renamed to `dir`; a directory already at `dir` is replaced only after `fill`
/// succeeded, and a failed `fill` leaves no staging directory behind.
pub fn write_directory<T>(
    dir: &Path,
    fill: impl FnOnce(&Path) -> Result<T, TrainError>,
) -> Result<T, TrainError> {
    let parent = dir
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(|e| io(parent, e))?;
    let name = dir
        .file_name()
        .ok_or_else(|| TrainError::Input(format!("{}: not a directory name", dir.display())))?
        .to_string_lossy()
        .into_owned();
    let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging).map_err(|e| io(&staging, e))?;
    }
    std::fs::create_dir_all(&staging).map_err(|e| io(&staging, e))?;
    let result = fill(&staging).and_then(|value| {
        let old = parent.join(format!(".{name}.old-{}", std::process::id()));
        if dir.exists() {
            std::fs::rename(dir, &old).map_err(|e| io(dir, e))?;
        }
        std::fs::rename(&staging, dir).map_err(|e| io(dir, e))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
        }
        Ok(value)
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&staging);
    }
    result
}

/// Saves a discriminator as a checkpoint directory ([`load_discriminator`] reads it).
pub fn save_discriminator(dir: &Path, discriminator: &Discriminator) -> Result<(), TrainError> {
    checkpoint::save(dir, &discriminator.net, discriminator_meta(discriminator))
}

fn write_into(dir: &Path, im: &Imitation, provenance: Provenance) -> Result<Manifest, TrainError> {
    save_discriminator(&dir.join(DISCRIMINATOR_DIR), &im.discriminator)?;
    for (i, task) in im.tasks.iter().enumerate() {
        let t = task.to_string();
        let curve: Curve = im.outcomes[i]
            .gail_curve
            .iter()
            .map(|p| (p.episodes, p.task_return))
            .collect();
        checkpoint::save_ppo(
            &dir.join("generators").join(&t),
            &im.generators[i],
            policy_meta("gail", &t, curve),
        )?;
        checkpoint::save_ppo(
            &dir.join("bc").join(&t),
            &im.bc_policies[i],
            policy_meta("bc", &t, Vec::new()),
        )?;
    }
    write_json(&dir.join(DEMONSTRATIONS), &im.demonstrations)?;
    write_json(&dir.join(EVALUATION), &im.evaluation)?;
    write_json(
        &dir.join(RESULTS),
        &BundleResults {
            outcomes: im.outcomes.clone(),
            discriminator_loss: im.discriminator_loss.clone(),
        },
    )?;
    let mut files = BTreeMap::new();
    for rel in list_files(dir)? {
        files.insert(rel.clone(), entry_of(&dir.join(&rel))?);
    }
    let versions = BTreeMap::from([
        (
            "learning".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        ),
        ("burn".to_string(), "0.22".to_string()),
        ("checkpoint".to_string(), checkpoint::FORMAT.to_string()),
    ]);
    let manifest = Manifest {
        format: FORMAT.into(),
        created: twin::clock::now_rfc3339_utc(),
        versions,
        tasks: im.tasks.iter().map(|t| t.to_string()).collect(),
        training_data_hash: files[DEMONSTRATIONS].fnv1a.clone(),
        model_file: provenance.model_file,
        seed: provenance.seed,
        config: provenance.config,
        gail_rounds: im.rounds,
        completed: im.completed,
        command: provenance.command,
        wall_seconds: im.wall_seconds,
        stage_seconds: im.stage_seconds.clone(),
        files,
    };
    let text = serde_json::to_string_pretty(&manifest).expect("manifest serialises");
    let mp = dir.join(MANIFEST);
    write_atomically(&mp, text.as_bytes()).map_err(|e| io(&mp, e))?;
    Ok(manifest)
}

/// Reads and checks the manifest and every file it lists.
pub fn verify(dir: &Path) -> Result<Manifest, TrainError> {
    if !dir.is_dir() {
        return Err(FileError::new(dir, "no such bundle directory").into());
    }
    let mp = dir.join(MANIFEST);
    let manifest: Manifest = read_json(&mp)?;
    if manifest.format != FORMAT {
        return Err(FileError::new(
            &mp,
            format!("format `{}`, expected `{FORMAT}`", manifest.format),
        )
        .into());
    }
    for (rel, expected) in &manifest.files {
        let path = dir.join(rel);
        if !path.is_file() {
            return Err(FileError::new(&path, "listed in the manifest but missing").into());
        }
        let found = entry_of(&path)?;
        if &found != expected {
            return Err(FileError::new(
                &path,
                format!(
                    "does not match the manifest ({} bytes, hash {}; the manifest says {} bytes, hash {})",
                    found.bytes, found.fnv1a, expected.bytes, expected.fnv1a
                ),
            )
            .into());
        }
    }
    for required in [DEMONSTRATIONS, EVALUATION, RESULTS] {
        if !manifest.files.contains_key(required) {
            return Err(FileError::new(&mp, format!("the manifest lists no `{required}`")).into());
        }
    }
    Ok(manifest)
}

/// Loads the discriminator saved in a bundle's (or any) discriminator checkpoint directory.
pub fn load_discriminator(dir: &Path) -> Result<Discriminator, TrainError> {
    let (meta, bytes) = checkpoint::read(dir)?;
    if meta.algorithm != "gail-discriminator" {
        return Err(FileError::new(
            &checkpoint::meta_path(dir),
            format!("a `{}` checkpoint, not a discriminator", meta.algorithm),
        )
        .into());
    }
    let mut rng = twin::noise::NoiseSource::new(0);
    let mut net = DiscriminatorNet::new(
        crate::env::OBS_DIM + crate::env::ACT_DIM,
        &mut rng,
        &training_device(),
    );
    checkpoint::load_module_bytes(&mut net, bytes, &checkpoint::weights_path(dir))?;
    Ok(Discriminator {
        net,
        normalizer: meta.normalizer,
    })
}

/// Loads a bundle: manifest and file checks first, then the networks and the evaluation data.
pub fn load(dir: &Path) -> Result<Bundle, TrainError> {
    let manifest = verify(dir)?;
    let discriminator = load_discriminator(&dir.join(DISCRIMINATOR_DIR))?;
    let mut generators = BTreeMap::new();
    for t in &manifest.tasks {
        let task: TargetId = t
            .parse()
            .map_err(|m: String| FileError::new(&dir.join(MANIFEST), format!("tasks: {m}")))?;
        let gdir = dir.join("generators").join(t);
        let (agent, meta) = checkpoint::load_ppo(&gdir)?;
        if meta.task != *t {
            return Err(FileError::new(
                &checkpoint::meta_path(&gdir),
                format!("a generator for {}, listed as {t}", meta.task),
            )
            .into());
        }
        generators.insert(task, agent);
    }
    let evaluation: BTreeMap<String, BTreeMap<String, Vec<StoredEpisode>>> =
        read_json(&dir.join(EVALUATION))?;
    for t in &manifest.tasks {
        let kinds = evaluation.get(t).ok_or_else(|| {
            FileError::new(&dir.join(EVALUATION), format!("no trajectories for {t}"))
        })?;
        for k in Kind::ALL {
            if kinds.get(k.key()).is_none_or(|v| v.is_empty()) {
                return Err(FileError::new(
                    &dir.join(EVALUATION),
                    format!("{t}: no `{}` trajectories", k.key()),
                )
                .into());
            }
        }
    }
    let results = read_json(&dir.join(RESULTS))?;
    Ok(Bundle {
        dir: dir.to_path_buf(),
        manifest,
        discriminator,
        generators,
        evaluation,
        results,
    })
}

/// The training demonstrations of a bundle (read on demand: `train bc` needs them, the
/// station does not).
pub fn load_demonstrations(
    bundle: &Bundle,
) -> Result<BTreeMap<String, Vec<StoredEpisode>>, TrainError> {
    read_json(&bundle.dir.join(DEMONSTRATIONS))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imitation::run;

    /// A small but complete bundle (two tasks, a few rounds).
    pub(crate) fn tiny(dir: &Path) -> Imitation {
        let mut config = ImitationConfig {
            ppo_episodes: 32,
            ppo_seeds: 1,
            bc_epochs: 3,
            ..ImitationConfig::default()
        };
        config.gail.rounds = 2;
        config.gail.test_every = 1;
        let tasks = [TargetId::new(0).unwrap(), TargetId::new(9).unwrap()];
        let model = twin::true_model::default_true_model();
        let im = run(
            &config,
            &model,
            &tasks,
            4,
            2,
            &crate::Interrupt::new(),
            |_, _, _| {},
        )
        .unwrap();
        save(
            dir,
            &im,
            Provenance {
                model_file: None,
                seed: 4,
                config,
                command: "test".into(),
            },
        )
        .unwrap();
        im
    }

    /// Every file but the manifest (its date and timings), as bytes, by path.
    fn files_but_the_manifest(dir: &Path) -> BTreeMap<String, Vec<u8>> {
        list_files(dir)
            .unwrap()
            .into_iter()
            .filter(|rel| rel != MANIFEST)
            .map(|rel| (rel.clone(), std::fs::read(dir.join(&rel)).unwrap()))
            .collect()
    }

    #[test]
    fn a_seeded_pipeline_writes_the_same_bytes_twice() {
        let tmp = tempfile::tempdir().unwrap();
        let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
        tiny(&a);
        tiny(&b);
        let (files_a, files_b) = (files_but_the_manifest(&a), files_but_the_manifest(&b));
        assert!(
            files_a.keys().any(|k| k.ends_with("weights.bpk")),
            "{:?}",
            files_a.keys()
        );
        assert_eq!(
            files_a.keys().collect::<Vec<_>>(),
            files_b.keys().collect::<Vec<_>>()
        );
        for (rel, bytes) in &files_a {
            assert!(
                bytes == &files_b[rel],
                "{rel} differs between two runs of one seed"
            );
        }
        let (ma, mb) = (load(&a).unwrap().manifest, load(&b).unwrap().manifest);
        assert_eq!(ma.files, mb.files);
        assert!(ma.wall_seconds > 0.0 && ma.stage_seconds.contains_key("gail"));
    }

    #[test]
    fn a_bundle_round_trips_and_refuses_missing_or_altered_files() {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("bundle");
        let im = tiny(&dir);
        let b = load(&dir).unwrap();
        assert_eq!(b.manifest.tasks, ["T0", "T9"]);
        assert!(b.manifest.completed);
        assert_eq!(
            b.manifest.files[DEMONSTRATIONS].fnv1a,
            b.manifest.training_data_hash
        );
        assert!(b.manifest.created.ends_with('Z'));
        // The same networks: identical scores and actions.
        let pairs = crate::gail::transitions(&[
            &b.evaluation["T9"]["expert"][0].to_episode(TargetId::new(9).unwrap())
        ]);
        assert_eq!(
            b.discriminator.scores(&pairs),
            im.discriminator.scores(&pairs)
        );
        let o = pairs[3].0;
        assert_eq!(
            b.generators[&TargetId::new(9).unwrap()].mean_action(&o),
            im.generators[1].mean_action(&o)
        );
        assert_eq!(b.evaluation, im.evaluation);
        assert_eq!(b.results.outcomes, im.outcomes);
        // Nothing is left beside it.
        let siblings: Vec<_> = std::fs::read_dir(tmp.path()).unwrap().collect();
        assert_eq!(siblings.len(), 1);

        // An altered file is named.
        let victim = dir.join("generators/T0/weights.bpk");
        let mut bytes = std::fs::read(&victim).unwrap();
        bytes[100] ^= 0xFF;
        std::fs::write(&victim, &bytes).unwrap();
        let e = load(&dir).err().unwrap().to_string();
        assert!(
            e.contains("generators/T0/weights.bpk") && e.contains("does not match"),
            "{e}"
        );
        // A missing one too.
        std::fs::remove_file(dir.join(EVALUATION)).unwrap();
        let e = load(&dir).err().unwrap().to_string();
        assert!(
            e.contains("evaluation.json") && e.contains("missing"),
            "{e}"
        );
        // A broken manifest gives its line and column.
        std::fs::write(dir.join(MANIFEST), "{\n  \"format\": 3,\n}").unwrap();
        let e = load(&dir).err().unwrap().to_string();
        assert!(e.contains("manifest.json") && e.contains("line 2"), "{e}");
    }
}
