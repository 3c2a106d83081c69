//! A serial kinematic chain between two links of a [`RobotModel`], with forward kinematics and
//! the geometric Jacobian at a tool frame.
//!
//! The chain's variables are the robot configuration entries that drive joints on the path from
//! the base link to the tip link (in path order). A mimic joint on the path contributes to the
//! variable of the joint it follows. Fixed joints are folded into the next movable joint's
//! origin when the chain is built, so evaluation costs one transform per movable joint.

use nalgebra::{Isometry3, Matrix6xX, Translation3, Unit, UnitQuaternion, Vector3};

use crate::model::{JointDrive, JointKind, KinematicsError, RobotModel};
use crate::se3::Pose;

#[derive(Debug, Clone)]
struct Segment {
    /// Fixed transforms since the previous movable joint, times this joint's origin.
    origin: Pose,
    kind: JointKind,
    axis: Unit<Vector3<f64>>,
    var: usize,
    multiplier: f64,
    offset: f64,
}

impl Segment {
    #[inline]
    fn motion(&self, q: &[f64]) -> Pose {
        let v = self.multiplier * q[self.var] + self.offset;
        match self.kind {
            JointKind::Prismatic => self.origin * Translation3::from(self.axis.into_inner() * v),
            JointKind::Fixed => self.origin,
            JointKind::Revolute | JointKind::Continuous => {
                self.origin * UnitQuaternion::from_axis_angle(&self.axis, v)
            }
        }
    }
}

/// A serial chain from a base link to a tip link, with a tool (TCP) offset after the tip.
#[derive(Debug, Clone)]
pub struct KinematicChain {
    base_link: String,
    tip_link: String,
    segments: Vec<Segment>,
    /// Fixed transforms after the last movable joint up to the tip link.
    tip_fixed: Pose,
    tcp: Pose,
    /// Robot configuration index of each chain variable.
    vars: Vec<usize>,
    names: Vec<String>,
    kinds: Vec<JointKind>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    velocity: Vec<f64>,
}

impl KinematicChain {
    /// The chain from `base_link` to `tip_link` (the base must be an ancestor of the tip).
    pub fn new(
        model: &RobotModel,
        base_link: &str,
        tip_link: &str,
    ) -> Result<Self, KinematicsError> {
        let base = model.require_link(base_link)?;
        let tip = model.require_link(tip_link)?;
        if !model.is_ancestor(base, tip) {
            return Err(KinematicsError::NotAncestor {
                base: base_link.to_string(),
                tip: tip_link.to_string(),
            });
        }
        // Joints from tip up to base, then reversed.
        let mut path = Vec::new();
        let mut link = tip;
        while link != base {
            let j = model.links()[link]
                .parent_joint
                .expect("base is an ancestor of tip");
            path.push(j);
            link = model.joints()[j].parent;
        }
        path.reverse();

        let mut segments = Vec::new();
        let mut vars: Vec<usize> = Vec::new();
        let mut fixed = Isometry3::identity();
        for &ji in &path {
            let j = &model.joints()[ji];
            let (dof, multiplier, offset) = match j.drive {
                JointDrive::None => {
                    fixed *= j.origin;
                    continue;
                }
                JointDrive::Dof(d) => (d, 1.0, 0.0),
                JointDrive::Mimic(m) => (m.source_dof, m.multiplier, m.offset),
            };
            let var = match vars.iter().position(|&v| v == dof) {
                Some(v) => v,
                None => {
                    vars.push(dof);
                    vars.len() - 1
                }
            };
            segments.push(Segment {
                origin: fixed * j.origin,
                kind: j.kind,
                axis: j.axis,
                var,
                multiplier,
                offset,
            });
            fixed = Isometry3::identity();
        }
        let mut names = Vec::new();
        let mut kinds = Vec::new();
        let (mut lower, mut upper, mut velocity) = (Vec::new(), Vec::new(), Vec::new());
        for &d in &vars {
            let j = model.dof_joint(d);
            let l = j.limits.expect("movable joints have limits");
            names.push(j.name.clone());
            kinds.push(j.kind);
            lower.push(l.lower);
            upper.push(l.upper);
            velocity.push(l.velocity);
        }
        Ok(Self {
            base_link: base_link.to_string(),
            tip_link: tip_link.to_string(),
            segments,
            tip_fixed: fixed,
            tcp: Isometry3::identity(),
            vars,
            names,
            kinds,
            lower,
            upper,
            velocity,
        })
    }

