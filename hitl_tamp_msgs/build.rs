//! Generates the Rust types of `hitl_tamp_msgs` from `msg/`, `srv/`, `action/` and the standard
//! interfaces carried in `std_interfaces/<package>/{msg,srv}`.

use std::error::Error;
use std::path::{Path, PathBuf};

use hitl_idl_codegen::{EmitOptions, ExternalPackage, Generator};

/// Standard packages taken from `ros2-interfaces-jazzy-serde` (with their message types, so a
/// misspelt type is reported with its IDL file and line instead of as a compile error in
/// generated code). Types in `std_interfaces/` take precedence over these.
const EXTERNAL: &[(&str, &[&str])] = &[
    ("builtin_interfaces", &["Duration", "Time"]),
    (
        "std_msgs",
        &[
            "Bool",
            "Byte",
            "ByteMultiArray",
            "Char",
            "ColorRGBA",
            "Empty",
            "Float32",
            "Float32MultiArray",
            "Float64",
            "Float64MultiArray",
            "Header",
            "Int16",
            "Int16MultiArray",
            "Int32",
            "Int32MultiArray",
            "Int64",
            "Int64MultiArray",
            "Int8",
            "Int8MultiArray",
            "MultiArrayDimension",
            "MultiArrayLayout",
            "String",
            "UInt16",
            "UInt16MultiArray",
            "UInt32",
            "UInt32MultiArray",
            "UInt64",
            "UInt64MultiArray",
            "UInt8",
            "UInt8MultiArray",
        ],
    ),
    (
        "geometry_msgs",
        &[
            "Accel",
            "AccelStamped",
            "AccelWithCovariance",
            "AccelWithCovarianceStamped",
            "Inertia",
            "InertiaStamped",
            "Point",
            "Point32",
            "PointStamped",
            "Polygon",
            "PolygonInstance",
            "PolygonInstanceStamped",
            "PolygonStamped",
            "Pose",
            "Pose2D",
            "PoseArray",
            "PoseStamped",
            "PoseWithCovariance",
            "PoseWithCovarianceStamped",
            "Quaternion",
            "QuaternionStamped",
            "Transform",
            "TransformStamped",
            "Twist",
            "TwistStamped",
            "TwistWithCovariance",
            "TwistWithCovarianceStamped",
            "Vector3",
            "Vector3Stamped",
            "VelocityStamped",
            "Wrench",
            "WrenchStamped",
        ],
    ),
    (
        "sensor_msgs",
        &[
            "BatteryState",
            "CameraInfo",
            "ChannelFloat32",
            "CompressedImage",
            "FluidPressure",
            "Illuminance",
            "Imu",
            "JointState",
            "Joy",
            "JoyFeedback",
            "JoyFeedbackArray",
            "LaserEcho",
            "LaserScan",
            "MagneticField",
            "MultiDOFJointState",
            "MultiEchoLaserScan",
            "NavSatFix",
            "NavSatStatus",
            "PointCloud",
            "Range",
            "RegionOfInterest",
            "RelativeHumidity",
            "Temperature",
            "TimeReference",
        ],
    ),
    (
        "trajectory_msgs",
        &[
            "JointTrajectory",
            "JointTrajectoryPoint",
            "MultiDOFJointTrajectory",
            "MultiDOFJointTrajectoryPoint",
        ],
    ),
    ("unique_identifier_msgs", &["UUID"]),
    (
        "action_msgs",
        &["GoalInfo", "GoalStatus", "GoalStatusArray"],
    ),
];

fn main() {
    if let Err(e) = run() {
        // Cargo shows a failing build script's stderr; the message names file, line and column.
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn Error>> {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?);
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    for dir in [
        "msg",
        "srv",
        "action",
        "std_interfaces",
        "tests/grammar_fixture",
    ] {
        println!("cargo:rerun-if-changed={dir}");
    }

    let mut generator = Generator::new(generator_options());
    for (package, types) in EXTERNAL {
        generator.add_external(external(package, types));
    }
    generator.add_package_dir("hitl_tamp_msgs", "crate", &manifest)?;
    let std_packages = std_packages(&manifest.join("std_interfaces"))?;
    for package in &std_packages {
        generator.add_package_dir(
            package,
            &format!("crate::std_ext::{package}"),
            &manifest.join("std_interfaces").join(package),
        )?;
    }

    std::fs::write(
        out.join("hitl_tamp_msgs.rs"),
        generator.emit_package("hitl_tamp_msgs")?,
    )?;
    let mut std_ext = String::new();
    for package in &std_packages {
        std_ext.push_str(&format!(
            "#[doc = \" `{package}` types generated from `std_interfaces/{package}/`.\"]\n\
             pub mod {package} {{\n{}}}\n\n",
            generator.emit_package(package)?
        ));
    }
    std::fs::write(out.join("std_ext.rs"), std_ext)?;

    // Every grammar construct, for the crate's unit tests only (see src/tests.rs); a separate
    // generator so that these types can never be resolved from the real interfaces.
    let mut fixture = Generator::new(generator_options());
    for (package, types) in EXTERNAL {
        fixture.add_external(external(package, types));
    }
    fixture.add_package_dir(
        "hitl_grammar_test_msgs",
        "crate::grammar_fixture",
        &manifest.join("tests/grammar_fixture/hitl_grammar_test_msgs"),
    )?;
    std::fs::write(
        out.join("grammar_fixture.rs"),
        fixture.emit_package("hitl_grammar_test_msgs")?,
    )?;
    Ok(())
}

fn generator_options() -> EmitOptions {
    EmitOptions {
        runtime_path: "crate::runtime".into(),
        ros2_client_feature: Some("ros2-client".into()),
        uuid_type: "::ros2_interfaces_jazzy_serde::unique_identifier_msgs::msg::UUID".into(),
        time_type: "::ros2_interfaces_jazzy_serde::builtin_interfaces::msg::Time".into(),
    }
}

fn external(package: &str, types: &[&str]) -> ExternalPackage {
    ExternalPackage::new(
        package,
        &format!("::ros2_interfaces_jazzy_serde::{package}::msg"),
        types,
    )
}

/// The package folders under `std_interfaces/`, sorted.
fn std_packages(dir: &Path) -> Result<Vec<String>, Box<dyn Error>> {
    let mut packages = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        if entry.file_type()?.is_dir() {
            packages.push(entry.file_name().to_string_lossy().into_owned());
        }
    }
    packages.sort();
    Ok(packages)
}
