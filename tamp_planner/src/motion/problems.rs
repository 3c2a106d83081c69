//! Motion planning problem files in the `mbm-panda-problems/v1` format, and the collision
//! worlds they describe.
//!
//! ```json
//! {"format": "mbm-panda-problems/v1",
//!  "joint_names": ["panda_joint1", …, "panda_joint7"],
//!  "problem_sets": {"<set>": [{"set": "<set>", "index": 0,
//!      "start": [7 angles], "goals": [[7 angles], …],
//!      "obstacles": [{"name": "…", "type": "sphere" | "cuboid" | "cylinder",
//!                     "center": [x, y, z], "orientation_quat_xyzw": [x, y, z, w],
//!                     "dims": {"radius": r} | {"half_extents": [hx, hy, hz]}
//!                           | {"radius": r, "length": l}}],
//!      "valid": true}]}}
//! ```
//!
//! Angles are radians in the order of `joint_names` (any order of the 7 Panda arm joints; the
//! values are reordered to chain order). Positions are metres in the robot base frame; a
//! cylinder's `length` is its full length along its local z. Every field is checked, and an
//! error names the problem and the field.

use std::sync::Arc;

use hitl_core::collision::{CollisionError, CollisionWorld, ObjectKind, RobotCollisionModel};
use hitl_core::geometry::Shape;
use hitl_core::se3::{pose_from_xyz_quat_xyzw, Pose};
use nalgebra::Vector3;
use serde_json::{json, Map, Value};

use super::space::{ArmConfig, ARM_DOF};

/// The format tag.
pub const FORMAT: &str = "mbm-panda-problems/v1";

/// The Panda's arm joint names in chain order.
pub const PANDA_JOINT_NAMES: [&str; ARM_DOF] = hitl_core::panda::ARM_JOINTS;

/// An obstacle's shape.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObstacleShape {
    /// A sphere.
    Sphere {
        /// Radius, metres.
        radius_m: f64,
    },
    /// A box.
    Cuboid {
        /// Half extents along local x, y, z, metres.
        half_extents_m: [f64; 3],
    },
    /// A solid cylinder along local z.
    Cylinder {
        /// Radius, metres.
        radius_m: f64,
        /// Full length along local z, metres.
        length_m: f64,
    },
}

/// One obstacle (a fixture in the robot base frame).
#[derive(Debug, Clone, PartialEq)]
pub struct Obstacle {
    /// Name.
    pub name: String,
    /// Shape and dimensions.
    pub shape: ObstacleShape,
    /// Centre, metres.
    pub center: [f64; 3],
    /// Orientation (x, y, z, w), unit norm.
    pub orientation_xyzw: [f64; 4],
}

impl Obstacle {
    /// The obstacle's pose and its `hitl_core` shape.
    pub fn pose_and_shape(&self) -> (Pose, Shape) {
        let pose = pose_from_xyz_quat_xyzw(self.center, self.orientation_xyzw)
            .expect("validated when parsed or built");
        let shape = match self.shape {
            ObstacleShape::Sphere { radius_m } => Shape::Sphere { radius_m },
            ObstacleShape::Cuboid { half_extents_m: h } => Shape::Cuboid {
                half_extents_m: Vector3::new(h[0], h[1], h[2]),
            },
            ObstacleShape::Cylinder { radius_m, length_m } => Shape::Cylinder {
                radius_m,
                half_length_m: 0.5 * length_m,
            },
        };
        (pose, shape)
    }
}

/// One planning problem.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// The set it belongs to.
    pub set: String,
    /// Its index in the set (as written in the file).
    pub index: u64,
    /// Start configuration (chain order), radians.
    pub start: ArmConfig,
    /// Goal configurations (chain order), radians; reaching any one solves the problem.
    pub goals: Vec<ArmConfig>,
    /// Obstacles.
    pub obstacles: Vec<Obstacle>,
    /// Whether the file says the start and goals are valid (collision-free, within limits).
    pub valid: bool,
}

/// A named list of problems.
#[derive(Debug, Clone, PartialEq)]
pub struct ProblemSet {
    /// Set name.
    pub name: String,
    /// Its problems, in file order.
    pub problems: Vec<Problem>,
}

/// A whole problem file.
#[derive(Debug, Clone, PartialEq)]
pub struct ProblemFile {
    /// The sets, sorted by name.
    pub sets: Vec<ProblemSet>,
}

