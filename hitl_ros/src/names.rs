//! ROS 2 name validation and expansion (topic, service and action names, node names and
//! namespaces), following the rules of the ROS 2 design article "Topic and Service name mapping".
//!
//! Expansion turns a name as written in a node (`joint_states`, `~/status`, `/plan_tamp`,
//! `{node}/debug`) into a fully qualified name (`/robot_0/joint_states`). It is pure string work:
//! no DDS, no global state. Remapping (see [`crate::args::RemapRule`]) is applied by
//! [`crate::config::NodeConfig::resolve_name`] after expansion.

use thiserror::Error;

/// Why a name is not a valid ROS 2 name.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum NameError {
    /// The name is empty.
    #[error("{kind} must not be empty")]
    Empty {
        /// What was being validated ("node name", "namespace", "topic name").
        kind: &'static str,
    },
    /// The name contains a character outside `[A-Za-z0-9_/~{}]`.
    #[error("{kind} `{name}` contains the character {bad:?}; allowed are letters, digits, `_` and `/` as separator")]
    BadChar {
        /// What was being validated.
        kind: &'static str,
        /// The offending name.
        name: String,
        /// The first offending character.
        bad: char,
    },
    /// A token (the text between two `/`) starts with a digit.
    #[error(
        "{kind} `{name}`: the token `{token}` starts with a digit, which ROS 2 does not allow"
    )]
    TokenStartsWithDigit {
        /// What was being validated.
        kind: &'static str,
        /// The offending name.
        name: String,
        /// The offending token.
        token: String,
    },
    /// Two separators in a row, or a trailing separator.
    #[error("{kind} `{name}` has an empty token (repeated `/` or a trailing `/`)")]
    EmptyToken {
        /// What was being validated.
        kind: &'static str,
        /// The offending name.
        name: String,
    },
    /// `~` appears other than as the whole first token.
    #[error("{kind} `{name}`: `~` is only allowed at the start, as `~` or `~/...`")]
    BadTilde {
        /// What was being validated.
        kind: &'static str,
        /// The offending name.
        name: String,
    },
    /// A namespace that does not start with `/`.
    #[error("namespace `{name}` must be absolute (start with `/`), e.g. `/robot_0`")]
    RelativeNamespace {
        /// The offending namespace.
        name: String,
    },
    /// An unknown or unterminated `{...}` substitution.
    #[error("name `{name}`: unknown or unterminated substitution `{substitution}`; known are {{node}}, {{ns}} and {{namespace}}")]
    BadSubstitution {
        /// The offending name.
        name: String,
        /// The offending substitution text.
        substitution: String,
    },
}

fn check_tokens(kind: &'static str, name: &str, body: &str) -> Result<(), NameError> {
    for token in body.split('/') {
        if token.is_empty() {
            return Err(NameError::EmptyToken {
                kind,
                name: name.to_owned(),
            });
        }
        if let Some(bad) = token
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || *c == '_'))
        {
            return Err(NameError::BadChar {
                kind,
                name: name.to_owned(),
                bad,
            });
        }
        if token.starts_with(|c: char| c.is_ascii_digit()) {
            return Err(NameError::TokenStartsWithDigit {
                kind,
                name: name.to_owned(),
                token: token.to_owned(),
            });
        }
    }
    Ok(())
}

/// Validates a node's base name: `[A-Za-z_][A-Za-z0-9_]*`.
pub fn validate_node_name(name: &str) -> Result<(), NameError> {
    const KIND: &str = "node name";
    if name.is_empty() {
        return Err(NameError::Empty { kind: KIND });
    }
    if name.contains('/') {
        return Err(NameError::BadChar {
            kind: KIND,
            name: name.to_owned(),
            bad: '/',
        });
    }
    check_tokens(KIND, name, name)
}

/// Validates a node namespace: `/` or `/token(/token)*`.
pub fn validate_namespace(namespace: &str) -> Result<(), NameError> {
    const KIND: &str = "namespace";
    if namespace.is_empty() {
        return Err(NameError::Empty { kind: KIND });
    }
    if !namespace.starts_with('/') {
        return Err(NameError::RelativeNamespace {
            name: namespace.to_owned(),
        });
    }
    if namespace == "/" {
        return Ok(());
    }
    check_tokens(KIND, namespace, &namespace[1..])
}

