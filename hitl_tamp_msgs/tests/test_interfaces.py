"""Checks of hitl_tamp_msgs that need Python: golden vectors up to date, the standard-interface
copies equal to ROS 2 Jazzy's, and the rosidl package files consistent with the IDL folders.

Run: python3 -m pytest hitl_tamp_msgs/tests (needs rosbags==0.11.9 and numpy).
"""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

TESTS = Path(__file__).resolve().parent
PACKAGE_DIR = TESTS.parent
GOLDEN = TESTS / "golden"
SCRIPT = GOLDEN / "make_golden.py"


def test_golden_vectors_are_up_to_date(tmp_path: Path) -> None:
    subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path)], check=True)
    fresh = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    checked_in = {p.name: p.read_bytes() for p in GOLDEN.iterdir() if p.suffix in (".cdr", ".json")}
    assert sorted(fresh) == sorted(checked_in), "rerun make_golden.py and commit its output"
    stale = [name for name in fresh if fresh[name] != checked_in[name]]
    assert not stale, f"stale golden files (rerun make_golden.py): {stale}"


def test_golden_script_rejects_a_sample_that_does_not_fit_its_type(tmp_path: Path) -> None:
    # The script must not silently drop or default fields: a sample with an unknown field fails.
    sys.path.insert(0, str(GOLDEN))
    try:
        import make_golden  # noqa: PLC0415 (imported from the golden folder on purpose)
    finally:
        sys.path.pop(0)
    typestore, names = make_golden.make_typestore()
    with pytest.raises(SystemExit):
        make_golden.build(
            typestore,
            names["hitl_tamp_msgs/srv/ResetScene_Request"],
            {"task": "square", "seed": 1, "noise_level": 0, "extra": 1},
        )


@pytest.mark.parametrize("name", ["PointCloud2", "PointField", "Image"])
def test_std_interface_copies_match_jazzy(name: str) -> None:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    path = PACKAGE_DIR / "std_interfaces" / "sensor_msgs" / "msg" / f"{name}.msg"
    ours = get_types_from_msg(path.read_text(), f"sensor_msgs/msg/{name}")[f"sensor_msgs/msg/{name}"]
    jazzy = typestore.fielddefs[f"sensor_msgs/msg/{name}"]
    assert [tuple(c) for c in ours[0]] == [tuple(c) for c in jazzy[0]], "constants"
    assert [(f, repr(t)) for f, t in ours[1]] == [(f, repr(t)) for f, t in jazzy[1]], "fields"


def test_switch_controller_has_jazzy_layout() -> None:
    text = (PACKAGE_DIR / "std_interfaces/controller_manager_msgs/srv/SwitchController.srv").read_text()
    code = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    code = [line for line in code if line]
    assert code == [
        "int32 BEST_EFFORT=1",
        "int32 STRICT=2",
        "int32 AUTO=3",
        "int32 FORCE_AUTO=4",
        "string[] activate_controllers",
        "string[] deactivate_controllers",
        "int32 strictness",
        "bool activate_asap",
        "builtin_interfaces/Duration timeout",
        "---",
        "bool ok",
        "string message",
    ]


def test_std_interfaces_are_not_colcon_packages() -> None:
    std = PACKAGE_DIR / "std_interfaces"
    assert (std / "COLCON_IGNORE").is_file()
    assert not list(std.rglob("package.xml"))


def interface_files() -> list[str]:
    return sorted(
        str(p.relative_to(PACKAGE_DIR))
        for kind in ("msg", "srv", "action")
        for p in (PACKAGE_DIR / kind).glob(f"*.{kind}")
    )


def test_cmakelists_lists_every_interface() -> None:
    text = (PACKAGE_DIR / "CMakeLists.txt").read_text()
    block = text.split("rosidl_generate_interfaces(${PROJECT_NAME}", 1)[1].split("DEPENDENCIES", 1)[0]
    listed = sorted(token.strip('"') for token in block.split())
    assert listed == interface_files()
    deps = text.split("DEPENDENCIES", 1)[1].split(")", 1)[0].split()
    for dep in deps:
        assert f"find_package({dep} REQUIRED)" in text


def test_package_xml_is_a_rosidl_interface_package() -> None:
    root = ET.parse(PACKAGE_DIR / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "hitl_tamp_msgs"
    assert root.findtext("export/build_type") == "ament_cmake"
    buildtool = {e.text for e in root.findall("buildtool_depend")}
    assert {"ament_cmake", "rosidl_default_generators"} <= buildtool
    assert "rosidl_default_runtime" in {e.text for e in root.findall("exec_depend")}
    assert root.findtext("member_of_group") == "rosidl_interface_packages"
    depends = {e.text for e in root.findall("depend")}
    assert {"std_msgs", "geometry_msgs", "sensor_msgs", "trajectory_msgs", "builtin_interfaces"} <= depends
    # Every package the IDL files refer to is a dependency.
    used = set()
    for rel in interface_files():
        for line in (PACKAGE_DIR / rel).read_text().splitlines():
            token = line.split("#", 1)[0].split()
            if token and "/" in token[0]:
                used.add(token[0].split("/", 1)[0])
    assert used <= depends, f"missing <depend>: {sorted(used - depends)}"
