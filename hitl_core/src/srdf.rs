//! The parts of an SRDF (MoveIt's semantic robot description) that planning needs: planning
//! groups given as chains or joint lists, named group states, and disabled collision pairs.
//! Other elements (end effectors, virtual joints, passive joints, sphere sets) are ignored.

use std::collections::HashMap;

use quick_xml::events::{BytesStart, Event};
use quick_xml::Reader;

use crate::model::RobotModel;

/// Errors reading an SRDF.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SrdfError {
    /// Malformed XML.
    #[error("SRDF XML error at byte {position}: {message}")]
    Xml {
        /// Byte offset.
        position: u64,
        /// The parser's message.
        message: String,
    },
    /// An element lacks a required attribute or has an unparsable one.
    #[error("SRDF <{element}> attribute {attribute:?}: {problem}")]
    Attribute {
        /// Element name.
        element: String,
        /// Attribute name.
        attribute: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// An element outside the place it belongs.
    #[error("SRDF <{element}> must be inside <{parent}>")]
    Misplaced {
        /// The element.
        element: String,
        /// Where it must be.
        parent: &'static str,
    },
    /// The SRDF names a link, joint or group that does not exist.
    #[error("SRDF {what} {name:?} does not exist in the robot model")]
    Unknown {
        /// `"link"`, `"joint"` or `"group"`.
        what: &'static str,
        /// The name.
        name: String,
    },
}

/// A planning group.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Group {
    /// Name.
    pub name: String,
    /// `(base_link, tip_link)` of each `<chain>`.
    pub chains: Vec<(String, String)>,
    /// Names of listed `<joint>`s.
    pub joints: Vec<String>,
}

/// A named configuration of a group.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GroupState {
    /// Name (e.g. `ready`).
    pub name: String,
    /// Group name.
    pub group: String,
    /// Joint values, by joint name.
    pub values: Vec<(String, f64)>,
}

/// A link pair excluded from self-collision checking.
#[derive(Debug, Clone, PartialEq)]
pub struct DisabledCollision {
    /// One link.
    pub link1: String,
    /// The other link.
    pub link2: String,
    /// Why (`Adjacent`, `Never`, …).
    pub reason: String,
}

/// The parsed SRDF.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Srdf {
    /// Robot name.
    pub robot_name: String,
    /// Planning groups.
    pub groups: Vec<Group>,
    /// Named states.
    pub group_states: Vec<GroupState>,
    /// Disabled collision pairs.
    pub disabled_collisions: Vec<DisabledCollision>,
}

fn attr(e: &BytesStart<'_>, name: &'static str) -> Result<Option<String>, SrdfError> {
    let element = String::from_utf8_lossy(e.name().as_ref()).into_owned();
    for a in e.attributes() {
        let a = a.map_err(|err| SrdfError::Attribute {
            element: element.clone(),
            attribute: name,
            problem: err.to_string(),
        })?;
        if a.key.as_ref() == name.as_bytes() {
            let v = a.unescape_value().map_err(|err| SrdfError::Attribute {
                element: element.clone(),
                attribute: name,
                problem: err.to_string(),
            })?;
            return Ok(Some(v.into_owned()));
        }
    }
    Ok(None)
}

fn required(e: &BytesStart<'_>, name: &'static str) -> Result<String, SrdfError> {
    attr(e, name)?.ok_or_else(|| SrdfError::Attribute {
        element: String::from_utf8_lossy(e.name().as_ref()).into_owned(),
        attribute: name,
        problem: "missing".into(),
    })
}

