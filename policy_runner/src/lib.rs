//! Learned policies deployed inside the TAMP-gated loop: robomimic's BC-RNN-GMM (v0.3.0,
//! low-dim, as the HITL-TAMP paper trained it) on candle's CPU backend.
//!
//! - [`data`]: the training data `hitl_bags export` writes (`.npz`), checked and flattened into
//!   the fixed observation order ([`OBS_KEY_ORDER`]).
//! - [`model`]: the network (a stacked LSTM and a GMM head), its parameters and seeded
//!   initialisation, the training loss.
//! - [`train`]: the trainer (Adam, shuffled padded windows, checkpoints with a JSON sidecar).
//! - [`Policy`]: a checkpoint loaded for deployment, one action per control step.
//!
//! No DDS here: the `policy_runner` node (binary, feature `node`) wraps [`Policy`].

pub mod checkpoint;
pub mod data;
mod lstm;
pub mod model;
pub mod npz;
mod policy;
pub mod rng;
pub mod train;

use std::collections::BTreeMap;
use std::path::PathBuf;

pub use checkpoint::{CheckpointMeta, LossRecord};
pub use policy::{ActionDistribution, Policy};

/// The observation keys a policy may use, in the order they are concatenated. The last,
/// `fixture_joint_pos`, is used only when every demo of the data has it.
pub const OBS_KEY_ORDER: [&str; 5] = [
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "object",
    "fixture_joint_pos",
];

/// Dimension of an action: the 6-D OSC end-effector delta and the gripper.
pub const ACTION_DIM: usize = 7;

