//! Success conditions, point references and goal literals.
//!
//! A *point reference* names a point of the scene: `"object"` is the object's origin and
//! `"object.site"` one of its sites (on the object or on one of its joints' links).

use serde::Deserialize;

/// One success check on a world state. Distances in metres, angles in radians; every
/// inequality is strict, as in the task definitions it reproduces.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "check", rename_all = "snake_case", deny_unknown_fields)]
pub enum Condition {
    /// `|dx| < tolerance_m` and `|dy| < tolerance_m` between the two objects' origins.
    XyAligned {
        /// The object placed.
        object: String,
        /// The reference object.
        target: String,
        /// Per-axis tolerance, metres.
        tolerance_m: f64,
    },
    /// Horizontal distance between the origins below `max_m`.
    XyDistanceBelow {
        /// The object placed.
        object: String,
        /// The reference object.
        target: String,
        /// Largest horizontal distance, metres.
        max_m: f64,
    },
    /// Origin height above the table top greater than `min_m`.
    HeightAboveTable {
        /// The object.
        object: String,
        /// Smallest height over the table top, metres.
        min_m: f64,
    },
    /// Origin height above the table top less than `max_m`.
    HeightBelowTable {
        /// The object.
        object: String,
        /// Largest height over the table top, metres.
        max_m: f64,
    },
    /// The object is not held by the gripper.
    NotGrasped {
        /// The object.
        object: String,
    },
    /// The two bodies are in contact (`gripper` names the robot's fingers).
    Touching {
        /// One object.
        a: String,
        /// The other.
        b: String,
    },
    /// The two bodies are not in contact (`gripper` names the robot's fingers).
    NotTouching {
        /// One object.
        a: String,
        /// The other.
        b: String,
    },
    /// A joint of `object` is below `max_rad`.
    JointBelow {
        /// The articulated object.
        object: String,
        /// Its joint.
        joint: String,
        /// Bound, radians.
        max_rad: f64,
    },
    /// A joint of `object` is above `min_rad`.
    JointAbove {
        /// The articulated object.
        object: String,
        /// Its joint.
        joint: String,
        /// Bound, radians.
        min_rad: f64,
    },
    /// Horizontal (xy) distance between two points below `max_m`.
    PointXyDistanceBelow {
        /// A point reference.
        a: String,
        /// A point reference.
        b: String,
        /// Bound, metres.
        max_m: f64,
    },
    /// Distance between two points below `max_m`.
    PointDistanceBelow {
        /// A point reference.
        a: String,
        /// A point reference.
        b: String,
        /// Bound, metres.
        max_m: f64,
    },
    /// `z(upper) > z(lower) + min_m`.
    PointAbove {
        /// The point that must be higher.
        upper: String,
        /// The point that must be lower.
        lower: String,
        /// Required height difference, metres (default 0).
        #[serde(default)]
        min_m: f64,
    },
    /// `|z(point) − (z(reference) + offset_m)| < tolerance_m`.
    RelativeHeightNear {
        /// The point measured.
        point: String,
        /// The reference point.
        reference: String,
        /// Expected height over the reference, metres.
        offset_m: f64,
        /// Tolerance, metres.
        tolerance_m: f64,
    },
    /// The direction from `from` to `to` is within `max_rad` of world +z.
    TiltBelow {
        /// Lower point of the axis.
        from: String,
        /// Upper point of the axis.
        to: String,
        /// Largest angle to the vertical, radians.
        max_rad: f64,
    },
    /// For every pair `[a, b]`, the points lie on opposite sides of the line through
    /// `line_from` and `line_to`: `((a − f) × d) · ((b − f) × d) < 0` with `d = line_to −
    /// line_from` (e.g. a rod between both pairs of opposite walls of its mount).
    LineSeparates {
        /// A point on the line.
        line_from: String,
        /// Another point on the line.
        line_to: String,
        /// Pairs of points that must be on opposite sides (at least one pair).
        pairs: Vec<[String; 2]>,
    },
    /// Distance from `point` to the (infinite) line through `line_from` and `line_to` below
    /// `max_m`.
    PointNearLine {
        /// The point.
        point: String,
        /// A point on the line.
        line_from: String,
        /// Another point on the line.
        line_to: String,
        /// Bound, metres.
        max_m: f64,
    },
    /// The projection of `point` on the segment from `from` to `to`, as a fraction of its
    /// length from `from`, lies strictly between `min_fraction` and `max_fraction`.
    PointAlongSegment {
        /// The point.
        point: String,
        /// Start of the segment (fraction 0).
        from: String,
        /// End of the segment (fraction 1).
        to: String,
        /// Lower bound (exclusive).
        min_fraction: f64,
        /// Upper bound (exclusive).
        max_fraction: f64,
    },
}

/// What a condition refers to, for validation.
pub(crate) struct Refs<'a> {
    /// Object names (origins or bodies).
    pub objects: Vec<&'a str>,
    /// Point references (`object` or `object.site`).
    pub points: Vec<&'a str>,
    /// Contact bodies (objects, `table` or `gripper`).
    pub bodies: Vec<&'a str>,
    /// (object, joint).
    pub joints: Vec<(&'a str, &'a str)>,
}