    /// The same chain with a tool frame `tcp` (pose of the tool in the tip link frame).
    pub fn with_tcp(mut self, tcp: Pose) -> Self {
        self.tcp = tcp;
        self
    }

    /// The tool frame in the tip link frame.
    pub fn tcp(&self) -> &Pose {
        &self.tcp
    }

    /// Base link name (the frame of every pose and Jacobian this chain returns).
    pub fn base_link(&self) -> &str {
        &self.base_link
    }

    /// Tip link name.
    pub fn tip_link(&self) -> &str {
        &self.tip_link
    }

    /// Number of chain variables.
    pub fn dof(&self) -> usize {
        self.vars.len()
    }

    /// Names of the joints that the chain variables are, in order.
    pub fn joint_names(&self) -> &[String] {
        &self.names
    }

    /// Kind of each chain variable's joint.
    pub fn joint_kinds(&self) -> &[JointKind] {
        &self.kinds
    }

    /// Lower position limits of the chain variables.
    pub fn lower_limits(&self) -> &[f64] {
        &self.lower
    }

    /// Upper position limits of the chain variables.
    pub fn upper_limits(&self) -> &[f64] {
        &self.upper
    }

    /// Velocity limits of the chain variables (rad/s or m/s).
    pub fn velocity_limits(&self) -> &[f64] {
        &self.velocity
    }

    /// The robot configuration index of each chain variable.
    pub fn robot_dofs(&self) -> &[usize] {
        &self.vars
    }

    /// Whether `q` (chain variables) is within the position limits, with `tolerance`.
    pub fn within_limits(&self, q: &[f64], tolerance: f64) -> bool {
        q.len() == self.dof()
            && q.iter()
                .zip(self.lower.iter().zip(&self.upper))
                .all(|(v, (l, u))| *v >= l - tolerance && *v <= u + tolerance)
    }

    /// Clamps `q` (chain variables) into the position limits.
    pub fn clamp_to_limits(&self, q: &mut [f64]) {
        for (v, (l, u)) in q.iter_mut().zip(self.lower.iter().zip(&self.upper)) {
            *v = v.clamp(*l, *u);
        }
    }

    /// Writes the chain variables into a full robot configuration.
    pub fn to_robot_config(
        &self,
        q_chain: &[f64],
        q_robot: &mut [f64],
    ) -> Result<(), KinematicsError> {
        self.check(q_chain)?;
        let got = q_robot.len();
        for (&d, &v) in self.vars.iter().zip(q_chain) {
            let slot = q_robot.get_mut(d).ok_or(KinematicsError::BufferLength {
                expected: d + 1,
                got,
            })?;
            *slot = v;
        }
        Ok(())
    }

    /// Reads the chain variables out of a full robot configuration.
    pub fn from_robot_config(&self, q_robot: &[f64]) -> Result<Vec<f64>, KinematicsError> {
        self.vars
            .iter()
            .map(|&d| {
                q_robot
                    .get(d)
                    .copied()
                    .ok_or(KinematicsError::ConfigLength {
                        expected: d + 1,
                        got: q_robot.len(),
                    })
            })
            .collect()
    }

    fn check(&self, q: &[f64]) -> Result<(), KinematicsError> {
        if q.len() != self.dof() {
            return Err(KinematicsError::ConfigLength {
                expected: self.dof(),
                got: q.len(),
            });
        }
        if let Some((index, &value)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(KinematicsError::NonFinite { index, value });
        }
        Ok(())
    }

    /// The tool frame's pose in the base link frame at chain configuration `q`.
    pub fn forward(&self, q: &[f64]) -> Result<Pose, KinematicsError> {
        self.check(q)?;
        Ok(self.forward_unchecked(q))
    }