/// Errors of the library. Each names the field (member, key, tensor) at fault.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A file cannot be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The `.npz` archive or one of its members cannot be read.
    #[error("npz member `{member}`: {reason}")]
    Npz {
        /// The member (the file for errors of the archive itself).
        member: String,
        /// What is wrong.
        reason: String,
    },
    /// The training data is unusable.
    #[error("training data, `{field}`: {reason}")]
    Data {
        /// The member or attribute at fault.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A checkpoint (safetensors file or its JSON sidecar) is unusable or does not match.
    #[error("checkpoint {path}, `{field}`: {reason}")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// The tensor or sidecar field at fault.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The checkpoint was trained for another task.
    #[error("checkpoint task `{checkpoint}` does not match the task `{expected}`")]
    TaskMismatch {
        /// The checkpoint's task.
        checkpoint: String,
        /// The task asked for.
        expected: String,
    },
    /// The checkpoint's observation keys differ from those expected.
    #[error("observation key {index}: the checkpoint has `{checkpoint}`, expected `{expected}`")]
    ObsKeyMismatch {
        /// Position in the observation order.
        index: usize,
        /// The checkpoint's key and dimension (`name[dim]`, or `none`).
        checkpoint: String,
        /// The expected key and dimension.
        expected: String,
    },
    /// An observation key is missing from the values given.
    #[error("observation `{key}` is missing")]
    MissingObs {
        /// The key.
        key: String,
    },
    /// An observation has the wrong dimension or a non-finite value.
    #[error("observation `{key}`: {reason}")]
    BadObs {
        /// The key (or `obs` for the flat vector).
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A configuration value is out of range.
    #[error("configuration `{field}`: {reason}")]
    Config {
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// candle failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

/// One observation key and its dimension.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ObsKey {
    /// The key (an exported `obs/<key>` member).
    pub name: String,
    /// Its dimension.
    pub dim: usize,
}

impl ObsKey {
    /// A key.
    pub fn new(name: &str, dim: usize) -> ObsKey {
        ObsKey {
            name: name.to_owned(),
            dim,
        }
    }
}

/// The observation keys of a task with `objects` objects (7 values each: position,
/// quaternion) and `fixture_joints` fixture joint values (0: no `fixture_joint_pos` key).
pub fn standard_obs_keys(objects: usize, fixture_joints: usize) -> Vec<ObsKey> {
    let mut keys = vec![
        ObsKey::new("robot0_eef_pos", 3),
        ObsKey::new("robot0_eef_quat", 4),
        ObsKey::new("robot0_gripper_qpos", 2),
        ObsKey::new("object", 7 * objects),
    ];
    if fixture_joints > 0 {
        keys.push(ObsKey::new("fixture_joint_pos", fixture_joints));
    }
    keys
}

/// Offsets in the flat observation of `keys` of its quaternions (x, y, z, w): a 4-value key
/// whose name ends in `_quat` (`robot0_eef_quat`), and the last 4 of each 7 of `object` (an
/// object's position, then its quaternion). For [`model::ModelConfig::rot6d_at`].
pub fn quaternion_offsets(keys: &[ObsKey]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut at = 0;
    for k in keys {
        if k.name.ends_with("_quat") && k.dim == 4 {
            out.push(at);
        } else if k.name == "object" && k.dim % 7 == 0 {
            out.extend((0..k.dim / 7).map(|i| at + 7 * i + 3));
        }
        at += k.dim;
    }
    out
}

/// Offsets in the flat observation of `keys` of its poses (a position, then its quaternion):
/// the end effector's (`robot0_eef_pos` followed by `robot0_eef_quat`) and each object's (each
/// 7 of `object`). For [`model::ModelConfig::relative_at`].
pub fn pose_offsets(keys: &[ObsKey]) -> Vec<usize> {
    let mut out = Vec::new();
    let mut at = 0;
    for (i, k) in keys.iter().enumerate() {
        let next_is_quat = keys
            .get(i + 1)
            .is_some_and(|n| n.name == "robot0_eef_quat" && n.dim == 4);
        if k.name == "robot0_eef_pos" && k.dim == 3 && next_is_quat {
            out.push(at);
        } else if k.name == "object" && k.dim % 7 == 0 {
            out.extend((0..k.dim / 7).map(|i| at + 7 * i));
        }
        at += k.dim;
    }
    out
}

/// Concatenates `values` in the order of `keys` into the flat observation a [`Policy`] takes.
/// A missing key, a wrong dimension or a non-finite value is an error naming the key; keys
/// that are not in `keys` are ignored.
pub fn flatten_obs(
    keys: &[ObsKey],
    values: &BTreeMap<String, Vec<f64>>,
) -> Result<Vec<f32>, Error> {
    let mut out = Vec::with_capacity(keys.iter().map(|k| k.dim).sum());
    for k in keys {
        let v = values.get(&k.name).ok_or_else(|| Error::MissingObs {
            key: k.name.clone(),
        })?;
        if v.len() != k.dim {
            return Err(Error::BadObs {
                key: k.name.clone(),
                reason: format!("dimension {} (expected {})", v.len(), k.dim),
            });
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(Error::BadObs {
                key: k.name.clone(),
                reason: format!("value {i} is {}", v[i]),
            });
        }
        out.extend(v.iter().map(|&x| x as f32));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flatten_obs_in_key_order_and_names_bad_keys() {
        let keys = standard_obs_keys(1, 0);
        let mut v = BTreeMap::new();
        v.insert("object".to_string(), vec![7.0; 7]);
        v.insert("robot0_eef_pos".to_string(), vec![1.0, 2.0, 3.0]);
        v.insert("robot0_eef_quat".to_string(), vec![0.0, 0.0, 0.0, 1.0]);
        let e = flatten_obs(&keys, &v).unwrap_err();
        assert!(e.to_string().contains("robot0_gripper_qpos"), "{e}");
        v.insert("robot0_gripper_qpos".to_string(), vec![0.04]);
        let e = flatten_obs(&keys, &v).unwrap_err();
        assert!(
            e.to_string().contains("robot0_gripper_qpos") && e.to_string().contains("dimension 1")
        );
        v.insert("robot0_gripper_qpos".to_string(), vec![0.04, -0.04]);
        v.insert("robot0_joint_pos".to_string(), vec![0.0; 7]);
        let f = flatten_obs(&keys, &v).unwrap();
        assert_eq!(f.len(), 16);
        assert_eq!(&f[..3], &[1.0, 2.0, 3.0]);
        assert_eq!(f[9..], [7.0; 7]);
        v.insert("object".to_string(), vec![f64::NAN; 7]);
        assert!(flatten_obs(&keys, &v)
            .unwrap_err()
            .to_string()
            .contains("object"));
    }
}
