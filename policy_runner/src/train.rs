//! The trainer: robomimic's BC-RNN training loop for one data file. Shuffled epochs over every
//! padded window of the training demos (our seeded permutation per epoch), Adam (torch's
//! update, weight decay 0), checkpoints with validation loss, a `log.jsonl` and a `config.json`
//! of the run.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{Device, Tensor, Var};

use crate::checkpoint::{self, AdamState, CheckpointMeta, LossRecord, SamplerState};
use crate::data::{make_batch, windows, Dataset, Demo, Window};
use crate::model::{self, ModelConfig, Params};
use crate::rng::{Rng, STREAM_EPOCH0};
use crate::{Error, ACTION_DIM};

/// The default [`TrainConfig::hold_action_std`]: 1e-3 of the action range (0.05 mm or 0.5 mrad
/// per step), ten times the GMM's `min_std`.
pub const HOLD_ACTION_STD: f64 = 1e-3;

/// The training run's settings (robomimic's low-dim BC-RNN with the paper's lr 1e-3).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainConfig {
    /// Seed of the weights and the batches.
    pub seed: u64,
    /// Optimizer updates in all (a resumed run continues up to this).
    pub steps: u64,
    /// Windows per batch (100).
    pub batch: usize,
    /// Learning rate (1e-3).
    pub lr: f64,
    /// Adam β1 (0.9).
    pub beta1: f64,
    /// Adam β2 (0.999).
    pub beta2: f64,
    /// Adam ε (1e-8).
    pub eps: f64,
    /// Weight decay (0: plain Adam, as robomimic).
    pub weight_decay: f64,
    /// Steps between checkpoints (with validation loss); the last step is always one.
    pub ckpt_every: u64,
    /// Steps between `log.jsonl` lines.
    pub log_every: u64,
    /// CPU threads (candle's and rayon's).
    pub threads: usize,
    /// Whether the demos' leading idle samples were dropped ([`crate::data::Demo::trim_idle_start`]).
    #[serde(default)]
    pub trim_idle_start: bool,
    /// Action components whose standard deviation over the training data is at most this
    /// (exported units) are held at their mean instead of learned
    /// ([`ModelConfig::constant_actions`]); `None`: every component is learned, as robomimic does.
    #[serde(default)]
    pub hold_action_std: Option<f64>,
    /// Whether the network's inputs are normalized by the training data's mean and standard
    /// deviation ([`ModelConfig::obs_mean`]; robomimic's `hdf5_normalize_obs`, off in the paper's
    /// low-dim runs).
    #[serde(default)]
    pub normalize_obs: bool,
    /// Whether each learned action component is modelled divided by 1.25 × its largest
    /// magnitude over the training data (at most 1; [`ModelConfig::action_scale`]), so that the
    /// demos' range fills the tanh means' (decision 0014).
    #[serde(default)]
    pub scale_actions: bool,
}

impl TrainConfig {
    /// The defaults for `seed`: 1000 steps, batch 100, lr 1e-3, checkpoints every 500 steps.
    pub fn new(seed: u64) -> TrainConfig {
        TrainConfig {
            seed,
            steps: 1000,
            batch: 100,
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
            ckpt_every: 500,
            log_every: 100,
            threads: 1,
            trim_idle_start: false,
            hold_action_std: Some(HOLD_ACTION_STD),
            normalize_obs: false,
            scale_actions: false,
        }
    }

    fn validate(&self) -> Result<(), Error> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Config {
                field: field.into(),
                reason: reason.into(),
            })
        };
        if self.batch == 0 {
            return bad("batch", "must be positive");
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return bad("lr", "must be positive");
        }
        if self.ckpt_every == 0 || self.log_every == 0 {
            return bad("ckpt_every/log_every", "must be positive");
        }
        if self
            .hold_action_std
            .is_some_and(|v| !(v.is_finite() && v >= 0.0))
        {
            return bad("hold_action_std", "must be finite and non-negative");
        }
        if self.weight_decay != 0.0 {
            return bad("weight_decay", "only 0 (robomimic's Adam) is supported");
        }
        Ok(())
    }
}

/// Per action component, 1.25 × its largest magnitude over `demos`, within [1e-3, 1]
/// ([`TrainConfig::scale_actions`]).
fn action_scales(demos: &[Demo]) -> Vec<f32> {
    (0..ACTION_DIM)
        .map(|j| {
            let max = demos
                .iter()
                .flat_map(|d| d.actions.iter().skip(j).step_by(ACTION_DIM))
                .fold(0.0f32, |m, v| m.max(v.abs()));
            (1.25 * max).clamp(1e-3, 1.0)
        })
        .collect()
}