/// Why a problem file was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProblemFileError {
    /// The text is not JSON.
    #[error("not valid JSON (line {line}, column {column}): {message}")]
    Json {
        /// Line (1-based).
        line: usize,
        /// Column (1-based).
        column: usize,
        /// The parser's message.
        message: String,
    },
    /// A field is missing or has a wrong value.
    #[error("{location}: {message}")]
    Field {
        /// Where: the problem (set and index) and the field path.
        location: String,
        /// What is wrong.
        message: String,
    },
}

fn field_err(location: impl Into<String>, message: impl Into<String>) -> ProblemFileError {
    ProblemFileError::Field {
        location: location.into(),
        message: message.into(),
    }
}

fn get<'a>(
    obj: &'a Map<String, Value>,
    key: &str,
    loc: &str,
) -> Result<&'a Value, ProblemFileError> {
    obj.get(key)
        .ok_or_else(|| field_err(format!("{loc}.{key}"), "missing"))
}

fn as_object<'a>(v: &'a Value, loc: &str) -> Result<&'a Map<String, Value>, ProblemFileError> {
    v.as_object()
        .ok_or_else(|| field_err(loc, format!("expected an object, got {}", kind(v))))
}

fn as_array<'a>(v: &'a Value, loc: &str) -> Result<&'a Vec<Value>, ProblemFileError> {
    v.as_array()
        .ok_or_else(|| field_err(loc, format!("expected an array, got {}", kind(v))))
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn number(v: &Value, loc: &str) -> Result<f64, ProblemFileError> {
    let x = v
        .as_f64()
        .ok_or_else(|| field_err(loc, format!("expected a number, got {}", kind(v))))?;
    if !x.is_finite() {
        return Err(field_err(loc, "not finite"));
    }
    Ok(x)
}

fn positive(v: &Value, loc: &str) -> Result<f64, ProblemFileError> {
    let x = number(v, loc)?;
    if x <= 0.0 {
        return Err(field_err(loc, format!("must be > 0, got {x}")));
    }
    Ok(x)
}

fn numbers<const N: usize>(v: &Value, loc: &str) -> Result<[f64; N], ProblemFileError> {
    let a = as_array(v, loc)?;
    if a.len() != N {
        return Err(field_err(
            loc,
            format!("expected {N} numbers, got {}", a.len()),
        ));
    }
    let mut out = [0.0; N];
    for (i, x) in a.iter().enumerate() {
        out[i] = number(x, &format!("{loc}[{i}]"))?;
    }
    Ok(out)
}

