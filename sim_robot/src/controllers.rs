//! The robot's controllers, as a ros2_control Panda has them: a joint position controller
//! (`joint_position_controller`, forward-command convention), an operational-space controller
//! (`osc_controller`, end-effector twists), the gripper (`gripper_controller`), and the
//! controller manager that chooses which arm controller is active.
//!
//! Everything here is pure: the controllers turn commands and the current joint state into the
//! next joint targets for one physics substep. The physics world then moves the arm there (or
//! less far, when it would push into something static: see [`crate::world`]).
//!
//! # Conventions
//! - Joint position commands: 7 values, radians, in the arm's joint order. A command with the
//!   wrong number of values or a non-finite value is dropped ([`CommandError`]); targets outside
//!   the position limits are clamped into them. The arm moves towards the target on a straight
//!   line in joint space at the largest speed that keeps every joint within its velocity limit.
//! - OSC commands: a twist of the TCP (`panda_hand_tcp`) in the robot base frame, linear m/s
//!   first, then angular rad/s, stamped with the simulation time it was sent at. Joint velocities
//!   come from the damped pseudo-inverse of the geometric Jacobian (damping grows only near
//!   singularities), scaled down uniformly to the velocity limits and rate-limited by the
//!   acceleration limits; joints stop at their position limits. A command older than
//!   [`OscParams::stale_timeout_s`] (or none at all) is a zero twist, and the arm then comes to
//!   rest within [`OscParams::halt_time_s`] (as moveit_servo does on a stale stream).
//! - Gripper commands: one value in [−1, 1], −1 fully open … +1 closed (robomimic's
//!   convention). The value sets the finger opening target linearly
//!   (`opening = max_opening · (1 − c) / 2`); fingers move at their velocity limit.

use nalgebra::{Matrix6xX, Vector6};

/// Number of arm joints.
pub const ARM_DOF: usize = 7;

/// The controllers a ros2_control Panda of this system offers, by their ROS names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ControllerName {
    /// `joint_position_controller`: joint position targets.
    JointPosition,
    /// `osc_controller`: end-effector twists.
    Osc,
    /// `gripper_controller`: finger opening.
    Gripper,
}

impl ControllerName {
    /// Every controller.
    pub const ALL: [ControllerName; 3] = [Self::JointPosition, Self::Osc, Self::Gripper];

    /// The ROS name.
    pub const fn ros_name(self) -> &'static str {
        match self {
            Self::JointPosition => "joint_position_controller",
            Self::Osc => "osc_controller",
            Self::Gripper => "gripper_controller",
        }
    }

    /// The controller with this ROS name.
    pub fn from_ros_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|c| c.ros_name() == name)
    }

    /// Whether it commands the arm joints (the two arm controllers exclude each other).
    pub const fn is_arm(self) -> bool {
        matches!(self, Self::JointPosition | Self::Osc)
    }
}

/// Why a command was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CommandError {
    /// The command has the wrong number of values.
    #[error("{controller}: expected {expected} values, got {got}; command dropped")]
    WrongSize {
        /// The controller's ROS name.
        controller: &'static str,
        /// Values expected.
        expected: usize,
        /// Values received.
        got: usize,
    },
    /// A value is NaN or infinite.
    #[error("{controller}: value {index} is not finite ({value}); command dropped")]
    NonFinite {
        /// The controller's ROS name.
        controller: &'static str,
        /// Index of the first bad value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// The controller is not active, so its commands are ignored (as on a ros2_control robot).
    #[error("{controller} is not active; command ignored")]
    Inactive {
        /// The controller's ROS name.
        controller: &'static str,
    },
}

/// How strictly a switch request is applied (controller_manager_msgs/SwitchController).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strictness {
    /// Skip what cannot be done, do the rest.
    BestEffort,
    /// Fail the whole request if any part cannot be done.
    Strict,
    /// As `Strict` here (there are no chained controllers).
    Auto,
    /// Also deactivate the arm controller that blocks a requested activation.
    ForceAuto,
}

