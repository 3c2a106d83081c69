//! `operator_app`: the operator's phone page (see `node.rs`, and the package README).
//!
//! The node code is behind the default feature `node`, so the package's library builds without
//! the DDS and web stacks. The binary itself builds in every configuration, because
//! cargo-ament-build (what colcon runs) does not install binaries that declare
//! `required-features`: `ros2 run` would not find the node. Built without the feature, it says
//! so and exits with status 2.

#[cfg(feature = "node")]
mod node;
#[cfg(feature = "node")]
mod tls;
#[cfg(feature = "node")]
mod web;

#[cfg(feature = "node")]
fn main() -> std::process::ExitCode {
    node::main()
}

#[cfg(not(feature = "node"))]
fn main() -> std::process::ExitCode {
    eprintln!("operator_app was built without the `node` feature (cargo --no-default-features); rebuild with it to run the node");
    std::process::ExitCode::from(2)
}
