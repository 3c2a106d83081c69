//! The training data: the `.npz` that `hitl_bags export` writes (see `bags/README.md`,
//! "Training-data export"), checked member by member and flattened into the observation order
//! [`crate::OBS_KEY_ORDER`].
//!
//! Used members: `attributes.json` (`data.env_args`, a JSON text with `env_name` = the task and
//! `env_kwargs.max_delta_pos_m` / `max_delta_rot_rad`, the action scaling), `mask/train` and
//! `mask/valid` (demo names, byte or unicode strings), and per demo `data/<demo>/actions`
//! (N×7) and `data/<demo>/obs/<key>` (N×d). Images and `robot0_joint_pos` are never used.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use crate::npz::{NpyData, Npz};
use crate::{Error, ObsKey, ACTION_DIM, OBS_KEY_ORDER};

/// How exported actions map to end-effector motion (from `env_args.env_kwargs`).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActionScaling {
    /// End-effector displacement per step that action 1 means, m.
    pub max_delta_pos_m: f64,
    /// End-effector rotation per step that action 1 means, rad.
    pub max_delta_rot_rad: f64,
}

/// One demo, flattened.
#[derive(Debug, Clone, PartialEq)]
pub struct Demo {
    /// Its name (`demo_N`).
    pub name: String,
    /// Number of steps.
    pub len: usize,
    /// Observations, `len` × obs_dim, row-major.
    pub obs: Vec<f32>,
    /// Actions, `len` × 7, row-major.
    pub actions: Vec<f32>,
}

/// A leading sample whose end-effector action is below this in every one of its six components
/// (exported units: 1e-3 of 0.05 m and of 0.5 rad per step) and whose gripper equals the first
/// sample's is idle (see [`Demo::trim_idle_start`]).
pub const IDLE_ACTION: f32 = 1e-3;

impl Demo {
    /// Drops the leading idle samples ([`IDLE_ACTION`]): the operator's reaction time after the
    /// hand-off, when the arm waits at the state the policy starts from (`policy_runner train
    /// --trim-idle-start`; measured worse on Square, see the README). Keeps at least two
    /// samples; returns how many were dropped.
    pub fn trim_idle_start(&mut self) -> usize {
        if self.len < 3 {
            return 0;
        }
        let obs_dim = self.obs.len() / self.len;
        let gripper0 = self.actions[ACTION_DIM - 1];
        let idle = (0..self.len - 2)
            .take_while(|&t| {
                let a = &self.actions[t * ACTION_DIM..(t + 1) * ACTION_DIM];
                a[..ACTION_DIM - 1].iter().all(|x| x.abs() < IDLE_ACTION)
                    && a[ACTION_DIM - 1] == gripper0
            })
            .count();
        self.obs.drain(..idle * obs_dim);
        self.actions.drain(..idle * ACTION_DIM);
        self.len -= idle;
        idle
    }
}

/// A loaded, checked training data file.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The file.
    pub path: PathBuf,
    /// SHA-256 of the file (hex).
    pub sha256: String,
    /// The task (`env_name`).
    pub task: String,
    /// Observation keys, in order.
    pub obs_keys: Vec<ObsKey>,
    /// Action scaling.
    pub scaling: ActionScaling,
    /// Training demos (`mask/train`).
    pub train: Vec<Demo>,
    /// Validation demos (`mask/valid`), possibly none.
    pub valid: Vec<Demo>,
}

fn data_err(field: impl Into<String>, reason: impl Into<String>) -> Error {
    Error::Data {
        field: field.into(),
        reason: reason.into(),
    }
}