/// Validates a fully qualified topic/service/action name: `/token(/token)*`.
pub fn validate_fully_qualified(name: &str) -> Result<(), NameError> {
    const KIND: &str = "topic name";
    if name.is_empty() {
        return Err(NameError::Empty { kind: KIND });
    }
    match name.strip_prefix('/') {
        Some(body) => check_tokens(KIND, name, body),
        None => Err(NameError::RelativeNamespace {
            name: name.to_owned(),
        }),
    }
}

/// Normalises a namespace given on the command line: a missing leading `/` is an error (as in
/// rcl), a trailing `/` is removed (`/robot_0/` → `/robot_0`).
pub fn normalize_namespace(namespace: &str) -> Result<String, NameError> {
    let trimmed = if namespace.len() > 1 {
        namespace.trim_end_matches('/')
    } else {
        namespace
    };
    let trimmed = if trimmed.is_empty() { "/" } else { trimmed };
    validate_namespace(trimmed)?;
    Ok(trimmed.to_owned())
}

fn join(prefix: &str, rest: &str) -> String {
    if prefix == "/" {
        format!("/{rest}")
    } else {
        format!("{prefix}/{rest}")
    }
}

fn substitute(name: &str, node_name: &str, namespace: &str) -> Result<String, NameError> {
    let mut out = String::with_capacity(name.len());
    let mut rest = name;
    while let Some(start) = rest.find('{') {
        out.push_str(&rest[..start]);
        let after = &rest[start..];
        let Some(end) = after.find('}') else {
            return Err(NameError::BadSubstitution {
                name: name.to_owned(),
                substitution: after.to_owned(),
            });
        };
        match &after[..=end] {
            "{node}" => out.push_str(node_name),
            // A namespace substitution inside a name drops the root's lone `/` so that
            // `{ns}/x` in the root namespace gives `/x`, not `//x`.
            "{ns}" | "{namespace}" => out.push_str(if namespace == "/" { "" } else { namespace }),
            other => {
                return Err(NameError::BadSubstitution {
                    name: name.to_owned(),
                    substitution: other.to_owned(),
                })
            }
        }
        rest = &after[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// Expands a topic, service or action name as written in a node into its fully qualified form.
///
/// - absolute names (`/plan_tamp`) stay as they are;
/// - relative names (`joint_states`) go under the namespace (`/robot_0/joint_states`);
/// - private names (`~`, `~/status`) go under the node (`/robot_0/sim_robot/status`);
/// - `{node}`, `{ns}` and `{namespace}` are substituted first.
///
/// `node_name` and `namespace` must already be valid (see [`validate_node_name`] and
/// [`validate_namespace`]); the result is validated.
pub fn expand(name: &str, node_name: &str, namespace: &str) -> Result<String, NameError> {
    if name.is_empty() {
        return Err(NameError::Empty { kind: "topic name" });
    }
    let name = substitute(name, node_name, namespace)?;
    let expanded = if name == "~" {
        join(namespace, node_name)
    } else if let Some(rest) = name.strip_prefix("~/") {
        join(&join(namespace, node_name), rest)
    } else if name.contains('~') {
        return Err(NameError::BadTilde {
            kind: "topic name",
            name: name.clone(),
        });
    } else if name.starts_with('/') {
        name.clone()
    } else {
        join(namespace, &name)
    };
    // Report errors against the name as the user wrote it where that is clearer.
    validate_fully_qualified(&expanded).map_err(|e| match e {
        NameError::BadChar { kind, bad, .. } => NameError::BadChar {
            kind,
            name: name.clone(),
            bad,
        },
        NameError::EmptyToken { kind, .. } => NameError::EmptyToken {
            kind,
            name: name.clone(),
        },
        other => other,
    })?;
    Ok(expanded)
}

/// The DDS topic name ROS 2 uses for a fully qualified topic name: `rt` + the name
/// (`/robot_0/joint_states` → `rt/robot_0/joint_states`).
pub fn dds_topic_name(fully_qualified: &str) -> String {
    format!("rt{fully_qualified}")
}

/// The fully qualified name of a node: namespace + `/` + name.
pub fn node_fully_qualified_name(node_name: &str, namespace: &str) -> String {
    join(namespace, node_name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_names_go_under_the_namespace() {
        assert_eq!(
            expand("joint_states", "sim", "/robot_0").unwrap(),
            "/robot_0/joint_states"
        );
        assert_eq!(expand("a/b", "sim", "/").unwrap(), "/a/b");
        assert_eq!(
            expand("x", "sim", "/fleet/robot_1").unwrap(),
            "/fleet/robot_1/x"
        );
    }

    #[test]
    fn absolute_names_stay() {
        assert_eq!(
            expand("/plan_tamp", "sim", "/robot_0").unwrap(),
            "/plan_tamp"
        );
    }

    #[test]
    fn private_names_go_under_the_node() {
        assert_eq!(
            expand("~/status", "sim", "/robot_0").unwrap(),
            "/robot_0/sim/status"
        );
        assert_eq!(expand("~", "sim", "/").unwrap(), "/sim");
        assert_eq!(expand("~/a/b", "sim", "/").unwrap(), "/sim/a/b");
    }

    #[test]
    fn substitutions() {
        assert_eq!(
            expand("{node}/debug", "gate", "/r").unwrap(),
            "/r/gate/debug"
        );
        assert!(matches!(
            expand("/{ns}/x", "gate", "/r"),
            Err(NameError::EmptyToken { .. })
        ));
        assert_eq!(expand("{ns}/x", "gate", "/r").unwrap(), "/r/x");
        assert_eq!(expand("{ns}/x", "gate", "/").unwrap(), "/x");
        assert!(matches!(
            expand("{nope}/x", "gate", "/"),
            Err(NameError::BadSubstitution { .. })
        ));
        assert!(matches!(
            expand("{node", "gate", "/"),
            Err(NameError::BadSubstitution { .. })
        ));
    }

    #[test]
    fn invalid_names_are_rejected() {
        assert!(matches!(expand("", "n", "/"), Err(NameError::Empty { .. })));
        assert!(matches!(
            expand("a//b", "n", "/"),
            Err(NameError::EmptyToken { .. })
        ));
        assert!(matches!(
            expand("a/", "n", "/"),
            Err(NameError::EmptyToken { .. })
        ));
        assert!(matches!(
            expand("a-b", "n", "/"),
            Err(NameError::BadChar { bad: '-', .. })
        ));
        assert!(matches!(
            expand("1abc", "n", "/"),
            Err(NameError::TokenStartsWithDigit { .. })
        ));
        assert!(matches!(
            expand("a/~", "n", "/"),
            Err(NameError::BadTilde { .. })
        ));
        assert!(matches!(
            expand("~x", "n", "/"),
            Err(NameError::BadTilde { .. })
        ));
    }

    #[test]
    fn namespaces() {
        assert_eq!(normalize_namespace("/robot_0/").unwrap(), "/robot_0");
        assert_eq!(normalize_namespace("/").unwrap(), "/");
        assert!(matches!(
            normalize_namespace("robot_0"),
            Err(NameError::RelativeNamespace { .. })
        ));
        assert!(normalize_namespace("/a//b").is_err());
        assert!(normalize_namespace("/0robot").is_err());
    }

    #[test]
    fn node_names() {
        assert!(validate_node_name("sim_robot").is_ok());
        assert!(validate_node_name("_x1").is_ok());
        assert!(validate_node_name("1x").is_err());
        assert!(validate_node_name("a/b").is_err());
        assert!(validate_node_name("").is_err());
        assert_eq!(node_fully_qualified_name("n", "/"), "/n");
        assert_eq!(node_fully_qualified_name("n", "/a/b"), "/a/b/n");
    }

    #[test]
    fn dds_names() {
        assert_eq!(
            dds_topic_name("/robot_0/joint_states"),
            "rt/robot_0/joint_states"
        );
    }
}