/// Mean and standard deviation (+ 1e-3) of each network input over every sample of `demos`
/// (the inputs before normalization: `model` without `obs_mean`).
fn input_stats(model: &ModelConfig, demos: &[Demo]) -> (Vec<f32>, Vec<f32>) {
    let raw = ModelConfig {
        obs_mean: Vec::new(),
        obs_std: Vec::new(),
        ..model.clone()
    };
    let d = raw.input_dim();
    let (mut sum, mut sq, mut n) = (vec![0.0f64; d], vec![0.0f64; d], 0usize);
    let mut x = Vec::with_capacity(d);
    for demo in demos {
        for s in demo.obs.chunks_exact(raw.obs_dim) {
            x.clear();
            raw.features_into(s, &mut x);
            for (j, v) in x.iter().enumerate() {
                sum[j] += f64::from(*v);
                sq[j] += f64::from(*v) * f64::from(*v);
            }
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let std = sq
        .iter()
        .zip(&mean)
        .map(|(q, m)| ((q / n - m * m).max(0.0).sqrt() + 1e-3) as f32)
        .collect();
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

/// The commit of the working tree at `dir` (`git rev-parse HEAD`), or `unknown`.
pub fn git_commit(dir: &Path) -> String {
    std::process::Command::new("git")
        .arg("-C")
        .arg(dir)
        .args(["rev-parse", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8(o.stdout).ok())
        .map(|s| s.trim().to_owned())
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "unknown".into())
}

/// What the progress callback sees after each step.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Steps done.
    pub step: u64,
    /// Steps in all.
    pub steps: u64,
    /// This step's loss.
    pub loss: f32,
    /// Training windows per second over the run so far (this process).
    pub seq_per_s: f64,
}

/// What a finished run reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Steps done.
    pub steps: u64,
    /// Training loss of the last interval.
    pub train_loss: f64,
    /// Validation loss at the last step.
    pub valid_loss: Option<f64>,
    /// The checkpoint with the lowest validation loss.
    pub best_valid_step: Option<u64>,
    /// The last checkpoint written.
    pub last_checkpoint: PathBuf,
    /// Training windows per second (this process).
    pub seq_per_s: f64,
    /// Seconds this process trained.
    pub wall_s: f64,
}

/// A training run.
pub struct Trainer {
    /// The model.
    pub model: ModelConfig,
    /// The run's settings.
    pub config: TrainConfig,
    data: Dataset,
    params: Params,
    adam: AdamState,
    step: u64,
    sampler: SamplerState,
    windows: Vec<Window>,
    /// The train and validation demos as the network sees them ([`ModelConfig::features_into`]).
    inputs: [Vec<Demo>; 2],
    perm: Vec<u32>,
    losses: Vec<LossRecord>,
    git_commit: String,
    acc: (f64, u64),
    /// Seconds of the last step's forward pass, backward pass and update (for benchmarks).
    pub last_step_phases_s: [f64; 3],
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("model", &self.model)
            .field("config", &self.config)
            .field("step", &self.step)
            .finish()
    }
}

impl Trainer {
    /// A fresh run on `data` (weights from `config.seed`). `model.obs_dim` must be the data's.
    pub fn new(
        data: Dataset,
        mut model: ModelConfig,
        config: TrainConfig,
        git_commit: String,
    ) -> Result<Trainer, Error> {
        if let (Some(max_std), true) = (config.hold_action_std, model.constant_actions.is_empty()) {
            let constant = data.constant_actions(max_std);
            if constant.iter().any(Option::is_some) {
                model.constant_actions = constant;
            }
        }
        model.validate()?;
        config.validate()?;
        if model.obs_dim != data.obs_dim() {
            return Err(Error::Config {
                field: "obs_dim".into(),
                reason: format!("{}, the data has {}", model.obs_dim, data.obs_dim()),
            });
        }
        let params = Params::init(&model, config.seed);
        let adam = AdamState {
            m: params.data.iter().map(|d| vec![0.0; d.len()]).collect(),
            v: params.data.iter().map(|d| vec![0.0; d.len()]).collect(),
        };
        if config.scale_actions && model.action_scale.is_empty() {
            model.action_scale = action_scales(&data.train);
            model.validate()?;
        }
        if config.normalize_obs && model.obs_mean.is_empty() {
            let (mean, std) = input_stats(&model, &data.train);
            model.obs_mean = mean;
            model.obs_std = std;
            model.validate()?;
        }
        let windows = windows(&data.train);
        let inputs = [&data.train, &data.valid].map(|demos| {
            demos
                .iter()
                .map(|d| {
                    let mut obs = Vec::with_capacity(d.len * model.input_dim());
                    for s in d.obs.chunks_exact(model.obs_dim) {
                        model.features_into(s, &mut obs);
                    }
                    let actions = d
                        .actions
                        .iter()
                        .enumerate()
                        .map(|(i, v)| v / model.action_scale_of(i % ACTION_DIM))
                        .collect();
                    Demo {
                        name: d.name.clone(),
                        len: d.len,
                        obs,
                        actions,
                    }
                })
                .collect()
        });
        Ok(Trainer {
            model,
            config,
            data,
            params,
            adam,
            step: 0,
            sampler: SamplerState::default(),
            windows,
            inputs,
            perm: Vec::new(),
            losses: Vec::new(),
            git_commit,
            acc: (0.0, 0),
            last_step_phases_s: [0.0; 3],
        })
    }

