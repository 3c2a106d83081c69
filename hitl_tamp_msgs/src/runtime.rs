//! What the generated types rely on: the ROS type-name traits, bounds checking, `wstring`, and
//! the serde helpers that give fixed-size arrays and byte buffers their CDR encoding.

use std::fmt;
use std::marker::PhantomData;

use serde::de::{self, DeserializeOwned, SeqAccess, Visitor};
use serde::ser::{SerializeSeq, SerializeTuple};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The ROS name of a generated type.
///
/// `PACKAGE/NAMESPACE/NAME`, e.g. `hitl_tamp_msgs/msg/ObjectState`,
/// `hitl_tamp_msgs/srv/PlanTamp_Request`, `hitl_tamp_msgs/action/RunEpisode_Goal`.
pub trait RosTypeName {
    /// The ROS package, e.g. `hitl_tamp_msgs`.
    const PACKAGE: &'static str;
    /// `msg`, `srv` or `action`.
    const NAMESPACE: &'static str;
    /// The type name as ROS spells it, e.g. `ObjectState` or `PlanTamp_Request`.
    const NAME: &'static str;

    /// The full ROS type name, e.g. `hitl_tamp_msgs/msg/ObjectState`.
    fn ros_type_name() -> String {
        format!("{}/{}/{}", Self::PACKAGE, Self::NAMESPACE, Self::NAME)
    }

    /// The DDS type name ROS 2 uses on the wire, e.g. `hitl_tamp_msgs::msg::dds_::ObjectState_`.
    fn dds_type_name() -> String {
        format!(
            "{}::{}::dds_::{}_",
            Self::PACKAGE,
            Self::NAMESPACE,
            Self::NAME
        )
    }
}

/// `ros2_client::Message` when the `ros2-client` feature is on, nothing otherwise; lets
/// [`InterfaceType`] carry that bound only when it exists.
#[cfg(feature = "ros2-client")]
pub trait MaybeRos2ClientMessage: ros2_client::Message {}
#[cfg(feature = "ros2-client")]
impl<T: ros2_client::Message> MaybeRos2ClientMessage for T {}
/// `ros2_client::Message` when the `ros2-client` feature is on, nothing otherwise; lets
/// [`InterfaceType`] carry that bound only when it exists.
#[cfg(not(feature = "ros2-client"))]
pub trait MaybeRos2ClientMessage {}
#[cfg(not(feature = "ros2-client"))]
impl<T> MaybeRos2ClientMessage for T {}

/// What every generated struct is: named, validatable, serde-(de)serializable, defaultable.
pub trait InterfaceType:
    RosTypeName
    + Validate
    + Serialize
    + DeserializeOwned
    + Clone
    + Default
    + fmt::Debug
    + PartialEq
    + Send
    + Sync
    + MaybeRos2ClientMessage
    + 'static
{
}

impl<T> InterfaceType for T where
    T: RosTypeName
        + Validate
        + Serialize
        + DeserializeOwned
        + Clone
        + Default
        + fmt::Debug
        + PartialEq
        + Send
        + Sync
        + MaybeRos2ClientMessage
        + 'static
{
}

/// A message type (`msg/`), usable on a topic.
pub trait RosMessage: InterfaceType {
    /// The type name to create a ros2-client topic with:
    /// `node.create_topic(&name, ObjectStateArray::message_type_name(), &qos)`.
    #[cfg(feature = "ros2-client")]
    fn message_type_name() -> ros2_client::MessageTypeName {
        ros2_client::MessageTypeName::new(Self::PACKAGE, Self::NAME)
    }
}

/// A service (`srv/`), implemented by the generated marker type (e.g. `srv::PlanTamp`).
pub trait RosService {
    /// The request type (e.g. `PlanTampRequest`).
    type Request: InterfaceType;
    /// The response type (e.g. `PlanTampResponse`).
    type Response: InterfaceType;
    /// The ROS package.
    const PACKAGE: &'static str;
    /// The service name, e.g. `PlanTamp`.
    const NAME: &'static str;

    /// The full ROS type name, e.g. `hitl_tamp_msgs/srv/PlanTamp`.
    fn ros_type_name() -> String {
        format!("{}/srv/{}", Self::PACKAGE, Self::NAME)
    }

    /// The type name to create a ros2-client server or client with:
    /// `node.create_server::<PlanTampRequest, PlanTampResponse>(mapping, &name,
    /// &PlanTamp::service_type_name(), qos.clone(), qos)`.
    #[cfg(feature = "ros2-client")]
    fn service_type_name() -> ros2_client::ServiceTypeName {
        ros2_client::ServiceTypeName::new(Self::PACKAGE, Self::NAME)
    }
}

