//! The network: robomimic's BC-RNN-GMM (`RNNGMMActorNetwork`, v0.3.0) for flat low-dim
//! observations. A stack of LSTM layers (torch's equations, gate order i, f, g, o, two bias
//! vectors) over the observation, no MLP after it, and a GMM head: per mode a mean (tanh), a
//! scale (softplus + `min_std`) and a mixture logit. Loss: −mean log-likelihood of the actions
//! over every step of every window.
//!
//! Parameters are named as in torch with robomimic's `policy.nets.` prefixes and inner `.nets`
//! dropped: `rnn.weight_ih_l{k}`, `rnn.weight_hh_l{k}`, `rnn.bias_ih_l{k}`, `rnn.bias_hh_l{k}`,
//! `decoder.{mean,scale,logits}.{weight,bias}`.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor, D};

use crate::lstm::LstmSeq;
use crate::rng::{Rng, STREAM_INIT};
use crate::{Error, ACTION_DIM};

/// The model's sizes.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelConfig {
    /// Flat observation dimension.
    pub obs_dim: usize,
    /// Action dimension (7).
    pub action_dim: usize,
    /// LSTM hidden size (robomimic: 400).
    pub hidden: usize,
    /// LSTM layers (2).
    pub layers: usize,
    /// GMM modes (5).
    pub modes: usize,
    /// Training window and deployment reset period, steps (10).
    pub seq_len: usize,
    /// Added to the softplus scales in training (1e-4).
    pub min_std: f64,
    /// The fixed scale at deployment (robomimic's `low_noise_eval`: 1e-4).
    pub eval_std: f64,
    /// Action components that were exactly constant over the training data, with their value
    /// (empty, or one entry per action component). They are left out of the loss and emitted
    /// as that value: a Gaussian fitted to a constant has its scale driven to `min_std`, and
    /// the log-likelihood's gradient then swamps the other components' (decision 0011).
    #[serde(default)]
    pub constant_actions: Vec<Option<f32>>,
    /// Offsets in the flat observation of quaternions (x, y, z, w) that the network sees as
    /// the first two columns of their rotation matrix (6 values, the same for q and −q, and
    /// continuous where a quaternion's sign flips; decision 0013). Empty: the observation as
    /// it is (robomimic's low-dim input).
    #[serde(default)]
    pub rot6d_at: Vec<usize>,
    /// Offsets in the flat observation of poses (a position x, y, z and then its quaternion
    /// x, y, z, w: the end effector's, each object's) whose relative positions the network also
    /// sees: for each ordered pair (a, b) of them, a's position in b's frame, R_bᵀ (p_a − p_b),
    /// appended after the observation (robosuite's `{obj}_to_robot0_eef_pos`, mimicgen's
    /// `pod_pos_rel_pod_holder`; decision 0014). Empty: none (robomimic's low-dim input).
    #[serde(default)]
    pub relative_at: Vec<usize>,
    /// Per network input (after `rot6d_at`): the training data's mean, subtracted before the
    /// LSTM (empty: no normalization, robomimic's low-dim default; decision 0013).
    #[serde(default)]
    pub obs_mean: Vec<f32>,
    /// Per network input: the training data's standard deviation plus 1e-3 (robomimic's
    /// tolerance), divided by after the mean (empty with `obs_mean`).
    #[serde(default)]
    pub obs_std: Vec<f32>,
    /// Per action component: the factor the network's action is multiplied by (the model's
    /// tanh means live in [−1, 1] of `action / action_scale`; decision 0014). Empty: 1 for
    /// every component (robomimic's: the exporter's scaling as it is).
    #[serde(default)]
    pub action_scale: Vec<f32>,
}

impl ModelConfig {
    /// robomimic's low-dim BC-RNN-GMM for `obs_dim`: hidden 400, 2 layers, 5 modes, length 10.
    pub fn robomimic(obs_dim: usize) -> ModelConfig {
        ModelConfig {
            obs_dim,
            action_dim: ACTION_DIM,
            hidden: 400,
            layers: 2,
            modes: 5,
            seq_len: 10,
            min_std: 1e-4,
            eval_std: 1e-4,
            constant_actions: Vec::new(),
            rot6d_at: Vec::new(),
            relative_at: Vec::new(),
            obs_mean: Vec::new(),
            obs_std: Vec::new(),
            action_scale: Vec::new(),
        }
    }

