//! TLS for the page: a given certificate, or a self-signed one made with rcgen (ECDSA P-256, a
//! millisecond) and kept in the state directory, so the exception a phone's browser stores for
//! it survives restarts. rustls on ring (no cmake, unlike aws-lc-rs).

use std::io::Write;
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use operator_app::auth::hex;
use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};

/// The server's TLS set-up.
pub struct Tls {
    /// For rustls.
    pub server_config: Arc<rustls::ServerConfig>,
    /// SHA-256 of the leaf certificate (hex, colon-free), to compare with the phone's view.
    pub fingerprint: String,
    /// The names the certificate was made for (self-signed) or given names.
    pub names: Vec<String>,
    /// Where it came from, for the log.
    pub origin: String,
}

/// The machine's names for the certificate: localhost, 127.0.0.1, the hostname, the primary
/// IPv4 address (the one a default route would use; none in an isolated namespace), `extra`.
fn names(extra: &[String]) -> Vec<String> {
    let mut out = vec!["localhost".to_string(), "127.0.0.1".to_string()];
    if let Ok(h) = std::fs::read_to_string("/proc/sys/kernel/hostname") {
        let h = h.trim();
        if !h.is_empty() {
            out.push(h.to_string());
        }
    }
    if let Some(ip) = primary_ipv4() {
        out.push(ip.to_string());
    }
    out.extend(extra.iter().cloned());
    let mut seen = std::collections::BTreeSet::new();
    out.retain(|n| seen.insert(n.clone()));
    out
}

/// The source address of the default route (a UDP `connect` sends nothing).
fn primary_ipv4() -> Option<IpAddr> {
    let s = UdpSocket::bind("0.0.0.0:0").ok()?;
    s.connect("192.0.2.1:9").ok()?;
    let ip = s.local_addr().ok()?.ip();
    (!ip.is_loopback() && !ip.is_unspecified()).then_some(ip)
}

/// The host to put in the printed URL: the bind address if it is specific, else the primary
/// IPv4 address, else 127.0.0.1.
pub fn url_host(bind: SocketAddr, names: &[String]) -> String {
    let ip = bind.ip();
    if !ip.is_unspecified() {
        return ip.to_string();
    }
    names
        .iter()
        .find(|n| {
            n.parse::<IpAddr>()
                .is_ok_and(|ip| !ip.is_loopback() && ip.is_ipv4())
        })
        .cloned()
        .unwrap_or_else(|| "127.0.0.1".to_string())
}

fn default_state_dir() -> Option<PathBuf> {
    let base = std::env::var_os("XDG_STATE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))?;
    Some(base.join("operator_app"))
}

fn write_private(path: &Path, text: &str) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .truncate(true)
        .mode(0o600)
        .open(path)?;
    f.write_all(text.as_bytes())
}

/// A self-signed certificate for `names`: the one kept in `dir` if it was made for the same
/// names, else a new one (saved there when `dir` is given). Returns cert PEM, key PEM, origin.
fn self_signed(names: &[String], dir: Option<&Path>) -> Result<(String, String, String)> {
    let wanted = names.join("\n");
    if let Some(dir) = dir {
        let (c, k, n) = (
            dir.join("cert.pem"),
            dir.join("key.pem"),
            dir.join("names.txt"),
        );
        if std::fs::read_to_string(&n).is_ok_and(|have| have == wanted) {
            if let (Ok(cert), Ok(key)) = (std::fs::read_to_string(&c), std::fs::read_to_string(&k))
            {
                return Ok((cert, key, format!("self-signed, kept in {}", dir.display())));
            }
        }
    }
    let mut params =
        rcgen::CertificateParams::new(names.to_vec()).context("certificate names (tls_san)")?;
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, "operator_app");
    let key = rcgen::KeyPair::generate().context("generating the TLS key")?;
    let cert = params
        .self_signed(&key)
        .context("self-signing the certificate")?;
    let (cert, key) = (cert.pem(), key.serialize_pem());
    let mut origin = "self-signed, new".to_string();
    if let Some(dir) = dir {
        let saved = std::fs::create_dir_all(dir)
            .and_then(|()| write_private(&dir.join("key.pem"), &key))
            .and_then(|()| std::fs::write(dir.join("cert.pem"), &cert))
            .and_then(|()| std::fs::write(dir.join("names.txt"), &wanted));
        match saved {
            Ok(()) => origin = format!("self-signed, new, kept in {}", dir.display()),
            Err(e) => log::warn!("cannot keep the certificate in {}: {e}", dir.display()),
        }
    }
    Ok((cert, key, origin))
}