impl Srdf {
    /// Parses an SRDF document.
    pub fn parse(xml: &str) -> Result<Self, SrdfError> {
        let mut reader = Reader::from_str(xml);
        let mut srdf = Srdf::default();
        let mut stack: Vec<Vec<u8>> = Vec::new();
        let mut group: Option<Group> = None;
        let mut state: Option<GroupState> = None;
        loop {
            let ev = reader.read_event().map_err(|err| SrdfError::Xml {
                position: reader.error_position(),
                message: err.to_string(),
            })?;
            let (e, empty) = match &ev {
                Event::Start(e) => (e.clone(), false),
                Event::Empty(e) => (e.clone(), true),
                Event::End(_) => {
                    let closed = stack.pop();
                    if stack.len() == 1 {
                        match closed.as_deref() {
                            Some(b"group") => srdf.groups.extend(group.take()),
                            Some(b"group_state") => srdf.group_states.extend(state.take()),
                            _ => {}
                        }
                    }
                    continue;
                }
                Event::Eof => break,
                _ => continue,
            };
            let name = e.name().as_ref().to_vec();
            let parent = stack.last().map(Vec::as_slice);
            match (parent, name.as_slice()) {
                (None, b"robot") => srdf.robot_name = attr(&e, "name")?.unwrap_or_default(),
                (Some(b"robot"), b"group") if stack.len() == 1 => {
                    let g = Group {
                        name: required(&e, "name")?,
                        ..Group::default()
                    };
                    if empty {
                        srdf.groups.push(g);
                    } else {
                        group = Some(g);
                    }
                }
                (Some(b"robot"), b"group_state") if stack.len() == 1 => {
                    let st = GroupState {
                        name: required(&e, "name")?,
                        group: required(&e, "group")?,
                        values: Vec::new(),
                    };
                    if empty {
                        srdf.group_states.push(st);
                    } else {
                        state = Some(st);
                    }
                }
                (Some(b"robot"), b"disable_collisions") if stack.len() == 1 => {
                    srdf.disabled_collisions.push(DisabledCollision {
                        link1: required(&e, "link1")?,
                        link2: required(&e, "link2")?,
                        reason: attr(&e, "reason")?.unwrap_or_default(),
                    });
                }
                (Some(b"group"), b"chain") if stack.len() == 2 => {
                    if let Some(g) = group.as_mut() {
                        g.chains
                            .push((required(&e, "base_link")?, required(&e, "tip_link")?));
                    }
                }
                (Some(b"group"), b"joint") if stack.len() == 2 => {
                    if let Some(g) = group.as_mut() {
                        g.joints.push(required(&e, "name")?);
                    }
                }
                (Some(b"group_state"), b"joint") if stack.len() == 2 => {
                    let jn = required(&e, "name")?;
                    let raw = required(&e, "value")?;
                    // MoveIt allows several space-separated values for multi-DoF joints; only
                    // single-DoF joints are supported here.
                    let v: f64 = raw.trim().parse().map_err(|_| SrdfError::Attribute {
                        element: "joint".into(),
                        attribute: "value",
                        problem: format!("{raw:?} is not a number"),
                    })?;
                    if !v.is_finite() {
                        return Err(SrdfError::Attribute {
                            element: "joint".into(),
                            attribute: "value",
                            problem: format!("{raw:?} is not finite"),
                        });
                    }
                    if let Some(st) = state.as_mut() {
                        st.values.push((jn, v));
                    }
                }
                (None, _) => {
                    return Err(SrdfError::Misplaced {
                        element: String::from_utf8_lossy(&name).into_owned(),
                        parent: "robot",
                    })
                }
                // Other elements (end_effector, virtual_joint, …) are ignored.
                _ => {}
            }
            if !empty {
                stack.push(name);
            }
        }
        if !stack.is_empty() {
            return Err(SrdfError::Xml {
                position: xml.len() as u64,
                message: format!(
                    "unclosed <{}>",
                    String::from_utf8_lossy(stack.last().map(Vec::as_slice).unwrap_or_default())
                ),
            });
        }
        Ok(srdf)
    }

    /// Checks that every link, joint and group the SRDF names exists in `model`.
    pub fn validate(&self, model: &RobotModel) -> Result<(), SrdfError> {
        let link = |n: &str| {
            model.link_id(n).map(|_| ()).ok_or(SrdfError::Unknown {
                what: "link",
                name: n.to_string(),
            })
        };
        let joint = |n: &str| {
            model.joint_id(n).map(|_| ()).ok_or(SrdfError::Unknown {
                what: "joint",
                name: n.to_string(),
            })
        };
        for g in &self.groups {
            for (b, t) in &g.chains {
                link(b)?;
                link(t)?;
            }
            for j in &g.joints {
                joint(j)?;
            }
        }
        for s in &self.group_states {
            if self.group(&s.group).is_none() {
                return Err(SrdfError::Unknown {
                    what: "group",
                    name: s.group.clone(),
                });
            }
            for (j, _) in &s.values {
                joint(j)?;
            }
        }
        for d in &self.disabled_collisions {
            link(&d.link1)?;
            link(&d.link2)?;
        }
        Ok(())
    }

