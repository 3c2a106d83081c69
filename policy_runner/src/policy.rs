//! A trained policy at deployment: robomimic's `BC_RNN_GMM.get_action` on one observation at a
//! time, in plain Rust on one thread (matrix–vector products; no candle graph, no thread pool).

use std::path::Path;

use crate::checkpoint::{self, CheckpointMeta};
use crate::lstm::cell;
use crate::model::ModelConfig;
use crate::rng::{Rng, STREAM_POLICY};
use crate::{Error, ACTION_DIM};

struct Layer {
    /// [W_ih | W_hh], row-major, 4H × (in + H).
    w: Vec<f32>,
    /// b_ih + b_hh.
    b: Vec<f32>,
    input: usize,
}

/// A checkpoint loaded for deployment.
///
/// [`Policy::act`] does what robomimic's `get_action` does at evaluation: the LSTM state is
/// reset to zero every `seq_len` (10) steps (and by [`Policy::reset`]), the mixture component
/// is sampled from the mixture weights (our seeded generator, [`Policy::set_seed`]) and the
/// action is that component's tanh mean plus `eval_std` (1e-4, `low_noise_eval`) times a
/// standard normal draw, clipped to [−1, 1].
pub struct Policy {
    meta: CheckpointMeta,
    cfg: ModelConfig,
    layers: Vec<Layer>,
    /// [mean weights; logit weights], row-major, (K·A + K) × H.
    head_w: Vec<f32>,
    head_b: Vec<f32>,
    h: Vec<Vec<f32>>,
    c: Vec<Vec<f32>>,
    counter: u64,
    rng: Rng,
    // Scratch.
    x: Vec<f32>,
    pre: Vec<f32>,
    gates: Vec<f32>,
    tc: Vec<f32>,
    out: Vec<f32>,
}

impl std::fmt::Debug for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Policy")
            .field("task", &self.meta.task)
            .field("step", &self.meta.step)
            .field("model", &self.cfg)
            .finish()
    }
}

/// Row-major `w` (rows × x.len()) times `x`, plus `b`, into `out`.
fn matvec(w: &[f32], x: &[f32], b: &[f32], out: &mut [f32]) {
    let n = x.len();
    for (r, o) in out.iter_mut().enumerate() {
        let row = &w[r * n..(r + 1) * n];
        let mut acc = [0.0f32; 16];
        let mut rc = row.chunks_exact(16);
        let mut xc = x.chunks_exact(16);
        for (a, v) in (&mut rc).zip(&mut xc) {
            for k in 0..16 {
                acc[k] += a[k] * v[k];
            }
        }
        let mut s: f32 = rc
            .remainder()
            .iter()
            .zip(xc.remainder())
            .map(|(a, v)| a * v)
            .sum();
        s += acc.iter().sum::<f32>();
        *o = s + b[r];
    }
}

impl Policy {
    /// Loads `checkpoint` (`.safetensors`) and its JSON sidecar, checked against each other
    /// (every tensor present with the shape the sidecar's model needs, finite values, the
    /// observation keys adding up to the model's input).
    pub fn load(checkpoint: &Path) -> Result<Policy, Error> {
        let (meta, params) = checkpoint::load(checkpoint)?;
        let cfg = meta.model.clone();
        let hsz = cfg.hidden;
        let get = |name: &str| -> &[f32] {
            let i = params
                .names
                .iter()
                .position(|n| n == name)
                .unwrap_or_default();
            &params.data[i]
        };
        let mut layers = Vec::with_capacity(cfg.layers);
        for l in 0..cfg.layers {
            let input = if l == 0 { cfg.input_dim() } else { hsz };
            let wih = get(&format!("rnn.weight_ih_l{l}"));
            let whh = get(&format!("rnn.weight_hh_l{l}"));
            let mut w = Vec::with_capacity(4 * hsz * (input + hsz));
            for r in 0..4 * hsz {
                w.extend_from_slice(&wih[r * input..(r + 1) * input]);
                w.extend_from_slice(&whh[r * hsz..(r + 1) * hsz]);
            }
            let b = get(&format!("rnn.bias_ih_l{l}"))
                .iter()
                .zip(get(&format!("rnn.bias_hh_l{l}")))
                .map(|(a, b)| a + b)
                .collect();
            layers.push(Layer { w, b, input });
        }
        let mut head_w = get("decoder.mean.weight").to_vec();
        head_w.extend_from_slice(get("decoder.logits.weight"));
        let mut head_b = get("decoder.mean.bias").to_vec();
        head_b.extend_from_slice(get("decoder.logits.bias"));
        let max_in = cfg.input_dim().max(hsz) + hsz;
        let seed = meta.seed;
        Ok(Policy {
            h: vec![vec![0.0; hsz]; cfg.layers],
            c: vec![vec![0.0; hsz]; cfg.layers],
            counter: 0,
            rng: Rng::new(seed, STREAM_POLICY),
            x: Vec::with_capacity(max_in),
            pre: vec![0.0; 4 * hsz],
            gates: vec![0.0; 4 * hsz],
            tc: vec![0.0; hsz],
            out: vec![0.0; head_b.len()],
            head_w,
            head_b,
            layers,
            cfg,
            meta,
        })
    }

    /// The checkpoint's sidecar (task, observation keys, action scaling, step, losses, ...).
    pub fn meta(&self) -> &CheckpointMeta {
        &self.meta
    }

