//! `recorder_driver`: see `imp.rs` (drives recorder nodes over DDS, for tests and the load
//! benchmark). Like the nodes, it builds in every configuration (cargo-ament-build installs only
//! binaries without `required-features`); built without the feature `node` it says so and exits
//! with status 2.

#[cfg(feature = "node")]
mod imp;

#[cfg(feature = "node")]
fn main() -> std::process::ExitCode {
    imp::main()
}

#[cfg(not(feature = "node"))]
fn main() -> std::process::ExitCode {
    eprintln!("recorder_driver was built without the `node` feature (cargo --no-default-features); rebuild with it");
    std::process::ExitCode::from(2)
}