    /// A group by name.
    pub fn group(&self, name: &str) -> Option<&Group> {
        self.groups.iter().find(|g| g.name == name)
    }

    /// A named state of a group.
    pub fn group_state(&self, group: &str, name: &str) -> Option<&GroupState> {
        self.group_states
            .iter()
            .find(|s| s.group == group && s.name == name)
    }

    /// Writes a named state's values into a full robot configuration (entries for joints the
    /// state does not mention keep their values). Unknown or non-independent joints are
    /// reported as [`SrdfError::Unknown`].
    pub fn apply_state(
        &self,
        model: &RobotModel,
        state: &GroupState,
        q: &mut [f64],
    ) -> Result<(), SrdfError> {
        let by_name: HashMap<&str, usize> =
            model.dof_names().enumerate().map(|(i, n)| (n, i)).collect();
        for (j, v) in &state.values {
            let &i = by_name.get(j.as_str()).ok_or(SrdfError::Unknown {
                what: "joint",
                name: j.clone(),
            })?;
            if let Some(slot) = q.get_mut(i) {
                *slot = *v;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SAMPLE: &str = r#"<?xml version="1.0"?>
<robot name="r">
  <virtual_joint name="v" type="fixed" parent_frame="world" child_link="a"/>
  <group name="arm"><chain base_link="a" tip_link="b"/></group>
  <group name="tool"><joint name="j"></joint><link name="b"/></group>
  <end_effector name="ee" parent_link="b" group="tool"><!-- ignored --></end_effector>
  <group_state name="home" group="arm"><joint name="j" value=" 0.5 "/></group_state>
  <disable_collisions link1="a" link2="b" reason="Adjacent"></disable_collisions>
</robot>"#;

    #[test]
    fn parses_groups_states_and_disabled_pairs() {
        let s = Srdf::parse(SAMPLE).unwrap();
        assert_eq!(s.robot_name, "r");
        assert_eq!(
            s.group("arm").unwrap().chains,
            vec![("a".to_string(), "b".to_string())]
        );
        assert_eq!(s.group("tool").unwrap().joints, vec!["j".to_string()]);
        assert_eq!(
            s.group_state("arm", "home").unwrap().values,
            vec![("j".to_string(), 0.5)]
        );
        assert_eq!(s.disabled_collisions.len(), 1);
        assert_eq!(s.disabled_collisions[0].reason, "Adjacent");
    }

    #[test]
    fn reports_bad_srdf() {
        let e = Srdf::parse(r#"<robot><group_state name="s" group="g"><joint name="j" value="x"/></group_state></robot>"#)
            .unwrap_err();
        assert!(
            matches!(
                &e,
                SrdfError::Attribute {
                    attribute: "value",
                    ..
                }
            ),
            "{e}"
        );
        let e = Srdf::parse(r#"<robot><disable_collisions link1="a"/></robot>"#).unwrap_err();
        assert!(
            matches!(
                &e,
                SrdfError::Attribute {
                    attribute: "link2",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("missing"), "{e}");
        let e = Srdf::parse("<robot><group name='g'>").unwrap_err();
        assert!(matches!(e, SrdfError::Xml { .. }), "{e}");
        let e = Srdf::parse("<model/>").unwrap_err();
        assert!(matches!(e, SrdfError::Misplaced { .. }), "{e}");
        let urdf = r#"<robot name="r"><link name="a"/><link name="b"/>
            <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
            <limit lower="-1" upper="1" velocity="1"/></joint></robot>"#;
        let model = RobotModel::from_urdf_str(urdf).unwrap();
        Srdf::parse(SAMPLE).unwrap().validate(&model).unwrap();
        let bad =
            Srdf::parse(r#"<robot><disable_collisions link1="a" link2="zz"/></robot>"#).unwrap();
        assert_eq!(
            bad.validate(&model).unwrap_err(),
            SrdfError::Unknown {
                what: "link",
                name: "zz".into()
            }
        );
    }
}
