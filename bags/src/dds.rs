//! Serialized samples straight from and to DDS (feature `node`), so a recorder stores exactly
//! the CDR bytes it received, with no decode/encode round trip.
//!
//! ros2-client's `Subscription<M>` always deserializes into `M`. Here a rustdds
//! `SimpleDataReader` is made with an adapter whose "decoding" keeps the payload bytes as they
//! are: [`RawSample`] = the RTPS serialized payload with its encapsulation header put back in
//! front. rustdds hands adapters the payload without the 4-byte header, only the
//! representation identifier, so the header is rebuilt as identifier + options `00 00`; the
//! options bytes of the sender (XCDR1 senders set them to 0, some put padding counts there,
//! which CDR readers ignore) are therefore not kept. Everything after the header is the sender's
//! bytes. [`RawWriter`] is the reverse, for drivers and benchmarks that publish prepared bytes.
//!
//! Readers and writers are created on the node's DDS participant with the topic the node
//! resolves (namespace, remaps), in their own DDS subscriber/publisher. They match ROS 2 peers
//! like any other, but ros2-client does not list them in the node's `ros_discovery_info`
//! (`ros2 node info` does not show them).

use hitl_ros::node::RosNode;
use ros2_client::dds::rustdds::{
    self,
    bytes::Bytes,
    dds::CreateError,
    no_key::{self, DeserializerAdapter, SerializerAdapter},
    QosPolicies, RepresentationIdentifier,
};
use ros2_client::{MessageTypeName, Name, QosProfile};

use crate::cdr::CDR_LE_HEADER;

/// One serialized message: encapsulation header + CDR body.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSample(pub Vec<u8>);

/// Errors of the raw adapters (never produced for well-formed payloads).
#[derive(Debug, thiserror::Error)]
pub enum RawError {
    /// A payload too short to carry an encapsulation header.
    #[error("serialized message of {0} bytes has no encapsulation header")]
    NoHeader(usize),
}

/// The rustdds adapter that keeps payloads as bytes.
#[derive(Debug, Clone, Copy)]
pub struct RawAdapter;

/// The decoder of [`RawAdapter`].
#[derive(Debug, Clone, Copy)]
pub struct RawDecoder;

const ENCODINGS: [RepresentationIdentifier; 2] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
];

impl DeserializerAdapter<RawSample> for RawAdapter {
    type Error = RawError;
    type Decoded = RawSample;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &ENCODINGS
    }

    fn transform_decoded(decoded: RawSample) -> RawSample {
        decoded
    }
}

impl no_key::DefaultDecoder<RawSample> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

impl<'de> no_key::Decode<'de, RawSample> for RawDecoder {
    type Error = RawError;