/// Reads a problem file. `joint_names` may list the 7 Panda arm joints in any order.
pub fn parse_problems(text: &str) -> Result<ProblemFile, ProblemFileError> {
    let root: Value = serde_json::from_str(text).map_err(|e| ProblemFileError::Json {
        line: e.line(),
        column: e.column(),
        message: e.to_string(),
    })?;
    let root = as_object(&root, "(top level)")?;
    let format = get(root, "format", "(top level)")?;
    if format.as_str() != Some(FORMAT) {
        return Err(field_err(
            "format",
            format!("expected {FORMAT:?}, got {format}"),
        ));
    }
    // perm[k] = chain index of the file's k-th joint.
    let names = as_array(get(root, "joint_names", "(top level)")?, "joint_names")?;
    if names.len() != ARM_DOF {
        return Err(field_err(
            "joint_names",
            format!("expected {ARM_DOF} names, got {}", names.len()),
        ));
    }
    let mut perm = [usize::MAX; ARM_DOF];
    for (k, n) in names.iter().enumerate() {
        let loc = format!("joint_names[{k}]");
        let s = n
            .as_str()
            .ok_or_else(|| field_err(&loc, format!("expected a string, got {}", kind(n))))?;
        let c = PANDA_JOINT_NAMES
            .iter()
            .position(|p| *p == s)
            .ok_or_else(|| {
                field_err(
                    &loc,
                    format!("{s:?} is not a Panda arm joint ({PANDA_JOINT_NAMES:?})"),
                )
            })?;
        if perm.contains(&c) {
            return Err(field_err(&loc, format!("{s:?} appears twice")));
        }
        perm[k] = c;
    }
    let sets = as_object(get(root, "problem_sets", "(top level)")?, "problem_sets")?;
    let mut out = Vec::with_capacity(sets.len());
    for (set_name, list) in sets {
        let set_loc = format!("problem_sets.{set_name}");
        let list = as_array(list, &set_loc)?;
        let mut problems = Vec::with_capacity(list.len());
        for (pos, p) in list.iter().enumerate() {
            problems.push(parse_problem(p, set_name, pos, &perm)?);
        }
        out.push(ProblemSet {
            name: set_name.clone(),
            problems,
        });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(ProblemFile { sets: out })
}

fn parse_problem(
    p: &Value,
    set_name: &str,
    pos: usize,
    perm: &[usize; ARM_DOF],
) -> Result<Problem, ProblemFileError> {
    let mut loc = format!("problem_sets.{set_name}[{pos}]");
    let obj = as_object(p, &loc)?;
    // Name the problem by its declared index as soon as it is known.
    let index = get(obj, "index", &loc)?;
    let index = index
        .as_u64()
        .ok_or_else(|| field_err(format!("{loc}.index"), "expected a non-negative integer"))?;
    loc = format!("problem_sets.{set_name}[{pos}] (set {set_name:?}, index {index})");
    let set = get(obj, "set", &loc)?;
    if set.as_str() != Some(set_name) {
        return Err(field_err(
            format!("{loc}.set"),
            format!("expected {set_name:?} (the set it is listed under), got {set}"),
        ));
    }
    let reorder = |v: [f64; ARM_DOF]| {
        let mut q = [0.0; ARM_DOF];
        for k in 0..ARM_DOF {
            q[perm[k]] = v[k];
        }
        q
    };
    let start = reorder(numbers::<ARM_DOF>(
        get(obj, "start", &loc)?,
        &format!("{loc}.start"),
    )?);
    let goals_v = as_array(get(obj, "goals", &loc)?, &format!("{loc}.goals"))?;
    if goals_v.is_empty() {
        return Err(field_err(format!("{loc}.goals"), "no goal configurations"));
    }
    let mut goals = Vec::with_capacity(goals_v.len());
    for (i, g) in goals_v.iter().enumerate() {
        goals.push(reorder(numbers::<ARM_DOF>(
            g,
            &format!("{loc}.goals[{i}]"),
        )?));
    }
    let obs_v = as_array(get(obj, "obstacles", &loc)?, &format!("{loc}.obstacles"))?;
    let mut obstacles = Vec::with_capacity(obs_v.len());
    for (i, o) in obs_v.iter().enumerate() {
        obstacles.push(parse_obstacle(o, &format!("{loc}.obstacles[{i}]"))?);
    }
    let valid = get(obj, "valid", &loc)?;
    let valid = valid.as_bool().ok_or_else(|| {
        field_err(
            format!("{loc}.valid"),
            format!("expected a boolean, got {}", kind(valid)),
        )
    })?;
    Ok(Problem {
        set: set_name.to_string(),
        index,
        start,
        goals,
        obstacles,
        valid,
    })
}

fn parse_obstacle(o: &Value, loc: &str) -> Result<Obstacle, ProblemFileError> {
    let obj = as_object(o, loc)?;
    let name_v = get(obj, "name", loc)?;
    let name = name_v
        .as_str()
        .ok_or_else(|| {
            field_err(
                format!("{loc}.name"),
                format!("expected a string, got {}", kind(name_v)),
            )
        })?
        .to_string();
    let loc = format!("{loc} ({name:?})");
    let center = numbers::<3>(get(obj, "center", &loc)?, &format!("{loc}.center"))?;
    let q_loc = format!("{loc}.orientation_quat_xyzw");
    let orientation_xyzw = numbers::<4>(get(obj, "orientation_quat_xyzw", &loc)?, &q_loc)?;
    let norm = orientation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(field_err(
            q_loc,
            format!("not a unit quaternion (norm {norm})"),
        ));
    }
    let dims = as_object(get(obj, "dims", &loc)?, &format!("{loc}.dims"))?;
    let d_loc = format!("{loc}.dims");
    let ty = get(obj, "type", &loc)?;
    let shape = match ty.as_str() {
        Some("sphere") => ObstacleShape::Sphere {
            radius_m: positive(get(dims, "radius", &d_loc)?, &format!("{d_loc}.radius"))?,
        },
        Some("cuboid") => {
            let h_loc = format!("{d_loc}.half_extents");
            let h = numbers::<3>(get(dims, "half_extents", &d_loc)?, &h_loc)?;
            if let Some(i) = h.iter().position(|v| *v <= 0.0) {
                return Err(field_err(
                    format!("{h_loc}[{i}]"),
                    format!("must be > 0, got {}", h[i]),
                ));
            }
            ObstacleShape::Cuboid { half_extents_m: h }
        }
        Some("cylinder") => ObstacleShape::Cylinder {
            radius_m: positive(get(dims, "radius", &d_loc)?, &format!("{d_loc}.radius"))?,
            length_m: positive(get(dims, "length", &d_loc)?, &format!("{d_loc}.length"))?,
        },
        _ => {
            return Err(field_err(
                format!("{loc}.type"),
                format!("expected \"sphere\", \"cuboid\" or \"cylinder\", got {ty}"),
            ))
        }
    };
    Ok(Obstacle {
        name,
        shape,
        center,
        orientation_xyzw,
    })
}