impl Strictness {
    /// From the message constant (1 BEST_EFFORT, 2 STRICT, 3 AUTO, 4 FORCE_AUTO); 0, the
    /// message default, means STRICT as in ros2_control.
    pub fn from_msg(value: i32) -> Option<Self> {
        match value {
            0 | 2 => Some(Self::Strict),
            1 => Some(Self::BestEffort),
            3 => Some(Self::Auto),
            4 => Some(Self::ForceAuto),
            _ => None,
        }
    }
}

/// Why a switch request failed (nothing was changed).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SwitchError {
    /// A name that is not a controller of this robot.
    #[error("unknown controller {0:?} (known: joint_position_controller, osc_controller, gripper_controller)")]
    Unknown(String),
    /// Deactivating a controller that is not active.
    #[error("{0} is not active")]
    NotActive(&'static str),
    /// Both arm controllers would be active.
    #[error("{activate} needs the arm joints, which {holder} claims; deactivate it in the same request or use FORCE_AUTO")]
    Conflict {
        /// The controller to activate.
        activate: &'static str,
        /// The active controller that holds the joints.
        holder: &'static str,
    },
}

/// Joint limits of the arm, per joint.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmLimits {
    /// Lower position limits, rad.
    pub lower_rad: [f64; ARM_DOF],
    /// Upper position limits, rad.
    pub upper_rad: [f64; ARM_DOF],
    /// Velocity limits, rad/s.
    pub velocity_rad_per_s: [f64; ARM_DOF],
    /// Acceleration limits, rad/s² (used by the OSC's rate limiter).
    pub acceleration_rad_per_s2: [f64; ARM_DOF],
}

impl ArmLimits {
    /// The limits of a hitl_core chain (7 joints) and the given acceleration limits.
    pub fn from_chain(
        chain: &hitl_core::KinematicChain,
        acceleration_rad_per_s2: [f64; ARM_DOF],
    ) -> Option<Self> {
        let arr = |v: &[f64]| -> Option<[f64; ARM_DOF]> { v.try_into().ok() };
        Some(Self {
            lower_rad: arr(chain.lower_limits())?,
            upper_rad: arr(chain.upper_limits())?,
            velocity_rad_per_s: arr(chain.velocity_limits())?,
            acceleration_rad_per_s2,
        })
    }

    fn clamp(&self, q: &mut [f64; ARM_DOF]) {
        for (i, v) in q.iter_mut().enumerate() {
            *v = v.clamp(self.lower_rad[i], self.upper_rad[i]);
        }
    }
}

/// OSC parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OscParams {
    /// A twist older than this is stale and treated as zero, s (moveit_servo's
    /// `incoming_command_timeout`; DESIGN.md says 0.1 s).
    pub stale_timeout_s: f64,
    /// Once the command is stale, the arm is at rest after at most this long, s.
    pub halt_time_s: f64,
    /// Smallest singular value of the Jacobian below which damping starts.
    pub singular_threshold: f64,
    /// Damping factor λ at an exact singularity (λ grows from 0 as σ_min falls below the
    /// threshold: λ² = λ_max² (1 − (σ_min / threshold)²)).
    pub max_damping: f64,
    /// Joints stop this far inside their position limits, rad.
    pub limit_margin_rad: f64,
}

impl Default for OscParams {
    fn default() -> Self {
        Self {
            stale_timeout_s: 0.1,
            halt_time_s: 0.05,
            singular_threshold: 0.04,
            max_damping: 0.05,
            limit_margin_rad: 0.01,
        }
    }
}

