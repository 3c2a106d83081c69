"""ROS 2 packaging test: the workspace builds with colcon (colcon-ros-cargo, no ROS installation
needed) and its nodes run from where `ros2 run` looks for them.

What a ROS 2 user relies on, and what this test pins:
- every ROS package has a valid format-3 package.xml whose name is the Cargo package name, with
  build type ament_cargo (the interface package hitl_tamp_msgs is ament_cmake/rosidl);
- colcon identifies every package as ament_cargo: an invalid package.xml makes colcon silently
  fall back to a plain `cargo` package, which builds but installs nothing `ros2 run` can find;
- `colcon build` installs each executable at install/<pkg>/lib/<pkg>/<exe>, with the ament index
  markers and the package.xml in share/;
- an installed node runs with `--ros-args` and moves real DDS traffic (inside the private network
  namespace the test suite runs in).

The colcon workspace lives in target/colcon_ws so that repeated runs build incrementally; the
repository is linked into its src/ as a ROS user would clone it there.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

REPO = Path(__file__).resolve().parents[2]
# The interface package is built by rosidl (CMake) on machines with ROS 2; its Rust types are
# built by Cargo from the same folder as a path dependency of the nodes.
ROSIDL_PACKAGES = {"hitl_tamp_msgs"}
BUILD_TIMEOUT_S = 40 * 60
NODE_TIMEOUT_S = 60


def ros_packages() -> dict[str, Path]:
    """ROS packages of the repository: folders with a package.xml (not under build outputs)."""
    found = {}
    for xml in sorted(REPO.glob("*/package.xml")):
        found[xml.parent.name] = xml.parent
    return found


def cargo_metadata() -> dict:
    out = subprocess.run(
        ["cargo", "metadata", "--format-version", "1", "--no-deps", "--offline"],
        cwd=REPO, check=True, capture_output=True, text=True, timeout=120,
    ).stdout
    return json.loads(out)


def cargo_binaries() -> dict[str, list[str]]:
    """Binary targets per Cargo package (what colcon must install)."""
    bins: dict[str, list[str]] = {}
    for pkg in cargo_metadata()["packages"]:
        names = [t["name"] for t in pkg["targets"] if "bin" in t["kind"]]
        bins[pkg["name"]] = sorted(names)
    return bins


def ros_installed() -> bool:
    """Whether a ROS 2 installation (with ament_cmake/rosidl) is sourced."""
    prefixes = os.environ.get("AMENT_PREFIX_PATH", "")
    return any(
        (Path(p) / "share" / "rosidl_default_generators").is_dir() for p in prefixes.split(os.pathsep) if p
    )


def test_every_package_xml_is_valid_format3_with_matching_cargo_name():
    packages = ros_packages()
    assert packages, "no package.xml found at the repository's top level"
    cargo_names = {p["name"]: Path(p["manifest_path"]).parent for p in cargo_metadata()["packages"]}
    for folder, path in packages.items():
        pkg = parse_package(str(path / "package.xml"))  # raises on schema errors
        pkg.validate()  # raises InvalidPackage with the reason
        assert pkg.package_format == 3, f"{path}/package.xml: format {pkg.package_format}, want 3"
        assert pkg.name == folder, f"{path}/package.xml names '{pkg.name}', folder is '{folder}'"
        build_type = pkg.get_build_type()
        if folder in ROSIDL_PACKAGES:
            assert build_type == "ament_cmake", f"{folder}: build type {build_type}"
        else:
            assert build_type == "ament_cargo", f"{folder}: build type {build_type}, want ament_cargo"
        assert folder in cargo_names, f"{folder}: no Cargo package of the same name"
        assert cargo_names[folder] == path, f"{folder}: Cargo package {folder} lives in {cargo_names[folder]}"


@pytest.fixture(scope="module")
def colcon_ws() -> Path:
    ws = REPO / "target" / "colcon_ws"
    (ws / "src").mkdir(parents=True, exist_ok=True)
    # Keep colcon (which follows symlinks) from crawling back into the build outputs.
    (REPO / "target" / "COLCON_IGNORE").touch()
    link = ws / "src" / "hitl_tamp_ros2"
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to(REPO, target_is_directory=True)
    share_one_cargo_build(ws)
    return ws


def share_one_cargo_build(ws: Path) -> None:
    """Points every package's colcon build folder at the workspace's one Cargo target dir.

    colcon-ros-cargo runs `cargo ament-build -- --target-dir build/<pkg>` for each package, so a
    plain colcon build compiles the whole dependency tree once per package (12 cold builds, 35+
    minutes on CI's 2 cores). A ROS user's build is unchanged; here `build/<pkg>` is a link to
    the target dir the Rust tests just built in (same `dev` profile), so colcon reuses that build
    and compiles only what a single-package feature set changes. Cargo's lock on the target dir
    serialises colcon's parallel package builds.
    """
    target = Path(cargo_metadata()["target_directory"])
    build = ws / "build"
    build.mkdir(exist_ok=True)
    for name in ros_packages():
        if name in ROSIDL_PACKAGES:
            continue
        d = build / name
        if d.is_symlink() and d.resolve() == target.resolve():
            continue
        if d.is_symlink() or d.is_file():
            d.unlink()
        elif d.is_dir():
            shutil.rmtree(d)
        d.symlink_to(target, target_is_directory=True)


def colcon(ws: Path, *args: str, timeout_s: float) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["CARGO_NET_OFFLINE"] = "true"  # the test runs in a namespace without network
    env.setdefault("COLCON_HOME", str(ws / ".colcon_home"))
    # scripts/colcon is colcon with asyncio's 64 KiB line limit raised: this workspace's one-line
    # `cargo metadata` is larger, and plain colcon then fails on the first Rust package.
    return subprocess.run(
        [sys.executable, str(REPO / "scripts" / "colcon"), *args],
        cwd=ws, env=env, capture_output=True, text=True, timeout=timeout_s,
    )


def test_colcon_identifies_every_package_as_ament(colcon_ws: Path):
    res = colcon(colcon_ws, "list", timeout_s=120)
    assert res.returncode == 0, res.stderr
    types = {}
    for line in res.stdout.splitlines():
        # "<name>\t<path>\t(<type>)"
        parts = line.split("\t")
        if len(parts) == 3:
            types[parts[0]] = parts[2].strip("()")
    for name in ros_packages():
        assert name in types, f"colcon did not find package {name}: {res.stdout}"
        # colcon-ros names rosidl/CMake packages "ros.ament_cmake"; colcon-ros-cargo "ament_cargo".
        want = "ros.ament_cmake" if name in ROSIDL_PACKAGES else "ament_cargo"
        assert types[name] == want, (
            f"colcon identifies {name} as '{types[name]}', want '{want}': an invalid package.xml "
            "silently degrades a package to a plain cargo build"
        )
    plain = sorted(n for n, t in types.items() if t == "cargo")
    assert not plain, f"colcon sees plain cargo packages {plain}: missing or invalid package.xml?"


def test_colcon_build_installs_nodes_where_ros2_run_looks(colcon_ws: Path):
    # No --base-paths: it takes any number of values and would swallow the options after it;
    # the default (the workspace root) finds src/, and build/, install/, log/ carry COLCON_IGNORE.
    args = ["build"]
    if not ros_installed():
        args += ["--packages-skip", *sorted(ROSIDL_PACKAGES)]
    res = colcon(colcon_ws, *args, timeout_s=BUILD_TIMEOUT_S)
    assert res.returncode == 0, f"colcon build failed:\n{res.stdout[-8000:]}\n{res.stderr[-4000:]}"

    install = colcon_ws / "install"
    binaries = cargo_binaries()
    installed_any = False
    for name in ros_packages():
        if name in ROSIDL_PACKAGES and not ros_installed():
            continue
        index = install / name / "share" / "ament_index" / "resource_index" / "packages" / name
        assert index.is_file(), f"{name}: ament index marker {index} missing"
        assert (install / name / "share" / name / "package.xml").is_file(), f"{name}: package.xml not installed"
        for exe in binaries.get(name, []):
            path = install / name / "lib" / name / exe
            assert path.is_file() and os.access(path, os.X_OK), f"{name}: {path} not installed"
            installed_any = True
    assert installed_any, "no package installed any executable"


def test_installed_node_runs_with_ros_args(colcon_ws: Path):
    """`ros2 run hitl_ros hitl_topic` equivalent: the installed binary, namespaced and remapped,
    moves a message between two processes."""
    if Path("/sys/class/net").exists():
        ifaces = sorted(os.listdir("/sys/class/net"))
        assert ifaces == ["lo"], f"must run in an isolated namespace (scripts/netns-run), found {ifaces}"
    exe = colcon_ws / "install" / "hitl_ros" / "lib" / "hitl_ros" / "hitl_topic"
    assert exe.is_file(), f"{exe} not installed"
    echo = subprocess.Popen(
        [str(exe), "echo", "chatter_remapped", "std_msgs/msg/Float64MultiArray",
         "--ros-args", "-r", "__ns:=/robot_7", "-r", "__node:=packaging_echo", "-p", "count:=1"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    pub = subprocess.Popen(
        [str(exe), "pub", "chatter", "std_msgs/msg/Float64MultiArray",
         json.dumps({"layout": {"dim": [], "data_offset": 0}, "data": [1.5, -2.0]}),
         "--ros-args", "-r", "__ns:=/robot_7", "-r", "chatter:=chatter_remapped",
         "-p", "rate_hz:=20.0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        out, err = echo.communicate(timeout=NODE_TIMEOUT_S)
    finally:
        pub.kill()
        pub.communicate()
        if echo.poll() is None:
            echo.kill()
    assert echo.returncode == 0, f"echo failed: {err}"
    msgs = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    assert msgs and msgs[0]["data"] == [1.5, -2.0], out
