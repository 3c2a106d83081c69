//! Messages from JSON the way `ros2 topic pub` takes YAML: the fields given override the
//! message's defaults, so `{"twist": {"linear": {"x": 0.1}}}` is a whole TwistStamped. A field
//! the type does not have is an error (a typo must not silently publish zeros).

use anyhow::{anyhow, bail, Context as _, Result};
use serde::{de::DeserializeOwned, Serialize};
use serde_json::Value;

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a bool",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn field_path(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_owned()
    } else {
        format!("{path}.{key}")
    }
}

/// Overlays `patch` onto `base` (the serialised default message): objects merge field by field,
/// everything else replaces. Unknown fields and kind mismatches are errors naming the field.
pub fn overlay(base: &mut Value, patch: &Value, path: &str) -> Result<()> {
    match (base, patch) {
        (Value::Object(fields), Value::Object(given)) => {
            for (key, value) in given {
                let here = field_path(path, key);
                match fields.get_mut(key) {
                    Some(slot) => overlay(slot, value, &here)?,
                    None => {
                        let known: Vec<&str> = fields.keys().map(String::as_str).collect();
                        bail!(
                            "unknown field `{here}`; the fields here are: {}",
                            known.join(", ")
                        );
                    }
                }
            }
            Ok(())
        }
        (Value::Object(_), other) => {
            bail!(
                "`{}` must be an object, not {}",
                if path.is_empty() { "the message" } else { path },
                kind(other)
            )
        }
        (Value::Array(_), other) if !other.is_array() => {
            bail!("`{path}` must be an array, not {}", kind(other))
        }
        (Value::Number(_), other) if !other.is_number() => {
            bail!("`{path}` must be a number, not {}", kind(other))
        }
        (Value::String(_), other) if !other.is_string() => {
            bail!("`{path}` must be a string, not {}", kind(other))
        }
        (Value::Bool(_), other) if !other.is_boolean() => {
            bail!("`{path}` must be true or false, not {}", kind(other))
        }
        (slot, value) => {
            *slot = value.clone();
            Ok(())
        }
    }
}

/// The full JSON of a message of type `M` from user JSON text (fields override defaults).
pub fn message_value<M: Default + Serialize + DeserializeOwned>(
    text: &str,
    type_name: &str,
) -> Result<Value> {
    let patch: Value = serde_json::from_str(text)
        .with_context(|| format!("malformed JSON message for {type_name}"))?;
    let mut value =
        serde_json::to_value(M::default()).context("serialising the default message")?;
    overlay(&mut value, &patch, "")
        .with_context(|| format!("the JSON does not fit {type_name}"))?;
    // Check it now, so errors (out-of-range integers, bad array items) show before anything is
    // published.
    decode::<M>(&value, type_name)?;
    Ok(value)
}

/// Decodes a full message value.
pub fn decode<M: DeserializeOwned>(value: &Value, type_name: &str) -> Result<M> {
    M::deserialize(value).map_err(|e| anyhow!("the JSON does not fit {type_name}: {e}"))
}

/// Sets `header.stamp` (if the message has one) to `sec`/`nanosec`.
pub fn set_stamp(value: &mut Value, sec: i32, nanosec: u32) -> bool {
    match value.pointer_mut("/header/stamp") {
        Some(Value::Object(stamp)) => {
            stamp.insert("sec".into(), sec.into());
            stamp.insert("nanosec".into(), nanosec.into());
            true
        }
        _ => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_interfaces_jazzy_serde::{
        geometry_msgs::msg::TwistStamped, std_msgs::msg::Float64MultiArray,
    };

    #[test]
    fn partial_messages_fill_defaults() {
        let v = message_value::<TwistStamped>(
            r#"{"twist": {"linear": {"x": 0.5}}, "header": {"frame_id": "base"}}"#,
            "T",
        )
        .unwrap();
        let m: TwistStamped = decode(&v, "T").unwrap();
        assert_eq!(m.twist.linear.x, 0.5);
        assert_eq!(m.twist.angular.z, 0.0);
        assert_eq!(m.header.frame_id, "base");
    }

    #[test]
    fn arrays_replace() {
        let v = message_value::<Float64MultiArray>(r#"{"data": [1, 2.5, -3]}"#, "F").unwrap();
        let m: Float64MultiArray = decode(&v, "F").unwrap();
        assert_eq!(m.data, [1.0, 2.5, -3.0]);
    }

    #[test]
    fn errors_name_the_field() {
        let e =
            message_value::<TwistStamped>(r#"{"twist": {"linaer": {"x": 1}}}"#, "T").unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("twist.linaer") && msg.contains("angular, linear"),
            "{msg}"
        );
        let e = message_value::<TwistStamped>(r#"{"twist": 3}"#, "T").unwrap_err();
        assert!(
            format!("{e:#}").contains("`twist` must be an object"),
            "{e:#}"
        );
        let e = message_value::<TwistStamped>(r#"{"twist": {"linear": {"x": "fast"}}}"#, "T")
            .unwrap_err();
        assert!(format!("{e:#}").contains("twist.linear.x"), "{e:#}");
        let e = message_value::<Float64MultiArray>(r#"{"data": 1}"#, "F").unwrap_err();
        assert!(format!("{e:#}").contains("must be an array"), "{e:#}");
        let e = message_value::<Float64MultiArray>(r#"{"data": ["a"]}"#, "F").unwrap_err();
        assert!(format!("{e:#}").contains("does not fit"), "{e:#}");
        let e = message_value::<Float64MultiArray>("[1, 2", "F").unwrap_err();
        assert!(format!("{e:#}").contains("malformed JSON"), "{e:#}");
        let e = message_value::<Float64MultiArray>("[1, 2]", "F").unwrap_err();
        assert!(format!("{e:#}").contains("must be an object"), "{e:#}");
    }

    #[test]
    fn doubles_parse_to_the_nearest_value() {
        // The default serde_json parser gives 0.9238795325112868 here (1 ulp off).
        let v = message_value::<Float64MultiArray>(
            r#"{"data": [0.9238795325112867, 0.1, 1e-300]}"#,
            "F",
        )
        .unwrap();
        let m: Float64MultiArray = decode(&v, "F").unwrap();
        assert_eq!(m.data, [0.923_879_532_511_286_7, 0.1, 1e-300]);
        assert_eq!(
            serde_json::to_string(&m.data).unwrap(),
            "[0.9238795325112867,0.1,1e-300]"
        );
    }

    #[test]
    fn stamps() {
        let mut v = message_value::<TwistStamped>("{}", "T").unwrap();
        assert!(set_stamp(&mut v, 12, 34));
        let m: TwistStamped = decode(&v, "T").unwrap();
        assert_eq!((m.header.stamp.sec, m.header.stamp.nanosec), (12, 34));
        let mut v = message_value::<Float64MultiArray>("{}", "F").unwrap();
        assert!(!set_stamp(&mut v, 1, 2));
    }
}