/// Joint velocities that realise `twist` at the Jacobian `jac` (6×n, linear rows first): the
/// damped least-squares solution `Jᵀ (J Jᵀ + λ² I)⁻¹ v`, computed through the SVD, with λ = 0
/// away from singularities (so the result is the exact pseudo-inverse solution there).
/// Returns the velocities and the smallest singular value.
pub fn damped_pseudo_inverse_solve(
    jac: &Matrix6xX<f64>,
    twist: &Vector6<f64>,
    params: &OscParams,
) -> (Vec<f64>, f64) {
    let n = jac.ncols();
    let svd = jac.clone().svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u.as_ref(), svd.v_t.as_ref()) else {
        return (vec![0.0; n], 0.0);
    };
    let sigma_min = svd
        .singular_values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let lambda2 = if sigma_min < params.singular_threshold {
        let r = sigma_min / params.singular_threshold;
        params.max_damping * params.max_damping * (1.0 - r * r)
    } else {
        0.0
    };
    let mut out = vec![0.0; n];
    for (k, &s) in svd.singular_values.iter().enumerate() {
        let denom = s * s + lambda2;
        if denom <= f64::EPSILON {
            continue;
        }
        let coeff = s / denom * u.column(k).dot(twist);
        for (j, o) in out.iter_mut().enumerate() {
            *o += coeff * v_t[(k, j)];
        }
    }
    (out, sigma_min)
}

/// A stamped twist command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistCommand {
    /// Linear (m/s, base frame) then angular (rad/s) velocity of the TCP.
    pub twist: [f64; 6],
    /// Simulation time it was sent at, s.
    pub stamp_s: f64,
}

/// What the OSC did in the last substep (for tests and diagnostics).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OscStatus {
    /// Whether the command was stale or missing.
    pub stale: bool,
    /// Smallest singular value of the Jacobian.
    pub sigma_min: f64,
    /// Whether damping was applied.
    pub damped: bool,
    /// Whether a joint was held at a position limit.
    pub at_limit: bool,
}

/// The controller manager with the three controllers' state.
#[derive(Debug, Clone)]
pub struct Controllers {
    limits: ArmLimits,
    osc_params: OscParams,
    max_finger_opening_m: f64,
    active_arm: Option<ControllerName>,
    gripper_active: bool,
    joint_target: [f64; ARM_DOF],
    twist: Option<TwistCommand>,
    /// Joint velocities the OSC currently commands (rate-limited state).
    osc_qd: [f64; ARM_DOF],
    /// Joint velocities when the current halt began (for the halt ramp).
    halt_from_qd: Option<[f64; ARM_DOF]>,
    gripper_command: f64,
    osc_status: OscStatus,
}

fn check_values(
    controller: &'static str,
    values: &[f64],
    expected: usize,
) -> Result<(), CommandError> {
    if values.len() != expected {
        return Err(CommandError::WrongSize {
            controller,
            expected,
            got: values.len(),
        });
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(CommandError::NonFinite {
            controller,
            index,
            value,
        });
    }
    Ok(())
}

impl Controllers {
    /// Controllers for an arm with these limits, at configuration `q`, with the joint position
    /// controller active (as the robot comes up) and the gripper open.
    pub fn new(
        limits: ArmLimits,
        osc_params: OscParams,
        max_finger_opening_m: f64,
        q: &[f64; ARM_DOF],
    ) -> Self {
        Self {
            limits,
            osc_params,
            max_finger_opening_m,
            active_arm: Some(ControllerName::JointPosition),
            gripper_active: true,
            joint_target: *q,
            twist: None,
            osc_qd: [0.0; ARM_DOF],
            halt_from_qd: None,
            gripper_command: -1.0,
            osc_status: OscStatus::default(),
        }
    }

    /// Back to the start-up state at `q` (joint position controller active, holding `q`,
    /// gripper commanded open).
    pub fn reset(&mut self, q: &[f64; ARM_DOF]) {
        *self = Self::new(
            self.limits.clone(),
            self.osc_params,
            self.max_finger_opening_m,
            q,
        );
    }

    /// The arm limits.
    pub fn limits(&self) -> &ArmLimits {
        &self.limits
    }

    /// The OSC parameters.
    pub fn osc_params(&self) -> &OscParams {
        &self.osc_params
    }

    /// The active arm controller, if any.
    pub fn active_arm(&self) -> Option<ControllerName> {
        self.active_arm
    }

    /// Whether a controller is active.
    pub fn is_active(&self, c: ControllerName) -> bool {
        match c {
            ControllerName::Gripper => self.gripper_active,
            arm => self.active_arm == Some(arm),
        }
    }