    /// The network's input size: `obs_dim`, 2 more per quaternion in `rot6d_at`, 3 per ordered
    /// pair of `relative_at`.
    pub fn input_dim(&self) -> usize {
        let n = self.relative_at.len();
        self.obs_dim + 2 * self.rot6d_at.len() + 3 * n * n.saturating_sub(1)
    }

    /// Appends the network's input for one flat observation `obs` (`obs_dim` values) to `out`:
    /// `obs` with each quaternion of `rot6d_at` replaced by its rotation matrix's first two
    /// columns (the quaternion normalized first; a zero one gives the identity's), then the
    /// relative positions of `relative_at` (pairs (a, b) in order, a's index major), then, with
    /// `obs_mean`, each value less its mean over its standard deviation.
    pub fn features_into(&self, obs: &[f32], out: &mut Vec<f32>) {
        let start = out.len();
        let mut from = 0;
        for &at in &self.rot6d_at {
            out.extend_from_slice(&obs[from..at]);
            out.extend_from_slice(&rot6d(&obs[at..at + 4]));
            from = at + 4;
        }
        out.extend_from_slice(&obs[from..self.obs_dim]);
        for &a in &self.relative_at {
            for &b in &self.relative_at {
                if a != b {
                    out.extend_from_slice(&position_in_frame(
                        &obs[a..a + 3],
                        &obs[b..b + 3],
                        &obs[b + 3..b + 7],
                    ));
                }
            }
        }
        if !self.obs_mean.is_empty() {
            for ((x, m), s) in out[start..]
                .iter_mut()
                .zip(&self.obs_mean)
                .zip(&self.obs_std)
            {
                *x = (*x - m) / s;
            }
        }
    }

    /// The factor of action component `j` ([`ModelConfig::action_scale`]; 1 without one).
    pub fn action_scale_of(&self, j: usize) -> f32 {
        self.action_scale.get(j).copied().unwrap_or(1.0)
    }

    /// 1 for each action component in the loss, 0 for the constant ones.
    pub fn action_mask(&self) -> Vec<f32> {
        (0..self.action_dim)
            .map(|j| match self.constant_actions.get(j) {
                Some(Some(_)) => 0.0,
                _ => 1.0,
            })
            .collect()
    }

    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field: &str, reason: &str| {
            Err(Error::Config {
                field: field.into(),
                reason: reason.into(),
            })
        };
        if self.obs_dim == 0 {
            return bad("obs_dim", "must be positive");
        }
        if self.action_dim != ACTION_DIM {
            return bad("action_dim", "must be 7");
        }
        if self.hidden == 0 || self.layers == 0 || self.modes == 0 || self.seq_len == 0 {
            return bad("hidden/layers/modes/seq_len", "must be positive");
        }
        if !(self.min_std >= 0.0 && self.eval_std > 0.0) {
            return bad("min_std/eval_std", "must be non-negative / positive");
        }
        if self.obs_mean.len() != self.obs_std.len()
            || !(self.obs_mean.is_empty() || self.obs_mean.len() == self.input_dim())
        {
            return bad(
                "obs_mean/obs_std",
                "must both be empty or have one value per network input",
            );
        }
        if self.obs_mean.iter().any(|v| !v.is_finite())
            || self.obs_std.iter().any(|v| !(v.is_finite() && *v > 0.0))
        {
            return bad(
                "obs_mean/obs_std",
                "means must be finite, deviations finite and positive",
            );
        }
        let mut end = 0;
        for &at in &self.rot6d_at {
            if at < end || at + 4 > self.obs_dim {
                return bad(
                    "rot6d_at",
                    "offsets must increase by at least 4 and leave 4 values before obs_dim",
                );
            }
            end = at + 4;
        }
        if self.relative_at.len() == 1
            || self.relative_at.iter().any(|&at| at + 7 > self.obs_dim)
            || self.relative_at.windows(2).any(|w| w[1] <= w[0])
        {
            return bad(
                "relative_at",
                "must be empty or at least two increasing offsets, each with 7 values before obs_dim",
            );
        }
        if !(self.action_scale.is_empty() || self.action_scale.len() == self.action_dim)
            || self
                .action_scale
                .iter()
                .any(|v| !(v.is_finite() && *v > 0.0 && *v <= 1.0))
        {
            return bad(
                "action_scale",
                "must be empty or one factor in (0, 1] per action component",
            );
        }
        if !self.constant_actions.is_empty() {
            if self.constant_actions.len() != self.action_dim {
                return bad(
                    "constant_actions",
                    "must be empty or have one entry per action",
                );
            }
            if self
                .constant_actions
                .iter()
                .flatten()
                .any(|v| !v.is_finite())
            {
                return bad("constant_actions", "values must be finite");
            }
        }
        Ok(())
    }

    /// Names and shapes of the parameters, in their fixed order.
    pub fn param_specs(&self) -> Vec<(String, Vec<usize>)> {
        let (h, k, a) = (self.hidden, self.modes, self.action_dim);
        let mut v = Vec::new();
        for l in 0..self.layers {
            let input = if l == 0 { self.input_dim() } else { h };
            v.push((format!("rnn.weight_ih_l{l}"), vec![4 * h, input]));
            v.push((format!("rnn.weight_hh_l{l}"), vec![4 * h, h]));
            v.push((format!("rnn.bias_ih_l{l}"), vec![4 * h]));
            v.push((format!("rnn.bias_hh_l{l}"), vec![4 * h]));
        }
        for (name, out) in [("mean", k * a), ("scale", k * a), ("logits", k)] {
            v.push((format!("decoder.{name}.weight"), vec![out, h]));
            v.push((format!("decoder.{name}.bias"), vec![out]));
        }
        v
    }

    /// Number of parameters.
    pub fn param_count(&self) -> usize {
        self.param_specs()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }
}