    fn decode_bytes(
        self,
        input_bytes: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<RawSample, RawError> {
        let mut data = Vec::with_capacity(input_bytes.len() + 4);
        data.extend_from_slice(&encoding.to_bytes());
        data.extend_from_slice(&[0, 0]);
        data.extend_from_slice(input_bytes);
        Ok(RawSample(data))
    }
}

impl SerializerAdapter<RawSample> for RawAdapter {
    type Error = RawError;

    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    fn to_bytes(value: &RawSample) -> Result<Bytes, RawError> {
        // The writer sends CDR_LE; the bytes given must be little-endian CDR with its header.
        match value.0.get(..4) {
            Some(h) if h[..2] == CDR_LE_HEADER[..2] => Ok(Bytes::copy_from_slice(&value.0[4..])),
            _ => Err(RawError::NoHeader(value.0.len())),
        }
    }
}

/// A reader of serialized samples.
pub type RawReader = no_key::SimpleDataReader<RawSample, RawAdapter>;
/// A writer of serialized samples.
pub type RawWriter = no_key::DataWriter<RawSample, RawAdapter>;

/// Errors of creating raw endpoints.
#[derive(Debug, thiserror::Error)]
pub enum RawEndpointError {
    /// The name does not resolve or parse.
    #[error("topic {name}: {reason}")]
    Name {
        /// The name given.
        name: String,
        /// Why.
        reason: String,
    },
    /// ros2-client refused to create a topic.
    #[error("{what}: {source}")]
    Topic {
        /// What was being created.
        what: String,
        /// The cause.
        source: ros2_client::CreateError,
    },
    /// DDS refused to create an entity.
    #[error("{what}: {source}")]
    Dds {
        /// What was being created.
        what: String,
        /// The cause.
        source: CreateError,
    },
}

fn topic(
    node: &RosNode,
    name: &str,
    type_name: &str,
    qos: &QosProfile,
) -> Result<(String, rustdds::Topic), RawEndpointError> {
    let full = node.resolve(name).map_err(|e| RawEndpointError::Name {
        name: name.to_owned(),
        reason: e.to_string(),
    })?;
    let ros_name = Name::parse(&full).map_err(|e| RawEndpointError::Name {
        name: full.clone(),
        reason: e.to_string(),
    })?;
    let mut parts = type_name.split('/');
    let (Some(pkg), Some(_msg), Some(ty), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(RawEndpointError::Name {
            name: full,
            reason: format!("type {type_name} is not pkg/msg/Type"),
        });
    };
    let topic = node
        .node()
        .create_topic(&ros_name, MessageTypeName::new(pkg, ty), qos)
        .map_err(|source| RawEndpointError::Topic {
            what: format!("topic {full}"),
            source,
        })?;
    Ok((full, topic))
}

/// A reader of topic `name` (resolved by the node) of type `type_name` (`pkg/msg/Type`); also
/// returns the fully qualified name.
pub fn create_raw_reader(
    node: &RosNode,
    subscriber: &rustdds::Subscriber,
    name: &str,
    type_name: &str,
    qos: &QosProfile,
) -> Result<(String, RawReader), RawEndpointError> {
    let (full, topic) = topic(node, name, type_name, qos)?;
    let reader = subscriber
        .create_simple_datareader_no_key::<RawSample, RawAdapter>(
            &topic,
            Some(QosPolicies::from(qos)),
        )
        .map_err(|source| RawEndpointError::Dds {
            what: format!("a reader of {full}"),
            source,
        })?;
    Ok((full, reader))
}

/// A writer of topic `name` (resolved by the node) of type `type_name` (`pkg/msg/Type`).
pub fn create_raw_writer(
    node: &RosNode,
    publisher: &rustdds::Publisher,
    name: &str,
    type_name: &str,
    qos: &QosProfile,
) -> Result<(String, RawWriter), RawEndpointError> {
    let (full, topic) = topic(node, name, type_name, qos)?;
    let writer = publisher
        .create_datawriter_no_key::<RawSample, RawAdapter>(&topic, Some(QosPolicies::from(qos)))
        .map_err(|source| RawEndpointError::Dds {
            what: format!("a writer of {full}"),
            source,
        })?;
    Ok((full, writer))
}

/// A DDS subscriber on the node's participant, for raw readers.
pub fn create_subscriber(node: &RosNode) -> Result<rustdds::Subscriber, RawEndpointError> {
    node.context()
        .domain_participant()
        .create_subscriber(&rustdds::QosPolicyBuilder::new().build())
        .map_err(|source| RawEndpointError::Dds {
            what: "a DDS subscriber".into(),
            source,
        })
}

/// A DDS publisher on the node's participant, for raw writers.
pub fn create_publisher(node: &RosNode) -> Result<rustdds::Publisher, RawEndpointError> {
    node.context()
        .domain_participant()
        .create_publisher(&rustdds::QosPolicyBuilder::new().build())
        .map_err(|source| RawEndpointError::Dds {
            what: "a DDS publisher".into(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use no_key::Decode;

    #[test]
    fn payloads_keep_their_bytes_both_ways() {
        let msg = crate::synthetic::joint_state(5, 3);
        let body = Bytes::copy_from_slice(&msg[4..]);
        let raw = RawDecoder
            .decode_bytes(&body, RepresentationIdentifier::CDR_LE)
            .unwrap();
        assert_eq!(raw.0, msg);
        assert_eq!(RawAdapter::to_bytes(&raw).unwrap(), body);
        assert!(RawAdapter::to_bytes(&RawSample(vec![0, 1])).is_err());
        let be = RawDecoder
            .decode_bytes(&body, RepresentationIdentifier::CDR_BE)
            .unwrap();
        assert_eq!(be.0[..4], [0, 0, 0, 0]);
    }
}