    /// The joint position target (the current configuration when it was activated, until a
    /// command arrives).
    pub fn joint_target(&self) -> &[f64; ARM_DOF] {
        &self.joint_target
    }

    /// The last gripper command in [−1, 1].
    pub fn gripper_command(&self) -> f64 {
        self.gripper_command
    }

    /// What the OSC did in the last substep it ran.
    pub fn osc_status(&self) -> OscStatus {
        self.osc_status
    }

    /// The finger opening (per finger, m) the gripper command asks for.
    pub fn finger_target_m(&self) -> f64 {
        self.max_finger_opening_m * (1.0 - self.gripper_command) / 2.0
    }

    /// Activates and deactivates controllers in one step, as `controller_manager/
    /// switch_controller` does, with the arm at `q` (an activated joint position controller
    /// holds `q`; an activated OSC starts at rest with no command). Names already in the
    /// requested state are accepted as they are. Returns the active controllers after the
    /// switch; on error nothing changes.
    pub fn switch(
        &mut self,
        activate: &[String],
        deactivate: &[String],
        strictness: Strictness,
        q: &[f64; ARM_DOF],
    ) -> Result<Vec<ControllerName>, SwitchError> {
        let strict = !matches!(strictness, Strictness::BestEffort);
        let mut active_arm = self.active_arm;
        let mut gripper = self.gripper_active;
        let resolve = |n: &String| -> Result<Option<ControllerName>, SwitchError> {
            match ControllerName::from_ros_name(n) {
                Some(c) => Ok(Some(c)),
                None if strict => Err(SwitchError::Unknown(n.clone())),
                None => Ok(None),
            }
        };
        for name in deactivate {
            let Some(c) = resolve(name)? else { continue };
            let active = match c {
                ControllerName::Gripper => gripper,
                arm => active_arm == Some(arm),
            };
            if !active {
                if strict {
                    return Err(SwitchError::NotActive(c.ros_name()));
                }
                continue;
            }
            match c {
                ControllerName::Gripper => gripper = false,
                _ => active_arm = None,
            }
        }
        let mut newly_active = None;
        for name in activate {
            let Some(c) = resolve(name)? else { continue };
            match c {
                ControllerName::Gripper => gripper = true,
                arm => match active_arm {
                    Some(holder) if holder == arm => {}
                    Some(holder) if strictness == Strictness::ForceAuto => {
                        let _ = holder;
                        active_arm = Some(arm);
                        newly_active = Some(arm);
                    }
                    Some(holder) => {
                        if strict {
                            return Err(SwitchError::Conflict {
                                activate: arm.ros_name(),
                                holder: holder.ros_name(),
                            });
                        }
                    }
                    None => {
                        active_arm = Some(arm);
                        newly_active = Some(arm);
                    }
                },
            }
        }
        if let Some(c) = newly_active {
            if self.active_arm != Some(c) {
                match c {
                    ControllerName::JointPosition => self.joint_target = *q,
                    _ => {
                        self.twist = None;
                        self.osc_qd = [0.0; ARM_DOF];
                        self.halt_from_qd = None;
                    }
                }
            }
        }
        if active_arm.is_none() {
            // Nothing commands the arm: it holds where it is.
            self.joint_target = *q;
        }
        self.active_arm = active_arm;
        self.gripper_active = gripper;
        Ok(ControllerName::ALL
            .into_iter()
            .filter(|c| self.is_active(*c))
            .collect())
    }

    /// A `joint_position_controller/commands` message.
    pub fn command_joint_positions(&mut self, values: &[f64]) -> Result<(), CommandError> {
        let name = ControllerName::JointPosition.ros_name();
        check_values(name, values, ARM_DOF)?;
        if self.active_arm != Some(ControllerName::JointPosition) {
            return Err(CommandError::Inactive { controller: name });
        }
        let mut t = [0.0; ARM_DOF];
        t.copy_from_slice(values);
        self.limits.clamp(&mut t);
        self.joint_target = t;
        Ok(())
    }

