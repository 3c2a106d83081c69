//! `perception`: see `node.rs` for what it does and its parameters.
//!
//! The node code is behind the default feature `node`, so the package's library builds without
//! the DDS stack. The binary itself builds in every configuration, because cargo-ament-build (what
//! colcon runs) does not install binaries that declare `required-features`: `ros2 run` would not
//! find the node. Built without the feature, it says so and exits with status 2.

#[cfg(feature = "node")]
mod node;

#[cfg(feature = "node")]
fn main() -> std::process::ExitCode {
    node::main()
}

#[cfg(not(feature = "node"))]
fn main() -> std::process::ExitCode {
    eprintln!("perception was built without the `node` feature (cargo --no-default-features); rebuild with it to run the node");
    std::process::ExitCode::from(2)
}