/// The TLS set-up from the parameters `tls_cert_file`, `tls_key_file`, `tls_san`, `state_dir`.
pub fn load_or_make(
    cert_file: &str,
    key_file: &str,
    extra_names: &[String],
    state_dir: &str,
) -> Result<Tls> {
    let (cert_pem, key_pem, names, origin) = match (cert_file, key_file) {
        ("", "") => {
            let names = names(extra_names);
            let dir = match state_dir {
                "none" => None,
                "" => default_state_dir(),
                d => Some(PathBuf::from(d)),
            };
            let (c, k, origin) = self_signed(&names, dir.as_deref())?;
            (c, k, names, origin)
        }
        ("", _) | (_, "") => bail!("tls_cert_file and tls_key_file go together"),
        (c, k) => (
            std::fs::read_to_string(c).with_context(|| format!("reading {c}"))?,
            std::fs::read_to_string(k).with_context(|| format!("reading {k}"))?,
            extra_names.to_vec(),
            format!("from {c}"),
        ),
    };
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_slice_iter(cert_pem.as_bytes())
        .collect::<Result<_, _>>()
        .context("parsing the certificate PEM")?;
    let Some(leaf) = certs.first() else {
        bail!("no certificate in the PEM")
    };
    let fingerprint = hex(ring::digest::digest(&ring::digest::SHA256, leaf.as_ref()).as_ref());
    let key = PrivateKeyDer::from_pem_slice(key_pem.as_bytes()).context("parsing the key PEM")?;
    // ring, not aws-lc-rs: no cmake and a faster cold build. (Deprecated in rustls 0.23.3x only
    // because ring lacks the post-quantum key exchange; the classical suites are unchanged.)
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    let mut config = rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()
        .context("TLS protocol versions")?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .context("the certificate and key do not match")?;
    config.alpn_protocols = vec![b"http/1.1".to_vec()];
    Ok(Tls {
        server_config: Arc::new(config),
        fingerprint,
        names,
        origin,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_self_signed_certificate_is_made_then_kept() {
        let dir = std::env::temp_dir().join(format!("operator_app_tls_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let d = dir.to_str().unwrap();
        let a = load_or_make("", "", &["robot-lab.local".into()], d).unwrap();
        assert!(a.names.contains(&"robot-lab.local".to_string()));
        assert!(a.origin.contains("new"), "{}", a.origin);
        let b = load_or_make("", "", &["robot-lab.local".into()], d).unwrap();
        assert_eq!(a.fingerprint, b.fingerprint, "kept across restarts");
        assert!(!b.origin.contains("new"));
        let c = load_or_make("", "", &["other.local".into()], d).unwrap();
        assert_ne!(a.fingerprint, c.fingerprint, "new names, new certificate");
        // And a given pair loads.
        let g = load_or_make(
            dir.join("cert.pem").to_str().unwrap(),
            dir.join("key.pem").to_str().unwrap(),
            &[],
            "",
        )
        .unwrap();
        assert_eq!(g.fingerprint, c.fingerprint);
        assert!(load_or_make(dir.join("cert.pem").to_str().unwrap(), "", &[], "").is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn url_host_prefers_a_specific_bind() {
        let names = vec!["localhost".into(), "127.0.0.1".into(), "10.0.0.7".into()];
        assert_eq!(
            url_host("127.0.0.1:1".parse().unwrap(), &names),
            "127.0.0.1"
        );
        assert_eq!(url_host("0.0.0.0:1".parse().unwrap(), &names), "10.0.0.7");
        assert_eq!(
            url_host("0.0.0.0:1".parse().unwrap(), &names[..2]),
            "127.0.0.1"
        );
    }
}