    /// An `osc_controller/delta_twist_cmds` message sent at simulation time `stamp_s`.
    pub fn command_twist(&mut self, twist: &[f64], stamp_s: f64) -> Result<(), CommandError> {
        let name = ControllerName::Osc.ros_name();
        check_values(name, twist, 6)?;
        if !stamp_s.is_finite() {
            return Err(CommandError::NonFinite {
                controller: name,
                index: 6,
                value: stamp_s,
            });
        }
        if self.active_arm != Some(ControllerName::Osc) {
            return Err(CommandError::Inactive { controller: name });
        }
        let mut t = [0.0; 6];
        t.copy_from_slice(twist);
        self.twist = Some(TwistCommand { twist: t, stamp_s });
        Ok(())
    }

    /// A `gripper_controller/commands` message (one value; clamped to [−1, 1]).
    pub fn command_gripper(&mut self, values: &[f64]) -> Result<(), CommandError> {
        let name = ControllerName::Gripper.ros_name();
        check_values(name, values, 1)?;
        if !self.gripper_active {
            return Err(CommandError::Inactive { controller: name });
        }
        self.gripper_command = values[0].clamp(-1.0, 1.0);
        Ok(())
    }

    /// The arm configuration to move to in one substep of `dt_s` from `q`, at simulation time
    /// `now_s`. `jacobian` gives the TCP Jacobian at `q` (only called when the OSC is active).
    pub fn arm_step(
        &mut self,
        q: &[f64; ARM_DOF],
        now_s: f64,
        dt_s: f64,
        jacobian: impl FnOnce(&[f64; ARM_DOF]) -> Matrix6xX<f64>,
    ) -> [f64; ARM_DOF] {
        match self.active_arm {
            Some(ControllerName::JointPosition) | None => {
                let target = if self.active_arm.is_some() {
                    self.joint_target
                } else {
                    *q
                };
                self.joint_position_step(q, &target, dt_s)
            }
            Some(_) => self.osc_step(q, now_s, dt_s, jacobian),
        }
    }

    fn joint_position_step(
        &self,
        q: &[f64; ARM_DOF],
        target: &[f64; ARM_DOF],
        dt_s: f64,
    ) -> [f64; ARM_DOF] {
        // Synchronised: every joint arrives together, the slowest at its velocity limit.
        let mut scale: f64 = 1.0;
        for i in 0..ARM_DOF {
            let d = (target[i] - q[i]).abs();
            let max = self.limits.velocity_rad_per_s[i] * dt_s;
            if d > max {
                scale = scale.min(max / d);
            }
        }
        let mut out = [0.0; ARM_DOF];
        for i in 0..ARM_DOF {
            out[i] = q[i] + scale * (target[i] - q[i]);
        }
        self.limits.clamp(&mut out);
        out
    }