    /// Continues the run saved in `checkpoint` (its weights, optimizer state, sampler and
    /// losses) on the same data, up to `config.steps`. The model, seed and data must be the
    /// checkpoint's; batch and learning rate must be too (the continuation is then identical).
    pub fn resume(
        data: Dataset,
        checkpoint: &Path,
        config: TrainConfig,
        git_commit: String,
    ) -> Result<Trainer, Error> {
        let (meta, params) = checkpoint::load(checkpoint)?;
        let side = CheckpointMeta::sidecar_path(checkpoint);
        let refuse = |field: &str, reason: String| Error::Checkpoint {
            path: side.clone(),
            field: field.into(),
            reason,
        };
        meta.check_task(&data.task)?;
        meta.check_obs_keys(&data.obs_keys)?;
        if !data.sha256.is_empty() && meta.data_sha256 != data.sha256 {
            return Err(refuse(
                "data_sha256",
                format!("{}, the data file's is {}", meta.data_sha256, data.sha256),
            ));
        }
        for (field, a, b) in [
            ("train.seed", meta.train.seed as f64, config.seed as f64),
            ("train.batch", meta.train.batch as f64, config.batch as f64),
            ("train.lr", meta.train.lr, config.lr),
            (
                "train.hold_action_std",
                meta.train.hold_action_std.unwrap_or(-1.0),
                config.hold_action_std.unwrap_or(-1.0),
            ),
            (
                "train.normalize_obs",
                f64::from(u8::from(meta.train.normalize_obs)),
                f64::from(u8::from(config.normalize_obs)),
            ),
            (
                "train.scale_actions",
                f64::from(u8::from(meta.train.scale_actions)),
                f64::from(u8::from(config.scale_actions)),
            ),
        ] {
            if a != b {
                return Err(refuse(field, format!("{a} in the checkpoint, {b} asked")));
            }
        }
        let adam = checkpoint::load_optim(checkpoint, &params)?;
        let mut t = Trainer::new(data, meta.model.clone(), config, git_commit)?;
        t.params = params;
        t.adam = adam;
        t.step = meta.step;
        t.sampler = meta.sampler;
        t.losses = meta.losses;
        if t.sampler.cursor > 0 {
            t.perm = t.epoch_perm(t.sampler.epoch);
        }
        Ok(t)
    }

    /// The parameters.
    pub fn params(&self) -> &Params {
        &self.params
    }

    /// Steps done.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// The data.
    pub fn data(&self) -> &Dataset {
        &self.data
    }

    fn epoch_perm(&self, epoch: u64) -> Vec<u32> {
        Rng::new(self.config.seed, STREAM_EPOCH0 + epoch).permutation(self.windows.len())
    }

    fn next_windows(&mut self) -> Vec<Window> {
        let mut out = Vec::with_capacity(self.config.batch);
        while out.len() < self.config.batch {
            if self.perm.is_empty() {
                self.perm = self.epoch_perm(self.sampler.epoch);
            }
            if self.sampler.cursor as usize >= self.perm.len() {
                self.sampler.epoch += 1;
                self.sampler.cursor = 0;
                self.perm = self.epoch_perm(self.sampler.epoch);
            }
            out.push(self.windows[self.perm[self.sampler.cursor as usize] as usize]);
            self.sampler.cursor += 1;
        }
        out
    }