impl Condition {
    pub(crate) fn refs(&self) -> Refs<'_> {
        let mut r = Refs {
            objects: Vec::new(),
            points: Vec::new(),
            bodies: Vec::new(),
            joints: Vec::new(),
        };
        match self {
            Condition::XyAligned { object, target, .. }
            | Condition::XyDistanceBelow { object, target, .. } => {
                r.objects = vec![object, target];
            }
            Condition::HeightAboveTable { object, .. }
            | Condition::HeightBelowTable { object, .. }
            | Condition::NotGrasped { object } => r.objects = vec![object],
            Condition::Touching { a, b } | Condition::NotTouching { a, b } => {
                r.bodies = vec![a, b];
            }
            Condition::JointBelow { object, joint, .. }
            | Condition::JointAbove { object, joint, .. } => {
                r.objects = vec![object];
                r.joints = vec![(object, joint)];
            }
            Condition::PointXyDistanceBelow { a, b, .. }
            | Condition::PointDistanceBelow { a, b, .. } => r.points = vec![a, b],
            Condition::PointAbove { upper, lower, .. } => r.points = vec![upper, lower],
            Condition::RelativeHeightNear {
                point, reference, ..
            } => r.points = vec![point, reference],
            Condition::TiltBelow { from, to, .. } => r.points = vec![from, to],
            Condition::LineSeparates {
                line_from,
                line_to,
                pairs,
            } => {
                r.points = vec![line_from, line_to];
                r.points.extend(pairs.iter().flatten().map(String::as_str));
            }
            Condition::PointNearLine {
                point,
                line_from,
                line_to,
                ..
            } => r.points = vec![point, line_from, line_to],
            Condition::PointAlongSegment {
                point, from, to, ..
            } => r.points = vec![point, from, to],
        }
        r
    }

    /// Numbers that must be finite and > 0, with their field names.
    pub(crate) fn positive_fields(&self) -> Vec<(&'static str, f64)> {
        match *self {
            Condition::XyAligned { tolerance_m, .. } => vec![("tolerance_m", tolerance_m)],
            Condition::XyDistanceBelow { max_m, .. }
            | Condition::PointXyDistanceBelow { max_m, .. }
            | Condition::PointDistanceBelow { max_m, .. }
            | Condition::PointNearLine { max_m, .. } => vec![("max_m", max_m)],
            Condition::RelativeHeightNear { tolerance_m, .. } => {
                vec![("tolerance_m", tolerance_m)]
            }
            Condition::TiltBelow { max_rad, .. } => vec![("max_rad", max_rad)],
            _ => Vec::new(),
        }
    }

    /// Numbers that must be finite (any sign), with their field names.
    pub(crate) fn finite_fields(&self) -> Vec<(&'static str, f64)> {
        match *self {
            Condition::HeightAboveTable { min_m, .. } => vec![("min_m", min_m)],
            Condition::HeightBelowTable { max_m, .. } => vec![("max_m", max_m)],
            Condition::JointBelow { max_rad, .. } => vec![("max_rad", max_rad)],
            Condition::JointAbove { min_rad, .. } => vec![("min_rad", min_rad)],
            Condition::PointAbove { min_m, .. } => vec![("min_m", min_m)],
            Condition::RelativeHeightNear { offset_m, .. } => vec![("offset_m", offset_m)],
            Condition::PointAlongSegment {
                min_fraction,
                max_fraction,
                ..
            } => vec![
                ("min_fraction", min_fraction),
                ("max_fraction", max_fraction),
            ],
            _ => Vec::new(),
        }
    }

    /// The name of the check as written in task files (`xy_aligned`, `joint_below`, …).
    pub fn check_name(&self) -> &'static str {
        match self {
            Condition::XyAligned { .. } => "xy_aligned",
            Condition::XyDistanceBelow { .. } => "xy_distance_below",
            Condition::HeightAboveTable { .. } => "height_above_table",
            Condition::HeightBelowTable { .. } => "height_below_table",
            Condition::NotGrasped { .. } => "not_grasped",
            Condition::Touching { .. } => "touching",
            Condition::NotTouching { .. } => "not_touching",
            Condition::JointBelow { .. } => "joint_below",
            Condition::JointAbove { .. } => "joint_above",
            Condition::PointXyDistanceBelow { .. } => "point_xy_distance_below",
            Condition::PointDistanceBelow { .. } => "point_distance_below",
            Condition::PointAbove { .. } => "point_above",
            Condition::RelativeHeightNear { .. } => "relative_height_near",
            Condition::TiltBelow { .. } => "tilt_below",
            Condition::LineSeparates { .. } => "line_separates",
            Condition::PointNearLine { .. } => "point_near_line",
            Condition::PointAlongSegment { .. } => "point_along_segment",
        }
    }

    /// A one-line description for people and logs, e.g.
    /// `|xy(coffee_pod) − xy(coffee_machine.holder_axis)| < 0.0052 m`.
    pub fn describe(&self) -> String {
        match self {
            Condition::XyAligned {
                object,
                target,
                tolerance_m,
            } => format!("|dx|, |dy| between {object} and {target} < {tolerance_m} m"),
            Condition::XyDistanceBelow {
                object,
                target,
                max_m,
            } => format!("|xy({object}) − xy({target})| < {max_m} m"),
            Condition::HeightAboveTable { object, min_m } => {
                format!("z({object}) > table + {min_m} m")
            }
            Condition::HeightBelowTable { object, max_m } => {
                format!("z({object}) < table + {max_m} m")
            }
            Condition::NotGrasped { object } => format!("{object} not grasped"),
            Condition::Touching { a, b } => format!("{a} touches {b}"),
            Condition::NotTouching { a, b } => format!("{a} does not touch {b}"),
            Condition::JointBelow {
                object,
                joint,
                max_rad,
            } => format!("{object}.{joint} < {max_rad} rad"),
            Condition::JointAbove {
                object,
                joint,
                min_rad,
            } => format!("{object}.{joint} > {min_rad} rad"),
            Condition::PointXyDistanceBelow { a, b, max_m } => {
                format!("|xy({a}) − xy({b})| < {max_m} m")
            }
            Condition::PointDistanceBelow { a, b, max_m } => format!("|{a} − {b}| < {max_m} m"),
            Condition::PointAbove {
                upper,
                lower,
                min_m,
            } => format!("z({upper}) > z({lower}) + {min_m} m"),
            Condition::RelativeHeightNear {
                point,
                reference,
                offset_m,
                tolerance_m,
            } => format!("|z({point}) − (z({reference}) + {offset_m})| < {tolerance_m} m"),
            Condition::TiltBelow { from, to, max_rad } => {
                format!("angle({from} → {to}, +z) < {max_rad} rad")
            }
            Condition::LineSeparates {
                line_from,
                line_to,
                pairs,
            } => {
                let p: Vec<String> = pairs.iter().map(|[a, b]| format!("{a} | {b}")).collect();
                format!("line {line_from} → {line_to} between {}", p.join(", "))
            }
            Condition::PointNearLine {
                point,
                line_from,
                line_to,
                max_m,
            } => format!("distance({point}, line {line_from} → {line_to}) < {max_m} m"),
            Condition::PointAlongSegment {
                point,
                from,
                to,
                min_fraction,
                max_fraction,
            } => format!(
                "{min_fraction} < projection of {point} along {from} → {to} < {max_fraction}"
            ),
        }
    }
}