    fn osc_step(
        &mut self,
        q: &[f64; ARM_DOF],
        now_s: f64,
        dt_s: f64,
        jacobian: impl FnOnce(&[f64; ARM_DOF]) -> Matrix6xX<f64>,
    ) -> [f64; ARM_DOF] {
        let p = self.osc_params;
        let live = self
            .twist
            .filter(|t| now_s - t.stamp_s <= p.stale_timeout_s && now_s >= t.stamp_s - 1e-9);
        let mut status = OscStatus {
            stale: live.is_none(),
            ..OscStatus::default()
        };
        let mut desired = [0.0; ARM_DOF];
        if let Some(cmd) = live {
            self.halt_from_qd = None;
            let jac = jacobian(q);
            let (qd, sigma_min) =
                damped_pseudo_inverse_solve(&jac, &Vector6::from_row_slice(&cmd.twist), &p);
            status.sigma_min = sigma_min;
            status.damped = sigma_min < p.singular_threshold;
            desired.copy_from_slice(&qd[..ARM_DOF]);
            // Uniform scaling to the velocity limits keeps the twist's direction.
            let mut scale: f64 = 1.0;
            for (i, d) in desired.iter().enumerate() {
                let lim = self.limits.velocity_rad_per_s[i];
                if d.abs() > lim {
                    scale = scale.min(lim / d.abs());
                }
            }
            desired.iter_mut().for_each(|d| *d *= scale);
        } else if self.halt_from_qd.is_none() {
            self.halt_from_qd = Some(self.osc_qd);
        }
        // Rate limit towards the desired velocities (uniform, so the direction is kept); a halt
        // ramps down at least fast enough to stop within halt_time_s.
        let mut scale: f64 = 1.0;
        for i in 0..ARM_DOF {
            let mut max_change = self.limits.acceleration_rad_per_s2[i] * dt_s;
            if let Some(from) = self.halt_from_qd {
                max_change = max_change.max(from[i].abs() * dt_s / p.halt_time_s);
            }
            let d = (desired[i] - self.osc_qd[i]).abs();
            if d > max_change {
                scale = scale.min(max_change / d);
            }
        }
        let mut out = [0.0; ARM_DOF];
        for i in 0..ARM_DOF {
            let mut v = self.osc_qd[i] + scale * (desired[i] - self.osc_qd[i]);
            if v.abs() < 1e-12 {
                v = 0.0;
            }
            // Position limits: never step past the limit (minus a margin); the joint stops.
            let lo = self.limits.lower_rad[i] + p.limit_margin_rad;
            let hi = self.limits.upper_rad[i] - p.limit_margin_rad;
            let next = q[i] + v * dt_s;
            if (next > hi && v > 0.0) || (next < lo && v < 0.0) {
                let bound = if v > 0.0 { hi.max(q[i]) } else { lo.min(q[i]) };
                v = (bound - q[i]) / dt_s;
                status.at_limit = true;
            }
            self.osc_qd[i] = v;
            out[i] = q[i] + v * dt_s;
        }
        self.osc_status = status;
        out
    }

    /// The OSC's current joint velocities, rad/s.
    pub fn osc_joint_velocities(&self) -> &[f64; ARM_DOF] {
        &self.osc_qd
    }