/// An action (`action/`), implemented by the generated marker type (e.g. `action::RunEpisode`).
pub trait RosAction {
    /// The goal type (e.g. `RunEpisodeGoal`).
    type Goal: InterfaceType;
    /// The result type.
    type Result: InterfaceType;
    /// The feedback type.
    type Feedback: InterfaceType;
    /// Request of the `_action/send_goal` service: goal id + goal.
    type SendGoalRequest: InterfaceType;
    /// Response of the `_action/send_goal` service: accepted + stamp.
    type SendGoalResponse: InterfaceType;
    /// Request of the `_action/get_result` service: goal id.
    type GetResultRequest: InterfaceType;
    /// Response of the `_action/get_result` service: status + result.
    type GetResultResponse: InterfaceType;
    /// Message of the `_action/feedback` topic: goal id + feedback.
    type FeedbackMessage: InterfaceType;
    /// The ROS package.
    const PACKAGE: &'static str;
    /// The action name, e.g. `RunEpisode`.
    const NAME: &'static str;

    /// The full ROS type name, e.g. `hitl_tamp_msgs/action/RunEpisode`.
    fn ros_type_name() -> String {
        format!("{}/action/{}", Self::PACKAGE, Self::NAME)
    }

    /// The type name to create a ros2-client action server or client with:
    /// `node.create_action_server::<RunEpisodeGoal, RunEpisodeResult, RunEpisodeFeedback>(
    /// mapping, &name, &RunEpisode::action_type_name(), qos)`.
    #[cfg(feature = "ros2-client")]
    fn action_type_name() -> ros2_client::ActionTypeName {
        ros2_client::ActionTypeName::new(Self::PACKAGE, Self::NAME)
    }
}

/// Checks the bounds the IDL declares (`string<=N`, `wstring<=N`, `T[<=N]`), recursively
/// through nested types generated by this crate.
///
/// Bounds are **not** enforced on construction or serialization (the fields are plain public
/// `String`s and `Vec`s): a node calls `validate()` on what it is about to publish and on what
/// it receives from outside. Nested standard types (from `ros2-interfaces-jazzy-serde`) declare
/// no bounds and are not visited.
pub trait Validate {
    /// `Ok` when every bound holds, else the first violation with its field path.
    fn validate(&self) -> Result<(), BoundsError>;
}

/// Which bound a [`BoundsError`] is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BoundKind {
    /// `string<=N`: the length in bytes (UTF-8).
    StringBytes,
    /// `wstring<=N`: the length in UTF-16 code units.
    WStringUnits,
    /// `T[<=N]`: the number of elements.
    SequenceLength,
}

impl fmt::Display for BoundKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            BoundKind::StringBytes => "string length in bytes",
            BoundKind::WStringUnits => "wstring length in UTF-16 units",
            BoundKind::SequenceLength => "sequence length",
        })
    }
}

/// A declared bound that a value exceeds.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{path}: {kind} is {actual}, more than the bound {bound}")]
pub struct BoundsError {
    /// Path of the offending field from the validated value, e.g. `plan[2].args[0]`.
    pub path: String,
    /// Which bound.
    pub kind: BoundKind,
    /// The declared bound `N`.
    pub bound: u64,
    /// The actual length.
    pub actual: u64,
}

impl BoundsError {
    /// Prefixes the path with a field name (used by generated code while the error bubbles up).
    pub fn in_field(mut self, name: &str) -> Self {
        self.path = if self.path.is_empty() || self.path.starts_with('[') {
            format!("{name}{}", self.path)
        } else {
            format!("{name}.{}", self.path)
        };
        self
    }

    /// Prefixes the path with an element index.
    pub fn at_index(mut self, index: usize) -> Self {
        self.path = if self.path.is_empty() || self.path.starts_with('[') {
            format!("[{index}]{}", self.path)
        } else {
            format!("[{index}].{}", self.path)
        };
        self
    }
}

/// Checks `string<=bound`.
pub fn check_str(value: &str, bound: u64) -> Result<(), BoundsError> {
    check(BoundKind::StringBytes, value.len(), bound)
}

/// Checks `wstring<=bound`.
pub fn check_wstr(value: &WString, bound: u64) -> Result<(), BoundsError> {
    check(BoundKind::WStringUnits, value.utf16_len(), bound)
}

/// Checks `T[<=bound]`.
pub fn check_len(len: usize, bound: u64) -> Result<(), BoundsError> {
    check(BoundKind::SequenceLength, len, bound)
}

fn check(kind: BoundKind, actual: usize, bound: u64) -> Result<(), BoundsError> {
    let actual = actual as u64;
    if actual > bound {
        Err(BoundsError {
            path: String::new(),
            kind,
            bound,
            actual,
        })
    } else {
        Ok(())
    }
}