/// The first two columns of the rotation matrix of the quaternion `q` (x, y, z, w), column by
/// column; `q` is normalized (a zero or non-finite one gives the identity's columns).
pub fn rot6d(q: &[f32]) -> [f32; 6] {
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt();
    if !(n > 0.0 && n.is_finite()) {
        return [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    }
    let (x, y, z, w) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y + w * z),
        2.0 * (x * z - w * y),
        2.0 * (x * y - w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z + w * x),
    ]
}

/// The position `p` in the frame at `origin` turned by the quaternion `q` (x, y, z, w):
/// R(q)ᵀ (p − origin); `q` is normalized (a zero or non-finite one is the identity).
pub fn position_in_frame(p: &[f32], origin: &[f32], q: &[f32]) -> [f32; 3] {
    let d = [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
    let c = rot6d(q);
    // The third column is the cross product of the first two.
    let c3 = [
        c[1] * c[5] - c[2] * c[4],
        c[2] * c[3] - c[0] * c[5],
        c[0] * c[4] - c[1] * c[3],
    ];
    let dot = |col: &[f32]| col[0] * d[0] + col[1] * d[1] + col[2] * d[2];
    [dot(&c[0..3]), dot(&c[3..6]), dot(&c3)]
}

/// The parameters, as flat `f32` vectors in [`ModelConfig::param_specs`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    /// Names.
    pub names: Vec<String>,
    /// Shapes.
    pub shapes: Vec<Vec<usize>>,
    /// Values.
    pub data: Vec<Vec<f32>>,
}

impl Params {
    /// torch's default initialisation from our seeded generator: LSTM weights and biases
    /// U(−1/√H, 1/√H); linear weights and biases U(−1/√fan_in, 1/√fan_in).
    pub fn init(cfg: &ModelConfig, seed: u64) -> Params {
        let mut rng = Rng::new(seed, STREAM_INIT);
        let specs = cfg.param_specs();
        let mut data = Vec::with_capacity(specs.len());
        for (_, shape) in &specs {
            // torch's LSTM bound is 1/√H; the decoder's fan-in is the hidden size too.
            let bound = 1.0 / (cfg.hidden as f32).sqrt();
            let n: usize = shape.iter().product();
            data.push(
                (0..n)
                    .map(|_| (2.0 * rng.uniform_f32() - 1.0) * bound)
                    .collect(),
            );
        }
        Params {
            names: specs.iter().map(|s| s.0.clone()).collect(),
            shapes: specs.into_iter().map(|s| s.1).collect(),
            data,
        }
    }

    /// The parameters as candle tensors.
    pub fn tensors(&self) -> Result<Vec<Tensor>, Error> {
        self.shapes
            .iter()
            .zip(&self.data)
            .map(|(s, d)| Ok(Tensor::from_slice(d, s.as_slice(), &Device::Cpu)?))
            .collect()
    }

