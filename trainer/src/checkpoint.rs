//! Checkpoints: one file holding the run's state (weights, optimiser state, normalisation
//! statistics, step count, sampling RNG, settings), written atomically, checked on load.
//!
//! Layout: `FORAGECK`, format version (u32), three lengths (u64: meta JSON, model record,
//! optimiser record), an FNV-1a 64 checksum of everything after the header, then the three
//! parts. Records are burn's named MessagePack, which reports bad bytes as errors.

use std::io::Write;
use std::path::{Path, PathBuf};

use burn::module::{AutodiffModule, Module, ModuleMapper, ModuleVisitor, Param};
use burn::optim::Optimizer;
use burn::prelude::{Backend, Tensor, TensorData};
use burn::record::{FullPrecisionSettings, NamedMpkBytesRecorder, Recorder};
use burn::tensor::backend::AutodiffBackend;
use rand_pcg::Pcg64Mcg;
use serde::{Deserialize, Serialize};

use crate::model::{ObsNorm, Policy, PolicyConfig};
use crate::ppo::{policy_adam, PolicyAdam, PpoConfig};

const MAGIC: &[u8; 8] = b"FORAGECK";
const FORMAT_VERSION: u32 = 1;
const HEADER: usize = 8 + 4 + 3 * 8 + 8;

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file system failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        source: std::io::Error,
    },
    /// Not a forage checkpoint.
    #[error("{path} is not a forage checkpoint (expected the bytes FORAGECK first)")]
    Foreign {
        /// The file.
        path: PathBuf,
    },
    /// Written by another format version.
    #[error("{path} has checkpoint format {found}, this build reads {FORMAT_VERSION}")]
    Version {
        /// The file.
        path: PathBuf,
        /// Its version.
        found: u32,
    },
    /// Shorter than its header says, or its checksum does not match.
    #[error("{path} is truncated or corrupt ({why})")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What did not match.
        why: String,
    },
    /// Holds another network than the one asked for.
    #[error("{path} holds a {found} model, expected {expected}")]
    Model {
        /// The file.
        path: PathBuf,
        /// Its model.
        found: String,
        /// The one asked for.
        expected: String,
    },
    /// burn could not encode or decode a record.
    #[error("{path}: the {part} record: {reason}")]
    Record {
        /// The file.
        path: PathBuf,
        /// Model or optimiser.
        part: &'static str,
        /// burn's report.
        reason: String,
    },
    /// No checkpoint in a run folder.
    #[error("no checkpoint in {0} (expected files checkpoints/step-*.ckpt)")]
    Empty(PathBuf),
    /// Checkpoints to average that standardise frames differently.
    #[error("{path} standardises frames by {found} statistics, the first checkpoint by {expected}: only checkpoints of one network and normalisation average")]
    Scope {
        /// The file.
        path: PathBuf,
        /// Its scope.
        found: &'static str,
        /// The first file's.
        expected: &'static str,
    },
    /// Nothing to average.
    #[error("no checkpoints to average (expected at least one file)")]
    NothingToAverage,
}

/// Everything of a run that is not a tensor.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// The network.
    pub model: PolicyConfig,
    /// PPO settings.
    pub ppo: PpoConfig,
    /// Decisions taken so far (all arenas).
    pub step: u64,
    /// PPO updates so far.
    pub iteration: u64,
    /// Observation statistics.
    pub norm: ObsNorm,
    /// The action-sampling and shuffling RNG.
    pub rng: Pcg64Mcg,
    /// Seconds of training so far.
    pub wall_seconds: f64,
    /// The last episodes' (return, success), for the running means.
    #[serde(default)]
    pub episodes: Vec<(f32, bool)>,
    /// Episodes finished so far.
    #[serde(default)]
    pub episode_count: u64,
    /// The in-process arenas' state (`ArenaBatch::state` as JSON); none over IPC.
    #[serde(default)]
    pub env: Option<String>,
}

/// A loaded checkpoint.
pub struct Loaded<B: AutodiffBackend> {
    /// Its settings and counters.
    pub meta: CheckpointMeta,
    /// The network with its weights.
    pub model: Policy<B>,
    /// The optimiser with its state (made with the checkpoint's own settings), when asked
    /// for.
    pub optimizer: Option<PolicyAdam<B>>,
}