/// A ROS `wstring`: text that goes over the wire as UTF-16 code units.
///
/// CDR: a `u32` count of UTF-16 units followed by the units (no terminator), the encoding
/// ros2-client's `WString` uses. Held as a Rust `String`, so it is always valid Unicode; a
/// received value with unpaired surrogates fails to deserialize.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Default)]
pub struct WString(pub String);

impl WString {
    /// The text.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Length in UTF-16 code units (what `wstring<=N` bounds).
    pub fn utf16_len(&self) -> usize {
        self.0.encode_utf16().count()
    }
}

impl From<&str> for WString {
    fn from(s: &str) -> Self {
        WString(s.to_owned())
    }
}

impl From<String> for WString {
    fn from(s: String) -> Self {
        WString(s)
    }
}

impl fmt::Display for WString {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl Serialize for WString {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut seq = serializer.serialize_seq(Some(self.utf16_len()))?;
        for unit in self.0.encode_utf16() {
            seq.serialize_element(&unit)?;
        }
        seq.end()
    }
}

impl<'de> Deserialize<'de> for WString {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct WStringVisitor;
        impl<'de> Visitor<'de> for WStringVisitor {
            type Value = WString;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a sequence of UTF-16 code units")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<WString, A::Error> {
                let mut units: Vec<u16> = Vec::with_capacity(seq.size_hint().unwrap_or(0));
                while let Some(unit) = seq.next_element()? {
                    units.push(unit);
                }
                String::from_utf16(&units)
                    .map(WString)
                    .map_err(|_| de::Error::custom("wstring is not valid UTF-16"))
            }
        }
        deserializer.deserialize_seq(WStringVisitor)
    }
}

/// Serde helper for `T[N]` fields: a tuple of exactly `N` elements, i.e. no length prefix in
/// CDR (as fixed-size IDL arrays are encoded), for any `N`.
pub mod fixed_array {
    use super::*;

    /// Serializes the elements as a tuple.
    pub fn serialize<S, T, const N: usize>(array: &[T; N], serializer: S) -> Result<S::Ok, S::Error>
    where
        S: Serializer,
        T: Serialize,
    {
        let mut tuple = serializer.serialize_tuple(N)?;
        for element in array {
            tuple.serialize_element(element)?;
        }
        tuple.end()
    }

    /// Deserializes exactly `N` elements.
    pub fn deserialize<'de, D, T, const N: usize>(deserializer: D) -> Result<[T; N], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de>,
    {
        struct ArrayVisitor<T, const N: usize>(PhantomData<T>);
        impl<'de, T: Deserialize<'de>, const N: usize> Visitor<'de> for ArrayVisitor<T, N> {
            type Value = [T; N];
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "an array of exactly {N} elements")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[T; N], A::Error> {
                let mut elements = Vec::with_capacity(N);
                for i in 0..N {
                    match seq.next_element()? {
                        Some(e) => elements.push(e),
                        None => return Err(de::Error::invalid_length(i, &self)),
                    }
                }
                if seq.next_element::<de::IgnoredAny>()?.is_some() {
                    return Err(de::Error::invalid_length(N + 1, &self));
                }
                elements
                    .try_into()
                    .map_err(|_| de::Error::invalid_length(N, &self))
            }
        }
        deserializer.deserialize_tuple(N, ArrayVisitor::<T, N>(PhantomData))
    }
}

/// Serde helper for `uint8[]` / `byte[]` / `char[]` sequences (bounded or not): the bytes go
/// through `serialize_bytes` / `deserialize_byte_buf`, which CDR (cdr-encoding 0.11) writes as
/// a `u32` length and one bulk copy, byte-identical to a sequence of `u8` written element by
/// element, at memcpy speed. Self-describing formats (JSON) get a plain array of numbers.
pub mod byte_seq {
    use super::*;

    /// Serializes the bytes in one piece.
    pub fn serialize<S: Serializer>(bytes: &[u8], serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_bytes(bytes)
    }

    /// Deserializes the bytes in one piece (or element by element from formats that have no
    /// byte strings).
    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Vec<u8>, D::Error> {
        struct BytesVisitor;
        impl<'de> Visitor<'de> for BytesVisitor {
            type Value = Vec<u8>;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a byte buffer")
            }
            fn visit_bytes<E: de::Error>(self, v: &[u8]) -> Result<Vec<u8>, E> {
                Ok(v.to_vec())
            }
            fn visit_byte_buf<E: de::Error>(self, v: Vec<u8>) -> Result<Vec<u8>, E> {
                Ok(v)
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<u8>, A::Error> {
                let mut bytes = Vec::with_capacity(seq.size_hint().unwrap_or(0));
                while let Some(b) = seq.next_element()? {
                    bytes.push(b);
                }
                Ok(bytes)
            }
        }
        deserializer.deserialize_byte_buf(BytesVisitor)
    }
}