/// Writes a problem file (joint names in chain order): the top level indented, one problem
/// per line.
pub fn write_problems(file: &ProblemFile) -> String {
    let mut s = String::new();
    s.push_str("{\n  \"format\": ");
    s.push_str(&Value::from(FORMAT).to_string());
    s.push_str(",\n  \"joint_names\": ");
    s.push_str(&json!(PANDA_JOINT_NAMES).to_string());
    s.push_str(",\n  \"problem_sets\": {");
    for (si, set) in file.sets.iter().enumerate() {
        s.push_str(if si == 0 { "\n    " } else { ",\n    " });
        s.push_str(&Value::from(set.name.as_str()).to_string());
        s.push_str(": [");
        for (pi, p) in set.problems.iter().enumerate() {
            s.push_str(if pi == 0 { "\n      " } else { ",\n      " });
            s.push_str(&problem_json(p).to_string());
        }
        s.push_str("\n    ]");
    }
    s.push_str("\n  }\n}\n");
    s
}

/// A problem as a JSON value of the file format.
pub fn problem_json(p: &Problem) -> Value {
    let obstacles: Vec<Value> = p
        .obstacles
        .iter()
        .map(|o| {
            let (ty, dims) = match o.shape {
                ObstacleShape::Sphere { radius_m } => ("sphere", json!({ "radius": radius_m })),
                ObstacleShape::Cuboid { half_extents_m } => {
                    ("cuboid", json!({ "half_extents": half_extents_m }))
                }
                ObstacleShape::Cylinder { radius_m, length_m } => (
                    "cylinder",
                    json!({ "radius": radius_m, "length": length_m }),
                ),
            };
            json!({
                "name": o.name,
                "type": ty,
                "center": o.center,
                "orientation_quat_xyzw": o.orientation_xyzw,
                "dims": dims,
            })
        })
        .collect();
    json!({
        "set": p.set,
        "index": p.index,
        "start": p.start,
        "goals": p.goals,
        "obstacles": obstacles,
        "valid": p.valid,
    })
}