fn fnv1a(parts: &[&[u8]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for part in parts {
        for &b in *part {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

type Rec = NamedMpkBytesRecorder<FullPrecisionSettings>;

/// Writes `path` atomically (a temporary file in the same folder, then a rename).
pub fn save<B: AutodiffBackend, O: Optimizer<Policy<B>, B>>(
    path: &Path,
    meta: &CheckpointMeta,
    model: &Policy<B>,
    optimizer: &O,
) -> Result<(), CheckpointError> {
    let io = |source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    };
    let record_err = |part, e: burn::record::RecorderError| CheckpointError::Record {
        path: path.to_path_buf(),
        part,
        reason: e.to_string(),
    };
    let meta_bytes = serde_json::to_vec(meta).expect("checkpoint metadata serialises");
    let model_bytes = Recorder::<B>::record(&Rec::default(), model.clone().into_record(), ())
        .map_err(|e| record_err("model", e))?;
    let optim_bytes = Recorder::<B>::record(&Rec::default(), optimizer.to_record(), ())
        .map_err(|e| record_err("optimiser", e))?;
    let parts: [&[u8]; 3] = [&meta_bytes, &model_bytes, &optim_bytes];
    let mut header = Vec::with_capacity(HEADER);
    header.extend_from_slice(MAGIC);
    header.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    for p in parts {
        header.extend_from_slice(&(p.len() as u64).to_le_bytes());
    }
    header.extend_from_slice(&fnv1a(&parts).to_le_bytes());
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let tmp = path.with_extension("ckpt.tmp");
    let written = (|| {
        let mut file = std::fs::File::create(&tmp)?;
        file.write_all(&header)?;
        for p in parts {
            file.write_all(p)?;
        }
        file.sync_all()?;
        drop(file);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = written {
        // A full or read-only disk: no half file is left, and the earlier checkpoints are
        // untouched (nothing is pruned before a write succeeds).
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    // The rename made durable: a crash after this returns keeps the new file.
    if let Some(dir) = path.parent() {
        if let Ok(dir) = std::fs::File::open(dir) {
            let _ = dir.sync_all();
        }
    }
    Ok(())
}

/// The network of a checkpoint for inference (its normalisation statistics are in the
/// returned metadata's `norm`), whatever its model.
pub fn load_policy<B: AutodiffBackend>(
    path: &Path,
    device: &B::Device,
) -> Result<(Policy<B::InnerBackend>, CheckpointMeta), CheckpointError> {
    let loaded = load::<B>(path, None, false, device)?;
    Ok((loaded.model.valid(), loaded.meta))
}

/// Reads `path` once, checking magic, version, lengths, checksum and (if given) the model
/// kind, and with `with_optimizer` also the optimiser state (into an Adam made with the
/// checkpoint's PPO settings).
pub fn load<B: AutodiffBackend>(
    path: &Path,
    expected_model: Option<&PolicyConfig>,
    with_optimizer: bool,
    device: &B::Device,
) -> Result<Loaded<B>, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let corrupt = |why: String| CheckpointError::Corrupt {
        path: path.to_path_buf(),
        why,
    };
    if bytes.len() < 8 || &bytes[..8] != MAGIC {
        return Err(CheckpointError::Foreign {
            path: path.to_path_buf(),
        });
    }
    if bytes.len() < HEADER {
        return Err(corrupt(format!(
            "{} bytes, shorter than the header",
            bytes.len()
        )));
    }
    let u32_at = |at: usize| u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap());
    let u64_at = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
    let version = u32_at(8);
    if version != FORMAT_VERSION {
        return Err(CheckpointError::Version {
            path: path.to_path_buf(),
            found: version,
        });
    }
    let lens = [u64_at(12), u64_at(20), u64_at(28)];
    let total = lens
        .iter()
        .try_fold(HEADER as u64, |acc, &l| acc.checked_add(l))
        .ok_or_else(|| corrupt("lengths overflow".into()))?;
    if total != bytes.len() as u64 {
        return Err(corrupt(format!(
            "{} bytes, the header says {total}",
            bytes.len()
        )));
    }
    let (meta_bytes, rest) = bytes[HEADER..].split_at(lens[0] as usize);
    let (model_bytes, optim_bytes) = rest.split_at(lens[1] as usize);
    if fnv1a(&[meta_bytes, model_bytes, optim_bytes]) != u64_at(36) {
        return Err(corrupt("checksum mismatch".into()));
    }
    let meta: CheckpointMeta =
        serde_json::from_slice(meta_bytes).map_err(|e| corrupt(format!("metadata: {e}")))?;
    if let Some(expected) = expected_model {
        if expected.kind != meta.model.kind {
            return Err(CheckpointError::Model {
                path: path.to_path_buf(),
                found: meta.model.kind.name().into(),
                expected: expected.kind.name().into(),
            });
        }
    }
    let record_err = |part, e: burn::record::RecorderError| CheckpointError::Record {
        path: path.to_path_buf(),
        part,
        reason: e.to_string(),
    };
    let record = Recorder::<B>::load(&Rec::default(), model_bytes.to_vec(), device)
        .map_err(|e| record_err("model", e))?;
    let model = meta.model.init::<B>(device).load_record(record);
    let optimizer = if with_optimizer {
        let record = Recorder::<B>::load(&Rec::default(), optim_bytes.to_vec(), device)
            .map_err(|e| record_err("optimiser", e))?;
        Some(policy_adam::<B>(&meta.ppo).load_record(record))
    } else {
        None
    };
    Ok(Loaded {
        meta,
        model,
        optimizer,
    })
}

/// The uniform average of the weights of `paths` (checkpoints of one network, typically the
/// last few of one run: the mean of its iterates, as stochastic weight averaging takes it),
/// with the last file's metadata, normalisation statistics and optimiser state. Refused by
/// name: no files, a file of another model or normalisation scope than the first's, and
/// anything [`load`] refuses.
pub fn average<B: AutodiffBackend>(
    paths: &[PathBuf],
    device: &B::Device,
) -> Result<Loaded<B>, CheckpointError> {
    let (first, rest) = paths
        .split_first()
        .ok_or(CheckpointError::NothingToAverage)?;
    // Only the last file's optimiser state is kept, so only its is read.
    let mut last = load::<B>(first, None, rest.is_empty(), device)?;
    let mut sums = ParamValues::of(&last.model);
    for (i, path) in rest.iter().enumerate() {
        let is_last = i + 1 == rest.len();
        let next = load::<B>(path, Some(&last.meta.model), is_last, device)?;
        if next.meta.norm.scope != last.meta.norm.scope {
            return Err(CheckpointError::Scope {
                path: path.clone(),
                found: next.meta.norm.scope.name(),
                expected: last.meta.norm.scope.name(),
            });
        }
        for (sum, values) in sums.0.iter_mut().zip(ParamValues::of(&next.model).0) {
            for (s, v) in sum.iter_mut().zip(values) {
                *s += v;
            }
        }
        last = next;
    }
    let n = paths.len() as f32;
    for sum in &mut sums.0 {
        for s in sum.iter_mut() {
            *s /= n;
        }
    }
    let mut replace = ReplaceParams(sums.0.into_iter());
    last.model = last.model.map(&mut replace);
    Ok(last)
}

/// What a checkpoint holds, as `forage-train inspect` prints it: its settings and counters,
/// and a fingerprint of its weights by which two files are compared (the files' own bytes
/// also hold burn's parameter ids, drawn anew in every process, so two runs that trained the
/// same weights write different files).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Inspection {
    /// The file.
    pub path: PathBuf,
    /// Its settings and counters.
    pub meta: CheckpointMeta,
    /// The network's float parameters.
    pub parameters: usize,
    /// FNV-1a 64 (hex) of each parameter tensor's length and f32 bits, in the order burn
    /// visits them: equal weights, bit for bit, give equal fingerprints.
    pub weights_fnv1a: String,
}

/// Loads `path` (as [`load`] does, without the optimiser) and describes it.
pub fn inspect<B: AutodiffBackend>(
    path: &Path,
    device: &B::Device,
) -> Result<Inspection, CheckpointError> {
    let loaded = load::<B>(path, None, false, device)?;
    let values = ParamValues::of(&loaded.model).0;
    let lengths: Vec<[u8; 8]> = values
        .iter()
        .map(|v| (v.len() as u64).to_le_bytes())
        .collect();
    let parts: Vec<&[u8]> = lengths
        .iter()
        .zip(&values)
        .flat_map(|(len, v)| [len.as_slice(), bytemuck::cast_slice(v)])
        .collect();
    Ok(Inspection {
        path: path.to_path_buf(),
        meta: loaded.meta,
        parameters: values.iter().map(Vec::len).sum(),
        weights_fnv1a: format!("{:016x}", fnv1a(&parts)),
    })
}

/// Every float parameter of a module, in the order burn visits them.
struct ParamValues(Vec<Vec<f32>>);

impl ParamValues {
    fn of<B: Backend, M: Module<B>>(module: &M) -> Self {
        let mut values = ParamValues(Vec::new());
        module.visit(&mut values);
        values
    }
}

impl<B: Backend> ModuleVisitor<B> for ParamValues {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<B, D>>) {
        let data = param.val().into_data().convert::<f32>();
        self.0.push(data.to_vec().expect("f32 parameters"));
    }
}

/// Replaces each float parameter, in visiting order, by the next values.
struct ReplaceParams(std::vec::IntoIter<Vec<f32>>);

impl<B: Backend> ModuleMapper<B> for ReplaceParams {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<B, D>>) -> Param<Tensor<B, D>> {
        let values = self.0.next().expect("as many parameters as were visited");
        param.map(|tensor| {
            let trained = tensor.is_require_grad();
            let replaced =
                Tensor::from_data(TensorData::new(values, tensor.shape()), &tensor.device());
            if trained {
                replaced.require_grad()
            } else {
                replaced
            }
        })
    }
}

/// Where checkpoint `step` of run folder `run` goes.
pub fn path_for(run: &Path, step: u64) -> PathBuf {
    run.join("checkpoints")
        .join(format!("step-{step:010}.ckpt"))
}

/// The run's checkpoints, oldest first.
pub fn list(run: &Path) -> Vec<PathBuf> {
    let mut found: Vec<PathBuf> = std::fs::read_dir(run.join("checkpoints"))
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|e| e == "ckpt")
                && p.file_name()
                    .is_some_and(|n| n.to_string_lossy().starts_with("step-"))
        })
        .collect();
    found.sort();
    found
}

