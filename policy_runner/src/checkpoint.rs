//! Checkpoints: the parameters as safetensors (`NAME.safetensors`, written with candle) and a
//! JSON sidecar beside it (`NAME.json`, [`CheckpointMeta`]) with everything needed to use or
//! resume it; the optimizer's moments in `NAME.optim.safetensors` (only to resume training).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};

use crate::model::{ModelConfig, Params};
use crate::train::TrainConfig;
use crate::{Error, ObsKey};

/// The sidecar's `format` value.
pub const FORMAT: &str = "policy_runner.bc_rnn_gmm.v1";

/// Losses at one logged step.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossRecord {
    /// Training step (optimizer updates done).
    pub step: u64,
    /// Mean training loss over the steps since the previous record.
    pub train_loss: f64,
    /// Validation loss (every window of every `mask/valid` demo); `None` without validation
    /// demos or between checkpoints.
    pub valid_loss: Option<f64>,
}

/// Where the batch sampler stands: epoch `epoch`'s permutation, `cursor` windows used.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SamplerState {
    /// Epoch (each shuffles all training windows with its own stream).
    pub epoch: u64,
    /// Windows of this epoch already used.
    pub cursor: u64,
}

/// The JSON sidecar of a checkpoint.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CheckpointMeta {
    /// [`FORMAT`].
    pub format: String,
    /// The task (`env_name` of the data).
    pub task: String,
    /// Observation keys in the order the policy concatenates them.
    pub obs_keys: Vec<ObsKey>,
    /// Action dimension (7: OSC delta position, delta axis-angle, gripper).
    pub action_dim: usize,
    /// Displacement per step that action 1 means, m.
    pub max_delta_pos_m: f64,
    /// Rotation per step that action 1 means, rad.
    pub max_delta_rot_rad: f64,
    /// The run's seed.
    pub seed: u64,
    /// Optimizer updates done.
    pub step: u64,
    /// Losses so far.
    pub losses: Vec<LossRecord>,
    /// The model.
    pub model: ModelConfig,
    /// The training run's configuration.
    pub train: TrainConfig,
    /// The data file, as given to the trainer.
    pub data_path: String,
    /// SHA-256 of the data file (hex).
    pub data_sha256: String,
    /// `git rev-parse HEAD` at training time, or `unknown`.
    pub git_commit: String,
    /// The batch sampler after `step` updates.
    pub sampler: SamplerState,
    /// The deployment rule (documentation for whoever reads the file).
    pub deployment: String,
}

/// The deployment rule written into every sidecar.
pub const DEPLOYMENT_RULE: &str = "robomimic BC_RNN_GMM.get_action: LSTM state reset to zero \
every seq_len steps; mixture component sampled from softmax(logits); action = tanh mean of \
that component + eval_std * N(0, 1) (low_noise_eval), clipped to [-1, 1]";

fn ck_err(path: &Path, field: &str, reason: impl Into<String>) -> Error {
    Error::Checkpoint {
        path: path.to_owned(),
        field: field.to_owned(),
        reason: reason.into(),
    }
}

fn describe(k: Option<&ObsKey>) -> String {
    k.map_or("none".into(), |k| format!("{}[{}]", k.name, k.dim))
}

impl CheckpointMeta {
    /// The sidecar of `checkpoint` (`X.safetensors` → `X.json`).
    pub fn sidecar_path(checkpoint: &Path) -> PathBuf {
        checkpoint.with_extension("json")
    }

    /// Flat observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_keys.iter().map(|k| k.dim).sum()
    }

    /// Refuses a checkpoint trained for another task.
    pub fn check_task(&self, task: &str) -> Result<(), Error> {
        if self.task == task {
            Ok(())
        } else {
            Err(Error::TaskMismatch {
                checkpoint: self.task.clone(),
                expected: task.to_owned(),
            })
        }
    }

    /// Refuses a checkpoint whose observation keys (names, order, dimensions) differ from
    /// `expected` (the observation the caller builds), naming the first difference.
    pub fn check_obs_keys(&self, expected: &[ObsKey]) -> Result<(), Error> {
        for i in 0..self.obs_keys.len().max(expected.len()) {
            let (a, b) = (self.obs_keys.get(i), expected.get(i));
            if a != b {
                return Err(Error::ObsKeyMismatch {
                    index: i,
                    checkpoint: describe(a),
                    expected: describe(b),
                });
            }
        }
        Ok(())
    }

    /// Reads the sidecar of `checkpoint` and checks it against itself (format, keys against
    /// the model's input size).
    pub fn read(checkpoint: &Path) -> Result<CheckpointMeta, Error> {
        let side = Self::sidecar_path(checkpoint);
        let text = std::fs::read(&side).map_err(|source| Error::Io {
            path: side.clone(),
            source,
        })?;
        let meta: CheckpointMeta = serde_json::from_slice(&text)
            .map_err(|e| ck_err(&side, "sidecar", format!("not a checkpoint sidecar: {e}")))?;
        if meta.format != FORMAT {
            return Err(ck_err(
                &side,
                "format",
                format!("`{}`, expected `{FORMAT}`", meta.format),
            ));
        }
        meta.model
            .validate()
            .map_err(|e| ck_err(&side, "model", e.to_string()))?;
        if meta.obs_keys.is_empty() || meta.obs_keys.iter().any(|k| k.dim == 0) {
            return Err(ck_err(&side, "obs_keys", "empty, or a key of dimension 0"));
        }
        if meta.obs_dim() != meta.model.obs_dim {
            return Err(ck_err(
                &side,
                "obs_keys",
                format!(
                    "the keys add up to {} values, the model takes {}",
                    meta.obs_dim(),
                    meta.model.obs_dim
                ),
            ));
        }
        if meta.action_dim != meta.model.action_dim {
            return Err(ck_err(&side, "action_dim", "differs from model.action_dim"));
        }
        Ok(meta)
    }
}