    /// Tells the OSC how far the arm really moved (the world may block a motion), so that its
    /// velocity state does not run away from the arm: `q_before` → `q_after` over `dt_s`.
    pub fn arm_moved(&mut self, q_before: &[f64; ARM_DOF], q_after: &[f64; ARM_DOF], dt_s: f64) {
        if self.active_arm == Some(ControllerName::Osc) && dt_s > 0.0 {
            for i in 0..ARM_DOF {
                self.osc_qd[i] = (q_after[i] - q_before[i]) / dt_s;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> ArmLimits {
        ArmLimits {
            lower_rad: [-2.0; ARM_DOF],
            upper_rad: [2.0; ARM_DOF],
            velocity_rad_per_s: [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 2.0],
            acceleration_rad_per_s2: [10.0; ARM_DOF],
        }
    }

    fn ctl() -> Controllers {
        Controllers::new(limits(), OscParams::default(), 0.04, &[0.0; ARM_DOF])
    }

    #[test]
    fn bad_commands_are_dropped_with_a_reason() {
        let mut c = ctl();
        assert_eq!(
            c.command_joint_positions(&[0.0; 6]),
            Err(CommandError::WrongSize {
                controller: "joint_position_controller",
                expected: 7,
                got: 6
            })
        );
        let mut v = [0.1; 7];
        v[3] = f64::NAN;
        assert!(matches!(
            c.command_joint_positions(&v),
            Err(CommandError::NonFinite { index: 3, .. })
        ));
        assert_eq!(
            c.joint_target(),
            &[0.0; 7],
            "dropped commands change nothing"
        );
        assert!(matches!(
            c.command_twist(&[0.0; 6], 0.0),
            Err(CommandError::Inactive {
                controller: "osc_controller"
            })
        ));
        assert!(matches!(
            c.command_gripper(&[f64::INFINITY]),
            Err(CommandError::NonFinite { .. })
        ));
        assert!(c.command_gripper(&[0.0, 1.0]).is_err());
        c.command_gripper(&[5.0]).unwrap();
        assert_eq!(c.gripper_command(), 1.0, "clamped to [-1, 1]");
        assert_eq!(c.finger_target_m(), 0.0);
    }

    #[test]
    fn joint_targets_are_clamped_and_reached_synchronously_within_velocity_limits() {
        let mut c = ctl();
        c.command_joint_positions(&[3.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0])
            .unwrap();
        assert_eq!(c.joint_target()[0], 2.0);
        let mut q = [0.0; ARM_DOF];
        let dt = 0.005;
        let mut steps = 0;
        while q != *c.joint_target() {
            let next = c.arm_step(&q, 0.0, dt, |_| unreachable!());
            for i in 0..ARM_DOF {
                assert!((next[i] - q[i]).abs() <= limits().velocity_rad_per_s[i] * dt + 1e-12);
            }
            // Straight line in joint space: joint 1 is always a quarter of joint 0.
            assert!((next[1] - next[0] / 4.0).abs() < 1e-12);
            q = next;
            steps += 1;
            assert!(steps < 1000);
        }
        // 2 rad at 1 rad/s = 2 s = 400 substeps (one more for rounding).
        assert!((400..=401).contains(&steps), "{steps} substeps");
    }

    #[test]
    fn switching_follows_ros2_control_strictness() {
        let mut c = ctl();
        let q = [0.3; ARM_DOF];
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        // Activating the OSC while the joint position controller holds the arm: a conflict.
        assert!(matches!(
            c.switch(&s(&["osc_controller"]), &[], Strictness::Strict, &q),
            Err(SwitchError::Conflict { .. })
        ));
        assert!(c.is_active(ControllerName::JointPosition));
        assert!(matches!(
            c.switch(&s(&["nope"]), &[], Strictness::Strict, &q),
            Err(SwitchError::Unknown(_))
        ));
        let active = c
            .switch(
                &s(&["osc_controller"]),
                &s(&["joint_position_controller"]),
                Strictness::Strict,
                &q,
            )
            .unwrap();
        assert_eq!(active, vec![ControllerName::Osc, ControllerName::Gripper]);
        // Commands to the inactive controller are ignored.
        assert!(matches!(
            c.command_joint_positions(&[0.0; 7]),
            Err(CommandError::Inactive { .. })
        ));
        c.command_twist(&[0.0; 6], 0.0).unwrap();
        // FORCE_AUTO replaces the holder; the joint controller then holds the current q.
        c.switch(
            &s(&["joint_position_controller"]),
            &[],
            Strictness::ForceAuto,
            &q,
        )
        .unwrap();
        assert_eq!(c.active_arm(), Some(ControllerName::JointPosition));
        assert_eq!(c.joint_target(), &q);
        // Best effort skips what it cannot do.
        assert!(c
            .switch(
                &s(&["nope"]),
                &s(&["osc_controller"]),
                Strictness::BestEffort,
                &q
            )
            .is_ok());
        assert!(matches!(
            c.switch(&[], &s(&["osc_controller"]), Strictness::Strict, &q),
            Err(SwitchError::NotActive("osc_controller"))
        ));
    }

    #[test]
    fn damped_pseudo_inverse_is_exact_away_from_singularities_and_bounded_at_them() {
        let p = OscParams::default();
        // A well-conditioned 6x7 Jacobian.
        let mut j = Matrix6xX::<f64>::zeros(7);
        for r in 0..6 {
            j[(r, r)] = 1.0 + r as f64 * 0.1;
            j[(r, 6)] = 0.3;
        }
        let v = Vector6::new(0.1, -0.2, 0.05, 0.3, 0.0, -0.1);
        let (qd, smin) = damped_pseudo_inverse_solve(&j, &v, &p);
        assert!(smin > p.singular_threshold);
        let back = &j * nalgebra::DVector::from_vec(qd);
        assert!((back - nalgebra::DVector::from_column_slice(v.as_slice())).norm() < 1e-12);
        // Make it singular: row 5 all zero. The solution stays finite and small.
        let mut js = j.clone();
        js.row_mut(5).fill(0.0);
        js[(4, 4)] = 1e-9;
        let (qd, smin) = damped_pseudo_inverse_solve(&js, &v, &p);
        assert!(smin < 1e-8);
        assert!(qd.iter().all(|x| x.is_finite() && x.abs() < 10.0), "{qd:?}");
    }
}
