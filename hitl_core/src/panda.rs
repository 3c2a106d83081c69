//! The Franka Emika Panda description shipped with this crate (`urdf/panda.urdf`,
//! `urdf/panda.srdf`, generated from `data/panda_facts.json` by `scripts/gen_panda_urdf.py`).
//! Nothing here is Panda-specific code: these are the files, embedded, and the names in them.

use crate::chain::KinematicChain;
use crate::collision::{CollisionError, RobotCollisionModel, SphereModelOptions};
use crate::model::{KinematicsError, ModelError, RobotModel};
use crate::srdf::{Srdf, SrdfError};

/// The Panda URDF text.
pub const URDF: &str = include_str!("../urdf/panda.urdf");
/// The Panda SRDF text (groups `panda_arm` and `hand`, states `ready`, `open`, `close`,
/// disabled collision pairs).
pub const SRDF: &str = include_str!("../urdf/panda.srdf");
/// The robot's base link.
pub const BASE_LINK: &str = "panda_link0";
/// The flange (link 8, 0.107 m beyond joint 7's frame).
pub const FLANGE_LINK: &str = "panda_link8";
/// The hand link.
pub const HAND_LINK: &str = "panda_hand";
/// The tool centre point between the fingertips (hand + 0.1034 m along z).
pub const TCP_LINK: &str = "panda_hand_tcp";
/// The fingers, which may touch a held object.
pub const FINGER_LINKS: [&str; 2] = ["panda_leftfinger", "panda_rightfinger"];
/// The 7 arm joints, base to flange (the `panda_arm` group's order).
pub const ARM_JOINTS: [&str; 7] = [
    "panda_joint1",
    "panda_joint2",
    "panda_joint3",
    "panda_joint4",
    "panda_joint5",
    "panda_joint6",
    "panda_joint7",
];
/// Every actuated joint as `joint_states` lists them: the 7 arm joints, then both fingers
/// (`panda_finger_joint2` mimics `panda_finger_joint1`).
pub const JOINTS: [&str; 9] = [
    ARM_JOINTS[0],
    ARM_JOINTS[1],
    ARM_JOINTS[2],
    ARM_JOINTS[3],
    ARM_JOINTS[4],
    ARM_JOINTS[5],
    ARM_JOINTS[6],
    "panda_finger_joint1",
    "panda_finger_joint2",
];
/// The arm's planning group in the SRDF.
pub const ARM_GROUP: &str = "panda_arm";
/// The "ready" arm configuration `[0, −π/4, 0, −3π/4, 0, π/2, π/4]`.
pub const READY: [f64; 7] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// Joint acceleration limits of the 7 arm joints, rad/s² (libfranka `kMaxJointAcceleration`,
/// Panda/FER values; URDF 1.0 has no place for them).
pub const ACCELERATION_LIMITS_RAD_PER_S2: [f64; 7] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
/// Joint jerk limits of the 7 arm joints, rad/s³ (libfranka `kMaxJointJerk`).
pub const JERK_LIMITS_RAD_PER_S3: [f64; 7] =
    [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];

/// Errors loading the embedded description (they indicate a broken build, but are reported,
/// not panicked on).
#[derive(Debug, thiserror::Error)]
pub enum PandaError {
    /// The URDF is invalid.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The SRDF is invalid.
    #[error(transparent)]
    Srdf(#[from] SrdfError),
    /// The chain could not be built.
    #[error(transparent)]
    Kinematics(#[from] KinematicsError),
    /// The collision model could not be built.
    #[error(transparent)]
    Collision(#[from] CollisionError),
}

/// The Panda's kinematic model, SRDF, arm chain (base → TCP) and collision model.
#[derive(Debug, Clone)]
pub struct Panda {
    /// The kinematic tree (9 DoF: 7 arm joints, then `panda_finger_joint1`; finger 2 mimics 1).
    pub model: RobotModel,
    /// The semantic description.
    pub srdf: Srdf,
    /// `panda_link0` → `panda_hand_tcp`.
    pub arm: KinematicChain,
    /// Spheres and allowed pairs.
    pub collision: RobotCollisionModel,
}

impl Panda {
    /// Loads the embedded description.
    pub fn load() -> Result<Self, PandaError> {
        let model = RobotModel::from_urdf_str(URDF)?;
        let srdf = Srdf::parse(SRDF)?;
        srdf.validate(&model)?;
        let arm = KinematicChain::new(&model, BASE_LINK, TCP_LINK)?;
        let collision =
            RobotCollisionModel::from_srdf(model.clone(), &srdf, &SphereModelOptions::default())?;
        Ok(Self {
            model,
            srdf,
            arm,
            collision,
        })
    }

    /// A full robot configuration from 7 arm joint values and a finger opening (metres per
    /// finger, 0 … 0.04).
    pub fn configuration(&self, arm: &[f64], finger_m: f64) -> Result<Vec<f64>, KinematicsError> {
        let mut q = vec![0.0; self.model.dof()];
        self.arm.to_robot_config(arm, &mut q)?;
        let f = self
            .model
            .dof_index("panda_finger_joint1")
            .ok_or(KinematicsError::UnknownLink("panda_finger_joint1".into()))?;
        q[f] = finger_m;
        Ok(q)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_name_lists_match_the_urdf() {
        let panda = Panda::load().unwrap();
        let dofs: Vec<&str> = panda.model.dof_names().collect();
        assert_eq!(&dofs[..7], &ARM_JOINTS[..], "arm joints in URDF order");
        assert_eq!(dofs[7], JOINTS[7], "the driven finger joint");
        assert!(
            URDF.contains(&format!("<joint name=\"{}\"", JOINTS[8])),
            "the mimic finger joint is in the URDF"
        );
    }
}