    /// [`Self::forward`] without validating `q` (it must have [`Self::dof`] finite values).
    #[inline]
    pub fn forward_unchecked(&self, q: &[f64]) -> Pose {
        let mut t = Isometry3::identity();
        for s in &self.segments {
            t *= s.motion(q);
        }
        t * self.tip_fixed * self.tcp
    }

    /// The frame of each movable joint's child (after its motion), in the base frame, followed
    /// by the tool frame: `out.len()` must be the number of movable joints on the path + 1.
    pub fn frames_into(&self, q: &[f64], out: &mut [Pose]) -> Result<(), KinematicsError> {
        self.check(q)?;
        let n = self.segments.len();
        if out.len() != n + 1 {
            return Err(KinematicsError::BufferLength {
                expected: n + 1,
                got: out.len(),
            });
        }
        let mut t = Isometry3::identity();
        for (s, o) in self.segments.iter().zip(out.iter_mut()) {
            t *= s.motion(q);
            *o = t;
        }
        out[n] = t * self.tip_fixed * self.tcp;
        Ok(())
    }

    /// Number of movable joints on the path (≥ [`Self::dof`] when mimic joints share a variable).
    pub fn movable_joint_count(&self) -> usize {
        self.segments.len()
    }

    /// The geometric Jacobian (6 × dof, base frame) at the tool frame, written into `jac`, and
    /// the tool pose returned. Rows 0–2 map joint rates to the tool origin's linear velocity,
    /// rows 3–5 to the angular velocity, both expressed in the base frame. Allocates nothing.
    pub fn jacobian_into(
        &self,
        q: &[f64],
        jac: &mut Matrix6xX<f64>,
    ) -> Result<Pose, KinematicsError> {
        self.check(q)?;
        if jac.ncols() != self.dof() {
            return Err(KinematicsError::BufferLength {
                expected: self.dof(),
                got: jac.ncols(),
            });
        }
        Ok(self.jacobian_unchecked(q, jac))
    }

    /// [`Self::jacobian_into`] without validating the inputs.
    pub(crate) fn jacobian_unchecked(&self, q: &[f64], jac: &mut Matrix6xX<f64>) -> Pose {
        jac.fill(0.0);
        // First pass: the tool point. Second pass: the columns. Two passes cost one more
        // transform per joint but need no frame buffer.
        let tool = self.forward_unchecked(q);
        let p = tool.translation.vector;
        let mut t = Isometry3::identity();
        for s in &self.segments {
            let joint_frame = t * s.origin;
            let a = joint_frame.rotation * s.axis.into_inner();
            let o = joint_frame.translation.vector;
            let m = s.multiplier;
            let mut col = jac.column_mut(s.var);
            match s.kind {
                JointKind::Prismatic => {
                    col[0] += m * a.x;
                    col[1] += m * a.y;
                    col[2] += m * a.z;
                }
                JointKind::Revolute | JointKind::Continuous => {
                    let v = a.cross(&(p - o));
                    col[0] += m * v.x;
                    col[1] += m * v.y;
                    col[2] += m * v.z;
                    col[3] += m * a.x;
                    col[4] += m * a.y;
                    col[5] += m * a.z;
                }
                JointKind::Fixed => {}
            }
            t = joint_frame * s.motion_local(q);
        }
        tool
    }

    /// The geometric Jacobian (allocating convenience over [`Self::jacobian_into`]).
    pub fn jacobian(&self, q: &[f64]) -> Result<Matrix6xX<f64>, KinematicsError> {
        let mut jac = Matrix6xX::zeros(self.dof());
        self.jacobian_into(q, &mut jac)?;
        Ok(jac)
    }
}

impl Segment {
    /// The joint's own motion (without the origin).
    #[inline]
    fn motion_local(&self, q: &[f64]) -> Pose {
        let v = self.multiplier * q[self.var] + self.offset;
        match self.kind {
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(self.axis.into_inner() * v),
                UnitQuaternion::identity(),
            ),
            JointKind::Fixed => Isometry3::identity(),
            JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&self.axis, v),
            ),
        }
    }
}