/// `path` itself if it is a file, else the newest checkpoint of the run folder `path`.
pub fn resolve(path: &Path) -> Result<PathBuf, CheckpointError> {
    if path.is_file() {
        return Ok(path.to_path_buf());
    }
    if !path.exists() {
        return Err(CheckpointError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                "no such file or folder (expected a checkpoint file or a run folder)",
            ),
        });
    }
    list(path)
        .pop()
        .ok_or_else(|| CheckpointError::Empty(path.to_path_buf()))
}

/// Removes all but the newest `keep` checkpoints of `run` (0 keeps all).
pub fn prune(run: &Path, keep: usize) {
    if keep == 0 {
        return;
    }
    let all = list(run);
    for old in &all[..all.len().saturating_sub(keep)] {
        let _ = std::fs::remove_file(old);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelKind;
    use crate::train::Trainer;
    use burn::backend::{Autodiff, NdArray};
    use burn::module::Module;

    type B = Autodiff<NdArray>;

    fn trainer() -> Trainer<B> {
        seeded(ModelKind::SimpleNorm, 5)
    }

    fn seeded(kind: ModelKind, seed: u64) -> Trainer<B> {
        let ppo = PpoConfig::new().with_buffer_size(8).with_batch_size(4);
        Trainer::new(
            PolicyConfig::new(kind),
            ppo,
            2,
            [86, 155],
            seed,
            &Default::default(),
        )
        .unwrap()
    }

    #[test]
    fn an_average_is_the_mean_of_the_weights_and_mixed_files_are_refused() {
        let dir = std::env::temp_dir().join(format!("forage-average-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let at = |name: &str| dir.join(name);
        let (mut a, b) = (
            seeded(ModelKind::SimpleNorm, 1),
            seeded(ModelKind::SimpleNorm, 2),
        );
        a.step = 10;
        a.save(&at("a.ckpt"), None).unwrap();
        b.save(&at("b.ckpt"), None).unwrap();
        let device = Default::default();
        let mean = average::<B>(&[at("a.ckpt"), at("b.ckpt")], &device).unwrap();
        let (va, vb) = (ParamValues::of(&a.model).0, ParamValues::of(&b.model).0);
        let vm = ParamValues::of(&mean.model).0;
        assert_eq!(vm.len(), va.len());
        let mut differ = 0;
        for ((m, a), b) in vm.iter().zip(&va).zip(&vb) {
            for ((m, a), b) in m.iter().zip(a).zip(b) {
                assert!(
                    (m - (a + b) / 2.0).abs() <= 1e-6,
                    "{m} against ({a} + {b}) / 2"
                );
                differ += usize::from(a != b);
            }
        }
        assert!(differ > 1000, "the two seeds' weights differ ({differ})");
        // The last file's counters and optimiser come with it; the average saves and
        // loads as any checkpoint, its weights still trainable.
        assert_eq!(mean.meta.step, b.step);
        assert!(mean.optimizer.is_some());
        save(
            &at("mean.ckpt"),
            &mean.meta,
            &mean.model,
            mean.optimizer.as_ref().unwrap(),
        )
        .unwrap();
        let back = load::<B>(&at("mean.ckpt"), None, false, &device).unwrap();
        assert_eq!(ParamValues::of(&back.model).0, vm);
        let mut trainable = 0;
        mean.model.visit(&mut CountTrainable(&mut trainable));
        assert_eq!(trainable, vm.len());
        // One file is its own average.
        let one = average::<B>(&[at("a.ckpt")], &device).unwrap();
        assert_eq!(ParamValues::of(&one.model).0, va);

        seeded(ModelKind::SimpleGluNorm, 3)
            .save(&at("glu.ckpt"), None)
            .unwrap();
        let err = average::<B>(&[at("a.ckpt"), at("glu.ckpt")], &device)
            .err()
            .unwrap();
        assert!(matches!(err, CheckpointError::Model { .. }), "{err}");
        seeded(ModelKind::SimpleNorm, 4)
            .with_norm_scope(crate::model::NormScope::Local)
            .unwrap()
            .save(&at("local.ckpt"), None)
            .unwrap();
        let err = average::<B>(&[at("a.ckpt"), at("local.ckpt")], &device)
            .err()
            .unwrap();
        assert!(err.to_string().contains("local"), "{err}");
        assert!(matches!(
            average::<B>(&[], &device),
            Err(CheckpointError::NothingToAverage)
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_inspection_fingerprints_the_weights_not_the_file() {
        let dir = std::env::temp_dir().join(format!("forage-inspect-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let at = |name: &str| dir.join(name);
        let device = Default::default();
        // The same seed twice: equal weights, written in files whose records differ (burn's
        // parameter ids), one fingerprint.
        let (mut a, b) = (
            seeded(ModelKind::SimpleNorm, 1),
            seeded(ModelKind::SimpleNorm, 1),
        );
        a.step = 10;
        a.save(&at("a.ckpt"), None).unwrap();
        b.save(&at("b.ckpt"), None).unwrap();
        assert_ne!(
            std::fs::read(at("a.ckpt")).unwrap(),
            std::fs::read(at("b.ckpt")).unwrap()
        );
        let (ia, ib) = (
            inspect::<B>(&at("a.ckpt"), &device).unwrap(),
            inspect::<B>(&at("b.ckpt"), &device).unwrap(),
        );
        assert_eq!(ia.weights_fnv1a, ib.weights_fnv1a);
        assert_eq!((ia.meta.step, ib.meta.step), (10, 0));
        let counted: usize = ParamValues::of(&a.model).0.iter().map(Vec::len).sum();
        assert_eq!(ia.parameters, counted);
        // One weight one ulp away, or another seed: another fingerprint.
        let mut values = ParamValues::of(&a.model).0;
        values[3][0] = f32::from_bits(values[3][0].to_bits() ^ 1);
        let nudged = a.model.clone().map(&mut ReplaceParams(values.into_iter()));
        a.model = nudged;
        a.save(&at("nudged.ckpt"), None).unwrap();
        seeded(ModelKind::SimpleNorm, 2)
            .save(&at("other.ckpt"), None)
            .unwrap();
        for other in ["nudged.ckpt", "other.ckpt"] {
            let io = inspect::<B>(&at(other), &device).unwrap();
            assert_ne!(io.weights_fnv1a, ia.weights_fnv1a, "{other}");
        }
        assert!(matches!(
            inspect::<B>(&at("missing.ckpt"), &device),
            Err(CheckpointError::Io { .. })
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// Counts the float parameters that take gradients.
    struct CountTrainable<'a>(&'a mut usize);

    impl<Bk: Backend> ModuleVisitor<Bk> for CountTrainable<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<Bk, D>>) {
            *self.0 += usize::from(param.val().is_require_grad());
        }
    }

    fn weights(model: &Policy<B>) -> Vec<f32> {
        let mut all = Vec::new();
        let record = model.clone().into_record();
        let bytes = Recorder::<B>::record(&Rec::default(), record, ()).unwrap();
        all.extend(bytes.iter().map(|&b| b as f32));
        all
    }

    #[test]
    fn a_round_trip_keeps_weights_and_counters_and_bad_files_are_named() {
        let dir = std::env::temp_dir().join(format!("forage-ckpt-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut t = trainer();
        t.step = 1234;
        t.norm.update(&[0, 100, 200]);
        let path = path_for(&dir, t.step);
        t.save(&path, Some(r#"{"arenas":[]}"#.into())).unwrap();
        assert_eq!(resolve(&dir).unwrap(), path);
        let (back, env) =
            Trainer::<B>::from_checkpoint(&path, 2, [86, 155], &Default::default()).unwrap();
        assert_eq!(env.as_deref(), Some("{\"arenas\":[]}"));
        assert_eq!(back.step, 1234);
        assert_eq!(back.norm, t.norm);
        assert_eq!(weights(&back.model), weights(&t.model));
        assert_eq!(back.model.num_params(), t.model.num_params());

        let bytes = std::fs::read(&path).unwrap();
        let bad = dir.join("bad.ckpt");
        let refuse = |b: &[u8]| {
            std::fs::write(&bad, b).unwrap();
            load::<B>(&bad, None, false, &Default::default())
                .err()
                .expect("refused")
                .to_string()
        };
        let truncated = refuse(&bytes[..bytes.len() - 10]);
        assert!(truncated.contains("truncated or corrupt"), "{truncated}");
        let mut flipped = bytes.clone();
        let at = flipped.len() - 100;
        flipped[at] ^= 0xff;
        assert!(refuse(&flipped).contains("checksum mismatch"));
        assert!(refuse(b"PNG not a checkpoint").contains("not a forage checkpoint"));
        let other = PolicyConfig::new(ModelKind::Nature);
        let err = load::<B>(&path, Some(&other), false, &Default::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("holds a simple-norm model, expected nature"),
            "{err}"
        );

        // Every sixteenth of the file cut off, and a byte flipped in each part (magic,
        // version, each length, checksum, metadata, model, optimiser): each refused with
        // the file's name, none panics.
        let name = bad.display().to_string();
        for k in 0..16 {
            let why = refuse(&bytes[..bytes.len() * k / 16]);
            assert!(why.contains(&name), "cut at {k}/16: {why}");
        }
        let meta_len = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
        let model_at = HEADER + meta_len;
        let sections = [
            ("magic", 0),
            ("version", 8),
            ("meta length", 12),
            ("model length", 20),
            ("optimiser length", 28),
            ("checksum", 36),
            ("metadata", HEADER + 3),
            ("model", model_at + 100),
            ("optimiser", bytes.len() - 1),
        ];
        for (section, at) in sections {
            let mut flipped = bytes.clone();
            flipped[at] ^= 0x5a;
            let why = refuse(&flipped);
            assert!(why.contains(&name), "{section}: {why}");
        }

        // Pruning keeps the newest.
        for step in [1, 2, 3] {
            t.step = step;
            t.save(&path_for(&dir, step), None).unwrap();
        }
        prune(&dir, 2);
        let left: Vec<PathBuf> = list(&dir);
        assert_eq!(left, [path_for(&dir, 3), path_for(&dir, 1234)]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