/// A point reference split into its object and optional site.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PointRef<'a> {
    /// The object.
    pub object: &'a str,
    /// The site, or `None` for the object's origin.
    pub site: Option<&'a str>,
}

impl<'a> PointRef<'a> {
    /// Splits `object` or `object.site`.
    pub fn parse(text: &'a str) -> Result<Self, String> {
        let mut it = text.split('.');
        let object = it.next().unwrap_or_default().trim();
        let site = it.next().map(str::trim);
        if it.next().is_some() {
            return Err(format!("{text:?}: a point is `object` or `object.site`"));
        }
        if object.is_empty() || site.is_some_and(str::is_empty) {
            return Err(format!("{text:?}: empty object or site name"));
        }
        Ok(Self { object, site })
    }
}

/// A goal literal parsed: `Attached(square_nut, square_peg)` → predicate `Attached`, arguments
/// `[square_nut, square_peg]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Literal {
    /// The predicate.
    pub predicate: String,
    /// Its arguments (object names).
    pub args: Vec<String>,
}

/// The predicate of the paper's `attach` action effects (`Attached(o, o')`).
pub const ATTACHED: &str = "Attached";

impl Literal {
    /// Parses `Name(arg, …)` (identifiers; zero or more arguments).
    pub fn parse(text: &str) -> Result<Self, String> {
        let ident = |s: &str| {
            let mut ch = s.chars();
            ch.next()
                .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && ch.all(|c| c.is_ascii_alphanumeric() || c == '_')
        };
        let t = text.trim();
        let (name, rest) = t
            .split_once('(')
            .ok_or_else(|| format!("{text:?}: expected `Predicate(arg, ...)`"))?;
        let inner = rest
            .strip_suffix(')')
            .ok_or_else(|| format!("{text:?}: missing closing parenthesis"))?;
        let name = name.trim();
        if !ident(name) {
            return Err(format!("{text:?}: {name:?} is not a predicate name"));
        }
        let args: Vec<String> = if inner.trim().is_empty() {
            Vec::new()
        } else {
            inner.split(',').map(|a| a.trim().to_string()).collect()
        };
        if let Some(bad) = args.iter().find(|a| !ident(a)) {
            return Err(format!("{text:?}: {bad:?} is not an object name"));
        }
        Ok(Self {
            predicate: name.to_string(),
            args,
        })
    }
}