    /// The parameters by name (for safetensors).
    pub fn tensor_map(&self) -> Result<HashMap<String, Tensor>, Error> {
        Ok(self.names.iter().cloned().zip(self.tensors()?).collect())
    }

    /// Takes the parameters of `cfg` from `map`: a missing tensor, a wrong shape or dtype is an
    /// error naming the tensor (the `Err` holds the name and the reason).
    pub fn from_map(
        cfg: &ModelConfig,
        map: &HashMap<String, Tensor>,
    ) -> Result<Params, (String, String)> {
        let specs = cfg.param_specs();
        let mut data = Vec::with_capacity(specs.len());
        for (name, shape) in &specs {
            let t = map
                .get(name)
                .ok_or_else(|| (name.clone(), "missing".to_string()))?;
            if t.dims() != shape.as_slice() {
                return Err((
                    name.clone(),
                    format!("shape {:?}, the sidecar's model needs {shape:?}", t.dims()),
                ));
            }
            if t.dtype() != DType::F32 {
                return Err((name.clone(), format!("dtype {:?}, expected F32", t.dtype())));
            }
            let v = t
                .flatten_all()
                .and_then(|t| t.to_vec1::<f32>())
                .map_err(|e| (name.clone(), e.to_string()))?;
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err((name.clone(), format!("non-finite value at {i}")));
            }
            data.push(v);
        }
        if let Some(extra) = map.keys().find(|k| !specs.iter().any(|(n, _)| n == *k)) {
            return Err((extra.clone(), "not a parameter of this model".into()));
        }
        Ok(Params {
            names: specs.iter().map(|s| s.0.clone()).collect(),
            shapes: specs.into_iter().map(|s| s.1).collect(),
            data,
        })
    }
}

/// Index of a parameter in [`ModelConfig::param_specs`] order.
struct Ix;
impl Ix {
    fn w_ih(l: usize) -> usize {
        4 * l
    }
    fn w_hh(l: usize) -> usize {
        4 * l + 1
    }
    fn b_ih(l: usize) -> usize {
        4 * l + 2
    }
    fn b_hh(l: usize) -> usize {
        4 * l + 3
    }
    fn head(cfg: &ModelConfig, i: usize) -> usize {
        4 * cfg.layers + i
    }
}

fn linear(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    x.matmul(&w.t()?)?.broadcast_add(b)
}

fn softplus(x: &Tensor) -> candle_core::Result<Tensor> {
    // max(x, 0) + log(1 + exp(−|x|)).
    x.relu()? + x.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?
}

fn log_sum_exp(x: &Tensor) -> candle_core::Result<Tensor> {
    let m = x.max_keepdim(D::Minus1)?.detach();
    x.broadcast_sub(&m)?
        .exp()?
        .sum_keepdim(D::Minus1)?
        .log()?
        .add(&m)?
        .squeeze(D::Minus1)
}

/// The LSTM stack over a time-major batch: `obs` ((T·B) × obs_dim) → last layer's hidden
/// states ((T·B) × H), from zero state. `p` in [`ModelConfig::param_specs`] order (tensors or
/// candle `Var`s).
pub fn rnn_forward(
    cfg: &ModelConfig,
    p: &[Tensor],
    obs: &Tensor,
    t: usize,
    b: usize,
) -> Result<Tensor, Error> {
    let mut x = obs.clone();
    for l in 0..cfg.layers {
        let bias = (&p[Ix::b_ih(l)] + &p[Ix::b_hh(l)])?;
        let xw = x.matmul(&p[Ix::w_ih(l)].t()?)?;
        x = xw.apply_op3(&p[Ix::w_hh(l)], &bias, LstmSeq::new(t, b, cfg.hidden))?;
    }
    Ok(x)
}

