//! Decoding and encoding whole serialized ROS 2 messages: the 4-byte encapsulation header
//! (CDR little- or big-endian, as RTPS sends it and rosbag2 stores it) followed by plain CDR.

use byteorder::{BigEndian, LittleEndian};
use serde::{de::DeserializeOwned, Serialize};

/// Encapsulation header of little-endian plain CDR (what ROS 2 publishers send).
pub const CDR_LE_HEADER: [u8; 4] = [0, 1, 0, 0];

/// Errors of decoding a serialized message.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    /// Fewer than 4 bytes: no encapsulation header.
    #[error("{0} bytes: too short for a CDR encapsulation header")]
    TooShort(usize),
    /// An encapsulation other than plain CDR (e.g. XCDR2 or parameter lists).
    #[error("unsupported CDR encapsulation {0:#06x}")]
    Encapsulation(u16),
    /// The body does not decode as the type.
    #[error("CDR: {0}")]
    Decode(#[from] cdr_encoding::Error),
}

/// Decodes a serialized message (header included) as `T`.
pub fn decode<T: DeserializeOwned>(data: &[u8]) -> Result<T, CdrError> {
    if data.len() < 4 {
        return Err(CdrError::TooShort(data.len()));
    }
    let body = &data[4..];
    match u16::from_be_bytes([data[0], data[1]]) {
        0x0001 => Ok(cdr_encoding::from_bytes::<T, LittleEndian>(body)?.0),
        0x0000 => Ok(cdr_encoding::from_bytes::<T, BigEndian>(body)?.0),
        other => Err(CdrError::Encapsulation(other)),
    }
}

/// Encodes `value` as a little-endian serialized message, header included.
pub fn encode<T: Serialize>(value: &T) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec::<T, LittleEndian>(value)?;
    let mut out = Vec::with_capacity(body.len() + 4);
    out.extend_from_slice(&CDR_LE_HEADER);
    out.extend_from_slice(&body);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_tamp_msgs::msg::Segment;

    #[test]
    fn round_trip_and_bad_headers() {
        let seg = Segment {
            episode_id: "robot_0/0003".into(),
            segment_index: 2,
            kind: Segment::HUMAN,
            action: "attach".into(),
            action_args: vec!["nut".into(), "peg".into()],
            success: true,
            ..Segment::default()
        };
        let bytes = encode(&seg).unwrap();
        assert_eq!(bytes[..4], CDR_LE_HEADER);
        assert_eq!(decode::<Segment>(&bytes).unwrap(), seg);
        assert!(matches!(
            decode::<Segment>(&bytes[..3]),
            Err(CdrError::TooShort(3))
        ));
        let mut xcdr2 = bytes.clone();
        xcdr2[1] = 0x07;
        assert!(matches!(
            decode::<Segment>(&xcdr2),
            Err(CdrError::Encapsulation(7))
        ));
        assert!(decode::<Segment>(&bytes[..10]).is_err());
    }
}