    /// One optimizer update on the next batch; returns its loss.
    pub fn train_step(&mut self) -> Result<f32, Error> {
        let t0 = Instant::now();
        let w = self.next_windows();
        let (t, b, d) = (self.model.seq_len, w.len(), self.model.input_dim());
        let batch = make_batch(&self.inputs[0], &w, t, d);
        let dev = Device::Cpu;
        let obs = Tensor::from_vec(batch.obs, (t * b, d), &dev)?;
        let act = Tensor::from_vec(batch.actions, (t * b, ACTION_DIM), &dev)?;
        let vars = self
            .params
            .data
            .iter()
            .zip(&self.params.shapes)
            .map(|(d, s)| Var::from_vec(d.clone(), s.as_slice(), &dev))
            .collect::<candle_core::Result<Vec<Var>>>()?;
        let p: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let loss = model::loss(&self.model, &p, &obs, &act, t, b)?;
        let loss_value = loss.to_scalar::<f32>()?;
        if !loss_value.is_finite() {
            return Err(Error::Config {
                field: "lr".into(),
                reason: format!(
                    "the loss is {loss_value} at step {} (diverged)",
                    self.step + 1
                ),
            });
        }
        let t1 = Instant::now();
        let grads = loss.backward()?;
        let t2 = Instant::now();
        self.step += 1;
        let c = &self.config;
        let (b1, b2) = (c.beta1 as f32, c.beta2 as f32);
        let bc1 = 1.0 - c.beta1.powf(self.step as f64);
        let bc2 = 1.0 - c.beta2.powf(self.step as f64);
        let step_size = (c.lr / bc1) as f32;
        let bc2_sqrt = bc2.sqrt() as f32;
        let eps = c.eps as f32;
        for (i, var) in vars.iter().enumerate() {
            let Some(g) = grads.get(var) else { continue };
            let g = g.flatten_all()?.to_vec1::<f32>()?;
            let (p, m, v) = (
                &mut self.params.data[i],
                &mut self.adam.m[i],
                &mut self.adam.v[i],
            );
            for j in 0..g.len() {
                m[j] = b1 * m[j] + (1.0 - b1) * g[j];
                v[j] = b2 * v[j] + (1.0 - b2) * g[j] * g[j];
                p[j] -= step_size * m[j] / (v[j].sqrt() / bc2_sqrt + eps);
            }
        }
        self.acc.0 += f64::from(loss_value);
        self.acc.1 += 1;
        self.last_step_phases_s = [
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            t2.elapsed().as_secs_f64(),
        ];
        Ok(loss_value)
    }

    /// The loss over every window of every validation demo (`None` without any).
    pub fn valid_loss(&self) -> Result<Option<f64>, Error> {
        if self.data.valid.is_empty() {
            return Ok(None);
        }
        let all = windows(&self.inputs[1]);
        let p = self.params.tensors()?;
        let (t, d) = (self.model.seq_len, self.model.input_dim());
        let mut sum = 0.0;
        for chunk in all.chunks(self.config.batch) {
            let b = chunk.len();
            let batch = make_batch(&self.inputs[1], chunk, t, d);
            let obs = Tensor::from_vec(batch.obs, (t * b, d), &Device::Cpu)?;
            let act = Tensor::from_vec(batch.actions, (t * b, ACTION_DIM), &Device::Cpu)?;
            let l = model::loss(&self.model, &p, &obs, &act, t, b)?.to_scalar::<f32>()?;
            sum += f64::from(l) * b as f64;
        }
        Ok(Some(sum / all.len() as f64))
    }

    /// The sidecar for the current state.
    pub fn meta(&self) -> CheckpointMeta {
        CheckpointMeta {
            format: checkpoint::FORMAT.into(),
            task: self.data.task.clone(),
            obs_keys: self.data.obs_keys.clone(),
            action_dim: ACTION_DIM,
            max_delta_pos_m: self.data.scaling.max_delta_pos_m,
            max_delta_rot_rad: self.data.scaling.max_delta_rot_rad,
            seed: self.config.seed,
            step: self.step,
            losses: self.losses.clone(),
            model: self.model.clone(),
            train: self.config.clone(),
            data_path: self.data.path.display().to_string(),
            data_sha256: self.data.sha256.clone(),
            git_commit: self.git_commit.clone(),
            sampler: self.sampler,
            deployment: checkpoint::DEPLOYMENT_RULE.into(),
        }
    }

    /// Writes the current state as the checkpoint `path` (with sidecar and optimizer state).
    pub fn save(&self, path: &Path) -> Result<(), Error> {
        checkpoint::save(path, &self.params, &self.meta(), Some(&self.adam))
    }