/// The GMM head's raw outputs for hidden states `h` (N × H): means (N × K × A, tanh), training
/// scales (N × K × A, softplus + min_std) and mixture logits (N × K).
pub fn gmm_head(
    cfg: &ModelConfig,
    p: &[Tensor],
    h: &Tensor,
) -> Result<(Tensor, Tensor, Tensor), Error> {
    let n = h.dim(0)?;
    let (k, a) = (cfg.modes, cfg.action_dim);
    let mean = linear(h, &p[Ix::head(cfg, 0)], &p[Ix::head(cfg, 1)])?
        .tanh()?
        .reshape((n, k, a))?;
    let scale = softplus(&linear(h, &p[Ix::head(cfg, 2)], &p[Ix::head(cfg, 3)])?)?
        .affine(1.0, cfg.min_std)?
        .reshape((n, k, a))?;
    let logits = linear(h, &p[Ix::head(cfg, 4)], &p[Ix::head(cfg, 5)])?;
    Ok((mean, scale, logits))
}

/// −mean log-likelihood of `actions` (N × A) under the mixture of diagonal Gaussians
/// (robomimic: `MixtureSameFamily(Categorical(logits), Independent(Normal(mean, scale), 1))`),
/// over the action components whose `mask` entry is 1 (all of them without a mask).
pub fn gmm_nll(
    mean: &Tensor,
    scale: &Tensor,
    logits: &Tensor,
    actions: &Tensor,
    mask: Option<&[f32]>,
) -> Result<Tensor, Error> {
    let (n, _k, a) = mean.dims3()?;
    let act = actions.reshape((n, 1, a))?;
    let z = act.broadcast_sub(mean)?.div(scale)?;
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    let per_dim = ((z.sqr()? * -0.5)? - scale.log()?)?.affine(1.0, -half_log_2pi)?;
    let per_dim = match mask {
        Some(m) if m.iter().any(|&x| x != 1.0) => {
            let m = Tensor::from_slice(m, (1, 1, a), mean.device())?;
            per_dim.broadcast_mul(&m)?
        }
        _ => per_dim,
    };
    let log_n = per_dim.sum(D::Minus1)?;
    let log_mix = logits.broadcast_sub(&log_sum_exp(logits)?.unsqueeze(1)?)?;
    let lp = log_sum_exp(&(log_mix + log_n)?)?;
    Ok(lp.mean_all()?.neg()?)
}