    /// Length of the flat observation [`Policy::act`] takes.
    pub fn obs_dim(&self) -> usize {
        self.cfg.obs_dim
    }

    /// Start of a segment: zero LSTM state, step counter 0.
    pub fn reset(&mut self) {
        for v in self.h.iter_mut().chain(self.c.iter_mut()) {
            v.fill(0.0);
        }
        self.counter = 0;
    }

    /// Seeds the component and noise draws (by default the checkpoint's seed).
    pub fn set_seed(&mut self, seed: u64) {
        self.rng = Rng::new(seed, STREAM_POLICY);
    }

    /// The action for `obs` (the keys of [`CheckpointMeta::obs_keys`] concatenated in order):
    /// 6-D OSC delta scaled to [−1, 1] (× `max_delta_pos_m` / `max_delta_rot_rad` per step) and
    /// the gripper (−1 open, +1 close). A wrong length or a non-finite value is an error.
    pub fn act(&mut self, obs: &[f32]) -> Result<[f32; ACTION_DIM], Error> {
        let d = self.distribution(obs)?;
        Ok(self.sample(&d))
    }

    /// robomimic's draw from `d` (the mixture of this step, [`Policy::distribution`]): a
    /// component by the weights, its mean plus `eval_std` noise, clipped; held components as
    /// they are.
    pub fn sample(&mut self, d: &ActionDistribution) -> [f32; ACTION_DIM] {
        let mut u = self.rng.uniform_f64();
        let mut mode = d.weights.len() - 1;
        for (i, &w) in d.weights.iter().enumerate() {
            if u < f64::from(w) {
                mode = i;
                break;
            }
            u -= f64::from(w);
        }
        let mut action = [0.0f32; ACTION_DIM];
        for (j, out) in action.iter_mut().enumerate() {
            let noise = (self.cfg.eval_std * self.rng.normal()) as f32;
            *out = match self.cfg.constant_actions.get(j) {
                Some(Some(v)) => *v,
                _ => (d.means[mode][j] + noise).clamp(-1.0, 1.0),
            };
        }
        action
    }

    /// One step of the policy without the draw: the mixture for `obs` (advances the LSTM state
    /// and the step counter exactly as [`Policy::act`] does).
    pub fn distribution(&mut self, obs: &[f32]) -> Result<ActionDistribution, Error> {
        if obs.len() != self.cfg.obs_dim {
            return Err(Error::BadObs {
                key: "obs".into(),
                reason: format!(
                    "length {} (the checkpoint's keys need {})",
                    obs.len(),
                    self.cfg.obs_dim
                ),
            });
        }
        if let Some(i) = obs.iter().position(|x| !x.is_finite()) {
            return Err(Error::BadObs {
                key: "obs".into(),
                reason: format!("value {i} is {}", obs[i]),
            });
        }
        if self.counter.is_multiple_of(self.cfg.seq_len as u64) {
            for v in self.h.iter_mut().chain(self.c.iter_mut()) {
                v.fill(0.0);
            }
        }
        self.counter += 1;
        let hsz = self.cfg.hidden;
        for l in 0..self.layers.len() {
            self.x.clear();
            if l == 0 {
                self.cfg.features_into(obs, &mut self.x);
            } else {
                self.x.extend_from_slice(&self.h[l - 1]);
            }
            self.x.extend_from_slice(&self.h[l]);
            let layer = &self.layers[l];
            debug_assert_eq!(self.x.len(), layer.input + hsz);
            matvec(&layer.w, &self.x, &layer.b, &mut self.pre);
            cell(
                &self.pre,
                &mut self.gates,
                &mut self.c[l],
                &mut self.tc,
                &mut self.h[l],
            );
        }
        let top = &self.h[self.layers.len() - 1];
        matvec(&self.head_w, top, &self.head_b, &mut self.out);
        let (k, a) = (self.cfg.modes, self.cfg.action_dim);
        let logits = &self.out[k * a..];
        let m = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let e: Vec<f64> = logits.iter().map(|&l| f64::from(l - m).exp()).collect();
        let total: f64 = e.iter().sum();
        let means = (0..k)
            .map(|i| {
                let mut mean = [0.0f32; ACTION_DIM];
                for (j, v) in mean.iter_mut().enumerate() {
                    *v = match self.cfg.constant_actions.get(j) {
                        Some(Some(c)) => *c,
                        _ => self.out[i * a + j].tanh() * self.cfg.action_scale_of(j),
                    };
                }
                mean
            })
            .collect();
        Ok(ActionDistribution {
            means,
            weights: e.iter().map(|&x| (x / total) as f32).collect(),
        })
    }
}

/// The policy's mixture at one step.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionDistribution {
    /// Each mode's mean action, in the exporter's units (tanh times the checkpoint's
    /// `action_scale`: in [−1, 1]).
    pub means: Vec<[f32; ACTION_DIM]>,
    /// Mixture weights (softmax of the logits).
    pub weights: Vec<f32>,
}

impl ActionDistribution {
    /// The mixture's expectation of action component `j` (the weights times the means).
    pub fn expected(&self, j: usize) -> f32 {
        self.weights
            .iter()
            .zip(&self.means)
            .map(|(w, m)| w * m[j])
            .sum()
    }

    /// The mean of the heaviest component.
    pub fn most_likely(&self) -> [f32; ACTION_DIM] {
        let best = self
            .weights
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        self.means[best]
    }
}