/// SHA-256 of `bytes`, hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl Dataset {
    /// Reads and checks `path` for `task`.
    pub fn load(path: &Path, task: &str) -> Result<Dataset, Error> {
        let io = |source| Error::Io {
            path: path.to_owned(),
            source,
        };
        // The hash streams the file; the archive reads only the members used (never images).
        let mut hasher = Sha256::new();
        let mut f = std::fs::File::open(path).map_err(io)?;
        std::io::copy(&mut f, &mut hasher).map_err(io)?;
        let npz = Npz::open(path)?;
        let mut d = Dataset::from_npz(&npz, task)?;
        d.path = path.to_owned();
        d.sha256 = hasher
            .finalize()
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        Ok(d)
    }

    /// Checks and flattens the members of an `.npz` for `task` (`path` and `sha256` empty).
    pub fn from_npz(npz: &Npz, task: &str) -> Result<Dataset, Error> {
        let attrs = npz
            .bytes("attributes.json")?
            .ok_or_else(|| data_err("attributes.json", "missing"))?;
        let attrs: serde_json::Value = serde_json::from_slice(&attrs)
            .map_err(|e| data_err("attributes.json", format!("not JSON: {e}")))?;
        let env_args = attrs
            .get("data")
            .and_then(|d| d.get("env_args"))
            .ok_or_else(|| data_err("attributes.json: data.env_args", "missing"))?;
        // The exporters store env_args as a JSON text (an HDF5 string attribute); accept an
        // object too.
        let env_args: serde_json::Value = match env_args {
            serde_json::Value::String(s) => serde_json::from_str(s).map_err(|e| {
                data_err("attributes.json: data.env_args", format!("not JSON: {e}"))
            })?,
            v => v.clone(),
        };
        let env_name = env_args
            .get("env_name")
            .and_then(|v| v.as_str())
            .ok_or_else(|| data_err("attributes.json: data.env_args.env_name", "missing"))?;
        if env_name != task {
            return Err(data_err(
                "attributes.json: data.env_args.env_name",
                format!("the data is for task `{env_name}`, training was asked for `{task}`"),
            ));
        }
        let scale = |key: &str| -> Result<f64, Error> {
            let field = format!("attributes.json: data.env_args.env_kwargs.{key}");
            let v = env_args
                .get("env_kwargs")
                .and_then(|k| k.get(key))
                .and_then(serde_json::Value::as_f64)
                .ok_or_else(|| data_err(&field, "missing"))?;
            if !(v.is_finite() && v > 0.0) {
                return Err(data_err(&field, format!("{v} is not a positive number")));
            }
            Ok(v)
        };
        let scaling = ActionScaling {
            max_delta_pos_m: scale("max_delta_pos_m")?,
            max_delta_rot_rad: scale("max_delta_rot_rad")?,
        };
        let names = |mask: &str| -> Result<Vec<String>, Error> {
            let a = npz.array(mask)?.ok_or_else(|| data_err(mask, "missing"))?;
            match &a.data {
                NpyData::Str(s) => Ok(s.clone()),
                d => Err(data_err(
                    mask,
                    format!("{} array, expected strings", d.type_name()),
                )),
            }
        };
        let train_names = names("mask/train")?;
        let valid_names = names("mask/valid")?;
        if train_names.is_empty() {
            return Err(data_err("mask/train", "no training demos"));
        }
        let all: Vec<&String> = train_names.iter().chain(&valid_names).collect();
        // The keys: the four required ones, and fixture_joint_pos when the demos have it.
        let obs_member = |demo: &str, key: &str| format!("data/{demo}/obs/{key}");
        let with_fixture = all
            .iter()
            .filter(|d| npz.contains(&obs_member(d, OBS_KEY_ORDER[4])))
            .count();
        if with_fixture != 0 && with_fixture != all.len() {
            let missing = all
                .iter()
                .find(|d| !npz.contains(&obs_member(d, OBS_KEY_ORDER[4])))
                .map(|d| obs_member(d, OBS_KEY_ORDER[4]))
                .unwrap_or_default();
            return Err(data_err(
                missing,
                format!(
                    "missing, while {with_fixture} of {} demos have it (inconsistent demos)",
                    all.len()
                ),
            ));
        }
        let key_names: Vec<&str> = if with_fixture == 0 {
            OBS_KEY_ORDER[..4].to_vec()
        } else {
            OBS_KEY_ORDER.to_vec()
        };
        // Dimensions from the first demo, checked against every other.
        let mut obs_keys: Vec<ObsKey> = Vec::new();
        let mut demos = Vec::with_capacity(all.len());
        for (di, demo) in all.iter().enumerate() {
            let act_member = format!("data/{demo}/actions");
            let a = npz
                .array(&act_member)?
                .ok_or_else(|| data_err(&act_member, "missing"))?;
            let actions = a.to_f64().ok_or_else(|| {
                data_err(
                    &act_member,
                    format!("{} array, expected floats", a.data.type_name()),
                )
            })?;
            if a.shape.len() != 2 || a.shape[1] != ACTION_DIM {
                return Err(data_err(
                    &act_member,
                    format!("shape {:?}, expected N×{ACTION_DIM}", a.shape),
                ));
            }
            let len = a.shape[0];
            if len == 0 {
                return Err(data_err(&act_member, "no steps"));
            }
            check_finite(&act_member, &actions, ACTION_DIM)?;
            let mut parts: Vec<Vec<f64>> = Vec::with_capacity(key_names.len());
            for (ki, key) in key_names.iter().enumerate() {
                let member = obs_member(demo, key);
                let o = npz
                    .array(&member)?
                    .ok_or_else(|| data_err(&member, "missing"))?;
                let v = o.to_f64().ok_or_else(|| {
                    data_err(
                        &member,
                        format!("{} array, expected floats", o.data.type_name()),
                    )
                })?;
                let dim = match o.shape.as_slice() {
                    [n, d] if *n == len => *d,
                    [n] if *n == len => 1,
                    s => {
                        return Err(data_err(
                            &member,
                            format!("shape {s:?}, expected {len}×d ({act_member} has {len} steps)"),
                        ))
                    }
                };
                let expected = match *key {
                    "robot0_eef_pos" => Some(3),
                    "robot0_eef_quat" => Some(4),
                    "robot0_gripper_qpos" => Some(2),
                    _ => None,
                };
                if di == 0 {
                    if let Some(e) = expected.filter(|&e| e != dim) {
                        return Err(data_err(&member, format!("dimension {dim}, expected {e}")));
                    }
                    if *key == "object" && (dim == 0 || dim % 7 != 0) {
                        return Err(data_err(
                            &member,
                            format!(
                                "dimension {dim}, expected 7 per object (position, quaternion)"
                            ),
                        ));
                    }
                    if dim == 0 {
                        return Err(data_err(&member, "dimension 0"));
                    }
                    obs_keys.push(ObsKey::new(key, dim));
                } else if obs_keys[ki].dim != dim {
                    return Err(data_err(
                        &member,
                        format!(
                            "dimension {dim}, while {} has {} (inconsistent demos)",
                            obs_member(all[0], key),
                            obs_keys[ki].dim
                        ),
                    ));
                }
                check_finite(&member, &v, dim)?;
                parts.push(v);
            }
            let obs_dim: usize = obs_keys.iter().map(|k| k.dim).sum();
            let mut obs = Vec::with_capacity(len * obs_dim);
            for t in 0..len {
                for (p, k) in parts.iter().zip(&obs_keys) {
                    obs.extend(p[t * k.dim..(t + 1) * k.dim].iter().map(|&x| x as f32));
                }
            }
            demos.push(Demo {
                name: (*demo).clone(),
                len,
                obs,
                actions: actions.iter().map(|&x| x as f32).collect(),
            });
        }
        let valid = demos.split_off(train_names.len());
        Ok(Dataset {
            path: PathBuf::new(),
            sha256: String::new(),
            task: task.to_owned(),
            obs_keys,
            scaling,
            train: demos,
            valid,
        })
    }

    /// The flat observation dimension.
    pub fn obs_dim(&self) -> usize {
        self.obs_keys.iter().map(|k| k.dim).sum()
    }

    /// Per action component, its mean over the training samples where their standard
    /// deviation is at most `max_std` (exported units), else `None`. The scripted operator
    /// hardly rotates about x and y: those components vary by 1e-5 of their range.
    pub fn constant_actions(&self, max_std: f64) -> Vec<Option<f32>> {
        (0..ACTION_DIM)
            .map(|j| {
                let (mut n, mut sum, mut sq) = (0.0f64, 0.0f64, 0.0f64);
                for d in &self.train {
                    for &v in d.actions.iter().skip(j).step_by(ACTION_DIM) {
                        n += 1.0;
                        sum += f64::from(v);
                        sq += f64::from(v) * f64::from(v);
                    }
                }
                if n == 0.0 {
                    return None;
                }
                let mean = sum / n;
                let std = (sq / n - mean * mean).max(0.0).sqrt();
                (std <= max_std).then_some(mean as f32)
            })
            .collect()
    }

    /// [`Demo::trim_idle_start`] on every demo (train and valid); returns the samples dropped.
    pub fn trim_idle_starts(&mut self) -> usize {
        self.train
            .iter_mut()
            .chain(self.valid.iter_mut())
            .map(Demo::trim_idle_start)
            .sum()
    }
}

