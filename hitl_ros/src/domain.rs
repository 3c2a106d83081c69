//! The DDS domain id from `ROS_DOMAIN_ID`.
//!
//! ros2-client does not read `ROS_DOMAIN_ID`; every node here does, through [`domain_id_from_env`],
//! and passes the id to the DDS participant it creates (see `crate::node`).
//!
//! Valid ids are 0..=232: the RTPS port mapping (port = 7400 + 250·domain + offset + 2·participant)
//! leaves no room for a participant's unicast ports above 232 (7400 + 250·233 > 65535). Ids
//! 0..=101 are the safe choice on Linux; 102..=232 may collide with the ephemeral port range.
//! An unset or empty `ROS_DOMAIN_ID` means domain 0, as in rcl.

use thiserror::Error;

/// The environment variable ROS 2 reads the domain id from.
pub const ROS_DOMAIN_ID_ENV: &str = "ROS_DOMAIN_ID";

/// The largest valid DDS domain id under the standard RTPS port mapping.
pub const MAX_DOMAIN_ID: u16 = 232;

/// Largest id whose ports stay below Linux's default ephemeral port range (32768).
pub const MAX_SAFE_LINUX_DOMAIN_ID: u16 = 101;

/// Why a `ROS_DOMAIN_ID` is not usable.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DomainIdError {
    /// Not a decimal integer.
    #[error("ROS_DOMAIN_ID=`{value}` is not a number; set it to an integer in 0..={max} (0..={safe} is safe on Linux) or unset it for domain 0", max = MAX_DOMAIN_ID, safe = MAX_SAFE_LINUX_DOMAIN_ID)]
    NotANumber {
        /// The value as found.
        value: String,
    },
    /// Outside 0..=232.
    #[error("ROS_DOMAIN_ID={value} is out of range: DDS domain ids are 0..={max} (0..={safe} is safe on Linux)", max = MAX_DOMAIN_ID, safe = MAX_SAFE_LINUX_DOMAIN_ID)]
    OutOfRange {
        /// The value as found.
        value: String,
    },
}

/// Parses a `ROS_DOMAIN_ID` value; `None` or blank means domain 0.
pub fn parse_domain_id(value: Option<&str>) -> Result<u16, DomainIdError> {
    let Some(raw) = value else { return Ok(0) };
    let text = raw.trim();
    if text.is_empty() {
        return Ok(0);
    }
    if !text.chars().all(|c| c.is_ascii_digit()) {
        return Err(
            if text.starts_with('-')
                && text[1..].chars().all(|c| c.is_ascii_digit())
                && text.len() > 1
            {
                DomainIdError::OutOfRange {
                    value: raw.to_owned(),
                }
            } else {
                DomainIdError::NotANumber {
                    value: raw.to_owned(),
                }
            },
        );
    }
    match text.parse::<u64>() {
        Ok(id) if id <= u64::from(MAX_DOMAIN_ID) => Ok(u16::try_from(id).unwrap_or(MAX_DOMAIN_ID)),
        _ => Err(DomainIdError::OutOfRange {
            value: raw.to_owned(),
        }),
    }
}

/// Reads and checks `ROS_DOMAIN_ID` from the environment.
pub fn domain_id_from_env() -> Result<u16, DomainIdError> {
    match std::env::var(ROS_DOMAIN_ID_ENV) {
        Ok(v) => parse_domain_id(Some(&v)),
        Err(std::env::VarError::NotPresent) => parse_domain_id(None),
        Err(std::env::VarError::NotUnicode(v)) => Err(DomainIdError::NotANumber {
            value: v.to_string_lossy().into_owned(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn valid_ids() {
        assert_eq!(parse_domain_id(None), Ok(0));
        assert_eq!(parse_domain_id(Some("")), Ok(0));
        assert_eq!(parse_domain_id(Some("  ")), Ok(0));
        assert_eq!(parse_domain_id(Some("0")), Ok(0));
        assert_eq!(parse_domain_id(Some(" 42 ")), Ok(42));
        assert_eq!(parse_domain_id(Some("232")), Ok(232));
    }

    #[test]
    fn invalid_ids() {
        assert!(matches!(
            parse_domain_id(Some("233")),
            Err(DomainIdError::OutOfRange { .. })
        ));
        assert!(matches!(
            parse_domain_id(Some("99999999999999999999999")),
            Err(DomainIdError::OutOfRange { .. })
        ));
        assert!(matches!(
            parse_domain_id(Some("-1")),
            Err(DomainIdError::OutOfRange { .. })
        ));
        assert!(matches!(
            parse_domain_id(Some("seven")),
            Err(DomainIdError::NotANumber { .. })
        ));
        assert!(matches!(
            parse_domain_id(Some("1.5")),
            Err(DomainIdError::NotANumber { .. })
        ));
        assert!(matches!(
            parse_domain_id(Some("-")),
            Err(DomainIdError::NotANumber { .. })
        ));
        let msg = parse_domain_id(Some("300")).unwrap_err().to_string();
        assert!(msg.contains("0..=232") && msg.contains("300"), "{msg}");
    }
}