/// The training loss of a time-major batch (`obs` (T·B) × obs_dim, `actions` (T·B) × 7).
pub fn loss(
    cfg: &ModelConfig,
    p: &[Tensor],
    obs: &Tensor,
    actions: &Tensor,
    t: usize,
    b: usize,
) -> Result<Tensor, Error> {
    let h = rnn_forward(cfg, p, obs, t, b)?;
    let (mean, scale, logits) = gmm_head(cfg, p, &h)?;
    let mask = cfg.action_mask();
    gmm_nll(&mean, &scale, &logits, actions, Some(&mask))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Var;

    fn tiny() -> ModelConfig {
        ModelConfig {
            obs_dim: 5,
            hidden: 6,
            layers: 2,
            modes: 3,
            seq_len: 4,
            ..ModelConfig::robomimic(5)
        }
    }

    #[test]
    fn rot6d_is_the_rotation_matrix_columns_and_the_same_for_minus_q() {
        let close = |a: [f32; 6], b: [f32; 6]| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-6);
        assert!(close(
            rot6d(&[0.0, 0.0, 0.0, 1.0]),
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        ));
        // A quarter turn about z: x goes to y, y to -x.
        let s = std::f32::consts::FRAC_1_SQRT_2;
        assert!(close(
            rot6d(&[0.0, 0.0, s, s]),
            [0.0, 1.0, 0.0, -1.0, 0.0, 0.0]
        ));
        // A half turn about x (a hand pointing down): y goes to -y.
        assert!(close(
            rot6d(&[1.0, 0.0, 0.0, 0.0]),
            [1.0, 0.0, 0.0, 0.0, -1.0, 0.0]
        ));
        let q = [0.3, -0.5, 0.1, 0.8];
        assert!(close(rot6d(&q), rot6d(&q.map(|v: f32| -v))));
        // Not normalized: the same rotation.
        assert!(close(rot6d(&q), rot6d(&q.map(|v: f32| 3.0 * v))));
        assert!(close(rot6d(&[0.0; 4]), rot6d(&[0.0, 0.0, 0.0, 1.0])));

        let cfg = ModelConfig {
            rot6d_at: vec![1, 6],
            ..ModelConfig::robomimic(11)
        };
        cfg.validate().unwrap();
        assert_eq!(cfg.input_dim(), 15);
        let obs: Vec<f32> = vec![9.0, 0.0, 0.0, 0.0, 1.0, 7.0, 1.0, 0.0, 0.0, 0.0, 5.0];
        let mut x = vec![-1.0];
        cfg.features_into(&obs, &mut x);
        assert_eq!(
            x,
            [-1.0, 9.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 7.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 5.0]
        );
        // Normalized: (x - mean) / std per network input.
        let norm = ModelConfig {
            obs_mean: vec![1.0; 15],
            obs_std: vec![2.0; 15],
            ..cfg.clone()
        };
        norm.validate().unwrap();
        let mut y = Vec::new();
        norm.features_into(&obs, &mut y);
        assert_eq!(
            y,
            x[1..].iter().map(|v| (v - 1.0) / 2.0).collect::<Vec<_>>()
        );
        for (mean, std) in [
            (vec![0.0; 14], vec![1.0; 14]),
            (vec![0.0; 15], vec![0.0; 15]),
        ] {
            let e = ModelConfig {
                obs_mean: mean,
                obs_std: std,
                ..cfg.clone()
            }
            .validate()
            .unwrap_err();
            assert!(e.to_string().contains("obs_mean/obs_std"), "{e}");
        }
        for bad in [vec![1, 4], vec![8], vec![6, 1]] {
            let e = ModelConfig {
                rot6d_at: bad,
                ..cfg.clone()
            }
            .validate()
            .unwrap_err();
            assert!(e.to_string().contains("rot6d_at"), "{e}");
        }
    }

    #[test]
    fn relative_positions_are_each_pose_in_each_others_frame() {
        let s = std::f32::consts::FRAC_1_SQRT_2;
        // Pose A at the origin, unturned; pose B at (1, 0, 0), a quarter turn about z; then
        // one more value that is no pose.
        let obs = [
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, s, s, 4.0,
        ];
        let cfg = ModelConfig {
            relative_at: vec![0, 7],
            ..ModelConfig::robomimic(15)
        };
        cfg.validate().unwrap();
        assert_eq!(cfg.input_dim(), 21);
        let mut x = Vec::new();
        cfg.features_into(&obs, &mut x);
        assert_eq!(&x[..15], &obs);
        let close = |a: &[f32], b: &[f32]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        // A in B's frame first: (-1, 0, 0) in the world is, in B's frame (B's x is the world's
        // y, B's y the world's -x), (0, 1, 0). Then B in A's frame: (1, 0, 0).
        assert!(close(&x[15..18], &[0.0, 1.0, 0.0]), "{x:?}");
        assert!(close(&x[18..21], &[1.0, 0.0, 0.0]), "{x:?}");
        let three = ModelConfig {
            relative_at: vec![0, 7, 14],
            ..ModelConfig::robomimic(21)
        };
        assert_eq!(three.input_dim(), 21 + 18);
        for bad in [vec![0], vec![7, 0], vec![0, 9]] {
            let e = ModelConfig {
                relative_at: bad,
                ..cfg.clone()
            }
            .validate()
            .unwrap_err();
            assert!(e.to_string().contains("relative_at"), "{e}");
        }
    }

    /// The same LSTM with candle's autograd over plain ops (the reference for the custom op).
    fn reference_rnn(cfg: &ModelConfig, p: &[Tensor], obs: &Tensor, t: usize, b: usize) -> Tensor {
        let hsz = cfg.hidden;
        let mut x: Vec<Tensor> = (0..t).map(|s| obs.narrow(0, s * b, b).unwrap()).collect();
        for l in 0..cfg.layers {
            let mut h = Tensor::zeros((b, hsz), DType::F32, &Device::Cpu).unwrap();
            let mut c = h.clone();
            let mut out = Vec::new();
            for xs in &x {
                let g = (linear(xs, &p[Ix::w_ih(l)], &p[Ix::b_ih(l)]).unwrap()
                    + linear(&h, &p[Ix::w_hh(l)], &p[Ix::b_hh(l)]).unwrap())
                .unwrap();
                let gs = g.chunk(4, 1).unwrap();
                let i = candle_nn::ops::sigmoid(&gs[0]).unwrap();
                let f = candle_nn::ops::sigmoid(&gs[1]).unwrap();
                let gg = gs[2].tanh().unwrap();
                let o = candle_nn::ops::sigmoid(&gs[3]).unwrap();
                c = ((f * &c).unwrap() + (i * gg).unwrap()).unwrap();
                h = (o * c.tanh().unwrap()).unwrap();
                out.push(h.clone());
            }
            x = out;
        }
        Tensor::cat(&x, 0).unwrap()
    }

    #[test]
    fn custom_lstm_matches_autograd_reference_in_value_and_gradient() {
        let cfg = tiny();
        let params = Params::init(&cfg, 3);
        let vars: Vec<Var> = params
            .tensors()
            .unwrap()
            .iter()
            .map(|t| Var::from_tensor(t).unwrap())
            .collect();
        let p: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
        let (t, b) = (4, 3);
        let mut rng = Rng::new(1, 5);
        let obs: Vec<f32> = (0..t * b * cfg.obs_dim)
            .map(|_| rng.uniform_f32() * 2.0 - 1.0)
            .collect();
        let obs = Tensor::from_vec(obs, (t * b, cfg.obs_dim), &Device::Cpu).unwrap();
        let w: Vec<f32> = (0..t * b * cfg.hidden).map(|_| rng.uniform_f32()).collect();
        let w = Tensor::from_vec(w, (t * b, cfg.hidden), &Device::Cpu).unwrap();
        let ours = rnn_forward(&cfg, &p, &obs, t, b).unwrap();
        let refr = reference_rnn(&cfg, &p, &obs, t, b);
        let diff = (&ours - &refr).unwrap().abs().unwrap().max_all().unwrap();
        assert!(diff.to_scalar::<f32>().unwrap() < 1e-6);
        let g1 = (ours * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let g2 = (refr * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for (v, name) in vars.iter().zip(&params.names).take(4 * cfg.layers) {
            let a = g1.get(v).unwrap();
            let r = g2.get(v).unwrap();
            let d = (a - r)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            let s = a
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(d <= 1e-5 * s.max(1.0), "{name}: max diff {d} (scale {s})");
        }
    }

    #[test]
    fn gmm_nll_of_one_mode_is_the_gaussian_nll() {
        let mean = Tensor::new(&[[[0.5f32, -0.5]]], &Device::Cpu).unwrap();
        let scale = Tensor::new(&[[[0.1f32, 0.2]]], &Device::Cpu).unwrap();
        let logits = Tensor::new(&[[3.0f32]], &Device::Cpu).unwrap();
        let a = Tensor::new(&[[0.6f32, -0.1]], &Device::Cpu).unwrap();
        let l = gmm_nll(&mean, &scale, &logits, &a, None)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let lp = |x: f64, m: f64, s: f64| {
            -0.5 * ((x - m) / s).powi(2) - s.ln() - 0.5 * (std::f64::consts::TAU).ln()
        };
        let expected = -(lp(0.6, 0.5, 0.1) + lp(-0.1, -0.5, 0.2));
        assert!((f64::from(l) - expected).abs() < 1e-4, "{l} vs {expected}");
    }

    #[test]
    fn a_masked_component_is_left_out_of_the_nll() {
        let mean = Tensor::new(&[[[0.5f32, -0.5]]], &Device::Cpu).unwrap();
        let scale = Tensor::new(&[[[0.1f32, 1e-4]]], &Device::Cpu).unwrap();
        let logits = Tensor::new(&[[0.0f32]], &Device::Cpu).unwrap();
        let a = Tensor::new(&[[0.6f32, 3.0]], &Device::Cpu).unwrap();
        let l = gmm_nll(&mean, &scale, &logits, &a, Some(&[1.0, 0.0]))
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let expected = 0.5 * 1.0f64 + 0.1f64.ln() + 0.5 * std::f64::consts::TAU.ln();
        assert!((f64::from(l) - expected).abs() < 1e-4, "{l} vs {expected}");
        let cfg = ModelConfig {
            constant_actions: vec![None, Some(0.0), None, None, None, None, None],
            ..ModelConfig::robomimic(3)
        };
        assert_eq!(cfg.action_mask(), vec![1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]);
        cfg.validate().unwrap();
        let bad = ModelConfig {
            constant_actions: vec![Some(0.0)],
            ..cfg
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn robomimic_parameter_count() {
        // robomimic's model for a 30-D input has 2,004,475 parameters (design notes).
        assert_eq!(ModelConfig::robomimic(30).param_count(), 2_004_475);
    }
}