fn check_finite(member: &str, v: &[f64], dim: usize) -> Result<(), Error> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(data_err(
            member,
            format!(
                "non-finite value {} at row {}, column {}",
                v[i],
                i / dim,
                i % dim
            ),
        )),
    }
}

/// A training window: a demo and its first step. robomimic's `SequenceDataset` with
/// `pad_seq_length`: one window per step of every demo, the steps past the end repeat the last
/// frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Index of the demo.
    pub demo: u32,
    /// First step.
    pub start: u32,
}

/// Every window of `demos`, in order.
pub fn windows(demos: &[Demo]) -> Vec<Window> {
    demos
        .iter()
        .enumerate()
        .flat_map(|(d, demo)| {
            (0..demo.len).map(move |s| Window {
                demo: d as u32,
                start: s as u32,
            })
        })
        .collect()
}

/// A batch, time-major: row `t * batch + b` is step `t` of window `b`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    /// Windows in the batch.
    pub batch: usize,
    /// Steps per window.
    pub seq_len: usize,
    /// Observations, (seq_len · batch) × obs_dim.
    pub obs: Vec<f32>,
    /// Actions, (seq_len · batch) × 7.
    pub actions: Vec<f32>,
}

/// The batch of `windows`, `seq_len` steps each, padded past a demo's end with its last frame.
pub fn make_batch(demos: &[Demo], windows: &[Window], seq_len: usize, obs_dim: usize) -> Batch {
    let b = windows.len();
    let mut obs = vec![0.0f32; seq_len * b * obs_dim];
    let mut actions = vec![0.0f32; seq_len * b * ACTION_DIM];
    for (bi, w) in windows.iter().enumerate() {
        let demo = &demos[w.demo as usize];
        for t in 0..seq_len {
            let s = (w.start as usize + t).min(demo.len - 1);
            let row = t * b + bi;
            obs[row * obs_dim..(row + 1) * obs_dim]
                .copy_from_slice(&demo.obs[s * obs_dim..(s + 1) * obs_dim]);
            actions[row * ACTION_DIM..(row + 1) * ACTION_DIM]
                .copy_from_slice(&demo.actions[s * ACTION_DIM..(s + 1) * ACTION_DIM]);
        }
    }
    Batch {
        batch: b,
        seq_len,
        obs,
        actions,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn idle_start_is_trimmed_to_the_first_motion_or_gripper_change() {
        let still = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let down = [0.0, 0.0, -0.2, 0.0, 0.0, 0.0, 1.0];
        let mut d = Demo {
            name: "demo_0".into(),
            len: 5,
            obs: (0..10).map(|x| x as f32).collect(),
            actions: [still, still, down, still, down].concat(),
        };
        assert_eq!(d.trim_idle_start(), 2);
        assert_eq!((d.len, d.obs.len(), d.actions.len()), (3, 6, 21));
        assert_eq!(d.obs[0], 4.0, "the observations move with their actions");
        assert_eq!(d.actions[..7], down);
        // A gripper change is not idle (the still sample before it is); a demo that never
        // moves keeps two samples.
        let open = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0];
        let mut g = Demo {
            name: "demo_1".into(),
            len: 4,
            obs: vec![0.0; 4],
            actions: [still, open, open, open].concat(),
        };
        assert_eq!(g.trim_idle_start(), 1);
        assert_eq!(g.actions[..7], open);
        let mut idle = Demo {
            name: "demo_2".into(),
            len: 4,
            obs: vec![0.0; 4],
            actions: [still, still, still, still].concat(),
        };
        assert_eq!(idle.trim_idle_start(), 2);
        assert_eq!(idle.len, 2);
    }

    #[test]
    fn windows_pad_with_the_last_frame() {
        let demo = Demo {
            name: "demo_0".into(),
            len: 3,
            obs: vec![0.0, 1.0, 2.0],
            actions: (0..21).map(|x| x as f32).collect(),
        };
        let demos = [demo];
        let w = windows(&demos);
        assert_eq!(w.len(), 3);
        let b = make_batch(&demos, &w[1..], 4, 1);
        // Time-major: t0: starts 1, 2; t1: 2, 2; t2: 2, 2 ...
        assert_eq!(b.obs, vec![1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0]);
        assert_eq!(b.actions[..7], [7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0]);
        assert_eq!(b.actions[7..14], [14.0, 15.0, 16.0, 17.0, 18.0, 19.0, 20.0]);
    }
}