    /// The run's `config.json`: everything it depends on.
    pub fn run_config(&self) -> serde_json::Value {
        serde_json::json!({
            "format": checkpoint::FORMAT,
            "algo": "bc_rnn_gmm (robomimic v0.3.0 BC-RNN-GMM, low-dim)",
            "model": self.model,
            "train": self.config,
            "param_count": self.model.param_count(),
            "data": {
                "path": self.data.path.display().to_string(),
                "sha256": self.data.sha256,
                "task": self.data.task,
                "obs_keys": self.data.obs_keys,
                "action_dim": ACTION_DIM,
                "max_delta_pos_m": self.data.scaling.max_delta_pos_m,
                "max_delta_rot_rad": self.data.scaling.max_delta_rot_rad,
                "train_demos": self.data.train.iter().map(|d| &d.name).collect::<Vec<_>>(),
                "valid_demos": self.data.valid.iter().map(|d| &d.name).collect::<Vec<_>>(),
                "train_windows": self.windows.len(),
                "obs_normalization": false,
                "sequence_padding": "robomimic SequenceDataset pad_seq_length: windows start at every step, steps past a demo's end repeat its last frame",
            },
            "resumed_at_step": self.step,
            "git_commit": self.git_commit,
            "deployment": checkpoint::DEPLOYMENT_RULE,
            "version": env!("CARGO_PKG_VERSION"),
        })
    }

    /// Trains up to `config.steps` in `out`: `config.json` at the start, `log.jsonl` lines every
    /// `log_every` steps and at checkpoints, `ckpt_<step>.safetensors` (+ `.json`,
    /// `.optim.safetensors`) every `ckpt_every` steps and at the end, `last.safetensors` (+
    /// sidecar) beside them. `progress` is called after every step.
    pub fn run(
        &mut self,
        out: &Path,
        mut progress: impl FnMut(&Progress),
    ) -> Result<Summary, Error> {
        let io = |path: &Path, source| Error::Io {
            path: path.to_owned(),
            source,
        };
        std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
        let cfg_path = out.join("config.json");
        let mut text = serde_json::to_vec_pretty(&self.run_config()).unwrap_or_default();
        text.push(b'\n');
        std::fs::write(&cfg_path, text).map_err(|e| io(&cfg_path, e))?;
        let log_path = out.join("log.jsonl");
        let mut log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path)
            .map_err(|e| io(&log_path, e))?;
        let start = Instant::now();
        let first = self.step;
        let mut last_ckpt = out.join("last.safetensors");
        let mut last_train = f64::NAN;
        let mut last_valid = None;
        while self.step < self.config.steps {
            let loss = self.train_step()?;
            let done = self.step - first;
            let secs = start.elapsed().as_secs_f64();
            progress(&Progress {
                step: self.step,
                steps: self.config.steps,
                loss,
                seq_per_s: (done as usize * self.config.batch) as f64 / secs.max(1e-9),
            });
            let is_ckpt =
                self.step.is_multiple_of(self.config.ckpt_every) || self.step == self.config.steps;
            if is_ckpt || self.step.is_multiple_of(self.config.log_every) {
                let train_loss = self.acc.0 / self.acc.1.max(1) as f64;
                self.acc = (0.0, 0);
                last_train = train_loss;
                let valid_loss = if is_ckpt { self.valid_loss()? } else { None };
                let rec = LossRecord {
                    step: self.step,
                    train_loss,
                    valid_loss,
                };
                let line = serde_json::json!({
                    "step": rec.step,
                    "train_loss": rec.train_loss,
                    "valid_loss": rec.valid_loss,
                    "checkpoint": is_ckpt,
                    "seq_per_s": (done as usize * self.config.batch) as f64 / secs.max(1e-9),
                    "elapsed_s": secs,
                });
                writeln!(log, "{line}").map_err(|e| io(&log_path, e))?;
                if is_ckpt {
                    last_valid = valid_loss;
                    self.losses.push(rec);
                    let path = out.join(format!("ckpt_{}.safetensors", self.step));
                    self.save(&path)?;
                    self.save(&out.join("last.safetensors"))?;
                    last_ckpt = path;
                }
            }
        }
        let wall_s = start.elapsed().as_secs_f64();
        let best_valid_step = self
            .losses
            .iter()
            .filter_map(|r| r.valid_loss.map(|v| (r.step, v)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(s, _)| s);
        Ok(Summary {
            steps: self.step,
            train_loss: last_train,
            valid_loss: last_valid,
            best_valid_step,
            last_checkpoint: last_ckpt,
            seq_per_s: ((self.step - first) as usize * self.config.batch) as f64 / wall_s.max(1e-9),
            wall_s,
        })
    }
}