/// A world with `obstacles` as fixtures around `robot` (objects are named
/// `"<position>:<name>"`, so repeated names in a file are fine).
pub fn build_world(
    robot: Arc<RobotCollisionModel>,
    obstacles: &[Obstacle],
) -> Result<CollisionWorld, CollisionError> {
    let mut world = CollisionWorld::new(robot);
    for (i, o) in obstacles.iter().enumerate() {
        let (pose, shape) = o.pose_and_shape();
        world.add_object(
            &format!("{i}:{}", o.name),
            ObjectKind::Fixture,
            pose,
            vec![(Pose::identity(), shape)],
        )?;
    }
    Ok(world)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> String {
        r#"{"format": "mbm-panda-problems/v1",
            "joint_names": ["panda_joint1","panda_joint2","panda_joint3","panda_joint4",
                            "panda_joint5","panda_joint6","panda_joint7"],
            "problem_sets": {"b": [], "a": [{"set": "a", "index": 4,
              "start": [0,0,0,-1,0,1,0], "goals": [[1,0,0,-1,0,1,0]],
              "obstacles": [
                {"name": "s", "type": "sphere", "center": [1,0,0],
                 "orientation_quat_xyzw": [0,0,0,1], "dims": {"radius": 0.1}},
                {"name": "c", "type": "cylinder", "center": [1,1,0],
                 "orientation_quat_xyzw": [0,0,0.7071068,0.7071068],
                 "dims": {"radius": 0.1, "length": 0.5}},
                {"name": "b", "type": "cuboid", "center": [1,2,0],
                 "orientation_quat_xyzw": [0,0,0,1], "dims": {"half_extents": [0.1,0.2,0.3]}}],
              "valid": true}]}}"#
            .to_string()
    }

    #[test]
    fn parses_and_round_trips() {
        let f = parse_problems(&sample()).unwrap();
        assert_eq!(f.sets.len(), 2);
        assert_eq!(f.sets[0].name, "a");
        let p = &f.sets[0].problems[0];
        assert_eq!(p.index, 4);
        assert_eq!(p.start[3], -1.0);
        assert_eq!(
            p.obstacles[1].shape,
            ObstacleShape::Cylinder {
                radius_m: 0.1,
                length_m: 0.5
            }
        );
        let (_, shape) = p.obstacles[1].pose_and_shape();
        assert_eq!(
            shape,
            Shape::Cylinder {
                radius_m: 0.1,
                half_length_m: 0.25
            }
        );
        let again = parse_problems(&write_problems(&f)).unwrap();
        assert_eq!(again, f);
    }

    #[test]
    fn joint_order_is_mapped_to_chain_order() {
        let text = sample().replace(
            r#"["panda_joint1","panda_joint2","panda_joint3","panda_joint4","#,
            r#"["panda_joint4","panda_joint2","panda_joint3","panda_joint1","#,
        );
        let f = parse_problems(&text).unwrap();
        // File column 0 (value 0) is joint 4, column 3 (value −1) is joint 1.
        assert_eq!(f.sets[0].problems[0].start[0], -1.0);
        assert_eq!(f.sets[0].problems[0].start[3], 0.0);
    }

    fn err(from: &str, to: &str) -> String {
        let text = sample().replacen(from, to, 1);
        assert_ne!(text, sample(), "replacement {from:?} not found");
        parse_problems(&text).unwrap_err().to_string()
    }

    #[test]
    fn errors_name_the_problem_and_field() {
        let e = err("[0,0,0,-1,0,1,0]", "[0,0,0,-1,0,1]");
        assert!(
            e.contains("(set \"a\", index 4).start") && e.contains("expected 7"),
            "{e}"
        );
        let e = err("[[1,0,0,-1,0,1,0]]", "[[1,0,0,-1,0,\"x\",0]]");
        assert!(e.contains("index 4).goals[0][5]"), "{e}");
        let e = err("\"radius\": 0.1}}", "\"radius\": -0.1}}");
        assert!(
            e.contains("obstacles[0] (\"s\").dims.radius") && e.contains("> 0"),
            "{e}"
        );
        let e = err("\"cylinder\"", "\"cone\"");
        assert!(e.contains("obstacles[1] (\"c\").type"), "{e}");
        let e = err("[0,0,0.7071068,0.7071068]", "[0,0,0.5,0.5]");
        assert!(
            e.contains("orientation_quat_xyzw") && e.contains("unit"),
            "{e}"
        );
        let e = err("\"set\": \"a\"", "\"set\": \"z\"");
        assert!(e.contains("index 4).set"), "{e}");
        let e = err("\"valid\": true", "\"valid\": 1");
        assert!(e.contains("index 4).valid"), "{e}");
        let e = err("\"index\": 4", "\"index\": -4");
        assert!(e.contains("problem_sets.a[0].index"), "{e}");
        let e = err("\"half_extents\": [0.1,0.2,0.3]", "\"half\": [0.1,0.2,0.3]");
        assert!(e.contains("dims.half_extents: missing"), "{e}");
        let e = err("mbm-panda-problems/v1", "mbm-panda-problems/v2");
        assert!(e.starts_with("format:"), "{e}");
        let e = err("\"panda_joint7\"", "\"panda_joint1\"");
        assert!(e.contains("joint_names[6]") && e.contains("twice"), "{e}");
        let e = err("{\"format\"", "[{\"format\"");
        assert!(e.starts_with("not valid JSON (line"), "{e}");
    }
}