/// Adam's moments, in [`ModelConfig::param_specs`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct AdamState {
    /// First moments.
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    pub v: Vec<Vec<f32>>,
}

/// The optimizer file of `checkpoint` (`X.safetensors` → `X.optim.safetensors`).
pub fn optim_path(checkpoint: &Path) -> PathBuf {
    checkpoint.with_extension("optim.safetensors")
}

fn write_atomic(path: &Path, write: impl FnOnce(&Path) -> Result<(), Error>) -> Result<(), Error> {
    let tmp = path.with_extension("tmp~");
    write(&tmp)?;
    std::fs::rename(&tmp, path).map_err(|source| Error::Io {
        path: path.to_owned(),
        source,
    })
}

/// Writes `params` to `path` (safetensors), `meta` beside it and, when given, the optimizer
/// state. Each file is written to a temporary name and renamed.
pub fn save(
    path: &Path,
    params: &Params,
    meta: &CheckpointMeta,
    optim: Option<&AdamState>,
) -> Result<(), Error> {
    write_atomic(path, |p| {
        candle_core::safetensors::save(&params.tensor_map()?, p).map_err(Error::from)
    })?;
    if let Some(o) = optim {
        let mut map = HashMap::new();
        for (i, name) in params.names.iter().enumerate() {
            let shape = params.shapes[i].as_slice();
            map.insert(
                format!("m.{name}"),
                Tensor::from_slice(&o.m[i], shape, &Device::Cpu)?,
            );
            map.insert(
                format!("v.{name}"),
                Tensor::from_slice(&o.v[i], shape, &Device::Cpu)?,
            );
        }
        write_atomic(&optim_path(path), |p| {
            candle_core::safetensors::save(&map, p).map_err(Error::from)
        })?;
    }
    let side = CheckpointMeta::sidecar_path(path);
    write_atomic(&side, |p| {
        let mut text =
            serde_json::to_vec_pretty(meta).map_err(|e| ck_err(p, "sidecar", e.to_string()))?;
        text.push(b'\n');
        std::fs::write(p, text).map_err(|source| Error::Io {
            path: p.to_owned(),
            source,
        })
    })
}

fn read_tensors(path: &Path) -> Result<HashMap<String, Tensor>, Error> {
    if !path.exists() {
        return Err(Error::Io {
            path: path.to_owned(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        });
    }
    candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| ck_err(path, "safetensors", e.to_string()))
}

/// Reads a checkpoint: its sidecar and its parameters, checked against each other.
pub fn load(path: &Path) -> Result<(CheckpointMeta, Params), Error> {
    let meta = CheckpointMeta::read(path)?;
    let map = read_tensors(path)?;
    let params = Params::from_map(&meta.model, &map).map_err(|(f, r)| ck_err(path, &f, r))?;
    Ok((meta, params))
}

/// Reads the optimizer state saved beside `path` for `params`.
pub fn load_optim(path: &Path, params: &Params) -> Result<AdamState, Error> {
    let op = optim_path(path);
    let map = read_tensors(&op)?;
    let mut st = AdamState {
        m: Vec::new(),
        v: Vec::new(),
    };
    for (i, name) in params.names.iter().enumerate() {
        for (which, out) in [("m", &mut st.m), ("v", &mut st.v)] {
            let key = format!("{which}.{name}");
            let t = map.get(&key).ok_or_else(|| ck_err(&op, &key, "missing"))?;
            if t.dims() != params.shapes[i].as_slice() {
                return Err(ck_err(&op, &key, format!("shape {:?}", t.dims())));
            }
            out.push(t.flatten_all()?.to_vec1::<f32>()?);
        }
    }
    Ok(st)
}
