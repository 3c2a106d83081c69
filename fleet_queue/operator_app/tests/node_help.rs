//! The node binary answers `--help` with its parameters and units, without DDS or a socket.
//! (Also makes `cargo nextest run --no-run` build the binary the browser test drives.)
#![cfg(feature = "node")]

use std::process::Command;

#[test]
fn help_lists_parameters_with_units() {
    let out = Command::new(env!("CARGO_BIN_EXE_operator_app"))
        .arg("--help")
        .output()
        .expect("run operator_app --help");
    assert!(out.status.success(), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    for p in [
        "max_linear_speed_m_per_s",
        "max_angular_speed_rad_per_s",
        "max_input_age_s",
        "watchdog_timeout_s",
        "tls_cert_file",
        "token",
    ] {
        assert!(text.contains(p), "{p} missing:\n{text}");
    }
    assert!(text.contains("m/s") && text.contains("rad/s"), "{text}");
}
