//! Synthetic training data in the exporter's real format (`bags::npz::NpzWriter`).
#![allow(dead_code, missing_docs)]

use std::path::{Path, PathBuf};

use bags::npz::NpzWriter;
use policy_runner::data::Dataset;
use policy_runner::model::ModelConfig;
use policy_runner::train::TrainConfig;

/// How to spoil the synthetic file.
#[derive(Default, Clone)]
pub struct Spec {
    pub demos: usize,
    pub valid: usize,
    pub steps: usize,
    pub objects: usize,
    pub task: String,
    /// Demo whose key is skipped.
    pub skip_key: Option<(usize, String)>,
    /// (demo, key, row, value) written over one value.
    pub poke: Option<(usize, String, usize, f64)>,
    /// (demo, key, dim) with another dimension.
    pub dim_of: Option<(usize, String, usize)>,
    /// Action columns (7).
    pub action_cols: usize,
    /// Fixture joints on these demos.
    pub fixture: Vec<usize>,
    pub no_attributes: bool,
    pub no_valid_mask: bool,
    /// (column, value): that action column holds the value in every sample.
    pub constant_actions: Vec<(usize, f32)>,
}

impl Spec {
    pub fn new(demos: usize) -> Spec {
        Spec {
            demos,
            valid: 1,
            steps: 12,
            objects: 1,
            task: "square".into(),
            action_cols: 7,
            ..Default::default()
        }
    }
}

/// A demo's values: a smooth path; actions are a function of the observation, so they can be
/// learned.
fn values(spec: &Spec, d: usize, key: &str, dim: usize) -> Vec<f64> {
    let mut v = Vec::with_capacity(spec.steps * dim);
    for t in 0..spec.steps {
        let s = t as f64 / spec.steps as f64 + 0.1 * d as f64;
        for j in 0..dim {
            let x = match key {
                "robot0_eef_quat" if j == 3 => 1.0,
                "robot0_eef_quat" => 0.0,
                _ => (s * (j as f64 + 1.0)).sin() * 0.5,
            };
            v.push(x);
        }
    }
    v
}

pub fn write(path: &Path, spec: &Spec) {
    let mut w = NpzWriter::create(path).unwrap();
    let mut names = Vec::new();
    for d in 0..spec.demos {
        let g = format!("data/demo_{d}");
        let n = spec.steps;
        let pos = values(spec, d, "robot0_eef_pos", 3);
        let cols = spec.action_cols;
        let mut acts = Vec::with_capacity(n * cols);
        for t in 0..n {
            for j in 0..cols {
                let a = if j == 6 {
                    if pos[t * 3] > 0.0 {
                        1.0
                    } else {
                        -1.0
                    }
                } else {
                    (pos[t * 3 + j % 3] * 1.5).clamp(-1.0, 1.0)
                };
                let a = spec
                    .constant_actions
                    .iter()
                    .find(|(c, _)| *c == j)
                    .map_or(a as f32, |(_, v)| *v);
                acts.push(a);
            }
        }
        if let Some((dd, key, row, val)) = &spec.poke {
            if *dd == d && key == "actions" {
                acts[row * cols] = *val as f32;
            }
        }
        w.add_f32(&format!("{g}/actions"), &[n, cols], &acts)
            .unwrap();
        let mut keys: Vec<(&str, usize)> = vec![
            ("robot0_eef_pos", 3),
            ("robot0_eef_quat", 4),
            ("robot0_gripper_qpos", 2),
            ("object", 7 * spec.objects),
            ("robot0_joint_pos", 7),
        ];
        if spec.fixture.contains(&d) {
            keys.push(("fixture_joint_pos", 1));
        }
        for (key, mut dim) in keys {
            if spec
                .skip_key
                .as_ref()
                .is_some_and(|(dd, k)| *dd == d && k == key)
            {
                continue;
            }
            if let Some((dd, k, other)) = &spec.dim_of {
                if *dd == d && k == key {
                    dim = *other;
                }
            }
            let mut v = values(spec, d, key, dim);
            if let Some((dd, k, row, val)) = &spec.poke {
                if *dd == d && k == key {
                    v[row * dim] = *val;
                }
            }
            w.add_f64(&format!("{g}/obs/{key}"), &[n, dim], &v).unwrap();
            w.add_f64(&format!("{g}/next_obs/{key}"), &[n, dim], &v)
                .unwrap();
        }
        w.add_u8(
            &format!("{g}/obs/agentview_image"),
            &[n, 2, 2, 3],
            &vec![7u8; n * 12],
        )
        .unwrap();
        names.push(format!("demo_{d}"));
    }
    let split = spec.demos - spec.valid.min(spec.demos);
    w.add_strings("mask/train", &names[..split]).unwrap();
    if !spec.no_valid_mask {
        w.add_strings("mask/valid", &names[split..]).unwrap();
    }
    if !spec.no_attributes {
        let attrs = serde_json::json!({
            "data": {"total": spec.demos * spec.steps, "env_args": bags::export::env_args(&spec.task)},
        });
        w.add_file("attributes.json", &serde_json::to_vec(&attrs).unwrap())
            .unwrap();
    }
    w.finish().unwrap();
}

pub fn write_tmp(dir: &Path, name: &str, spec: &Spec) -> PathBuf {
    let p = dir.join(name);
    write(&p, spec);
    p
}

pub fn load(dir: &Path, spec: &Spec) -> Dataset {
    let p = write_tmp(dir, "demos.npz", spec);
    Dataset::load(&p, "square").unwrap()
}

pub fn tiny_model(obs_dim: usize) -> ModelConfig {
    ModelConfig {
        hidden: 8,
        layers: 2,
        modes: 2,
        seq_len: 4,
        ..ModelConfig::robomimic(obs_dim)
    }
}

pub fn tiny_train(seed: u64, steps: u64) -> TrainConfig {
    TrainConfig {
        steps,
        batch: 6,
        ckpt_every: 3,
        log_every: 1,
        ..TrainConfig::new(seed)
    }
}
