"""rosbags (ROS 2 Jazzy typestore) reads the bags the Rust writer makes, and the Rust reader
reads the bags rosbags' writer makes.

Run: `python3 -m pytest bags/tests` (builds the bags binaries with cargo if needed; set
BAGS_BIN_DIR to use prebuilt ones). No ROS installation and no network are needed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
TIMEOUT_S = 300


@pytest.fixture(scope='session')
def bins() -> Path:
    if env := os.environ.get('BAGS_BIN_DIR'):
        return Path(env)
    subprocess.run(
        ['cargo', 'build', '-q', '--locked', '-p', 'bags', '--bins'],
        cwd=ROOT,
        check=True,
        timeout=1800,
    )
    target = Path(os.environ.get('CARGO_TARGET_DIR', ROOT / 'target'))
    return target / 'debug'


def run(bins: Path, exe: str, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(bins / exe), *args], capture_output=True, text=True, timeout=TIMEOUT_S
    )


def read_with_rosbags(path: Path) -> tuple[dict[str, int], dict[str, int], dict[str, str]]:
    """(counts in metadata.yaml, messages deserialized, topic types) of a bag."""
    store = get_typestore(Stores.ROS2_JAZZY)
    deserialized: dict[str, int] = {}
    with AnyReader([path], default_typestore=store) as reader:
        listed = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            assert msg is not None
            deserialized[conn.topic] = deserialized.get(conn.topic, 0) + 1
    return listed, deserialized, types


def test_rust_bag_reads_in_rosbags(bins: Path, tmp_path: Path) -> None:
    bag = tmp_path / 'episode'
    out = run(
        bins, 'bags_testbin', 'write', str(bag), '--robots', '2', '--seconds', '1.5',
        '--notes', '--custom', 'task=square', '--custom', 'note=a: b # c',
    )
    assert out.returncode == 0, out.stderr
    assert (bag / 'episode_0.mcap').is_file()
    listed, deserialized, types = read_with_rosbags(bag)
    assert len(listed) == 9
    assert listed == deserialized  # every topic listed, every message deserializes
    assert sum(listed.values()) == 2 * (150 + 30 + 30 + 2) + 3
    assert types['/robot_1/camera/front/points'] == 'sensor_msgs/msg/PointCloud2'
    # rosbags' own YAML library (ruamel) reads custom_data back unchanged.
    doc = YAML(typ='safe').load((bag / 'metadata.yaml').read_text())
    assert doc['rosbag2_bagfile_information']['custom_data'] == {'task': 'square', 'note': 'a: b # c'}
    with Reader(bag) as reader:
        assert reader.message_count == sum(listed.values())
        for conn in reader.connections:
            assert re.fullmatch(r'RIHS01_[0-9a-f]{64}', conn.digest)
            assert conn.ext.offered_qos_profiles
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=store) as reader:
        conns = [c for c in reader.connections if c.topic == '/robot_0/joint_states']
        first = next(reader.messages(connections=conns))
        msg = reader.deserialize(first[2], conns[0].msgtype)
        assert list(msg.name)[0] == 'panda_joint1' and len(msg.position) == 9
        conns = [c for c in reader.connections if c.topic == '/notes']
        texts = [reader.deserialize(raw, c.msgtype).data for c, _, raw in reader.messages(connections=conns)]
        assert texts == ['note 0', 'note 50', 'note 100']


def test_bag_schemas_alone_suffice(bins: Path, tmp_path: Path) -> None:
    """Without a typestore rosbags builds the types from the bag's ros2msg schemas."""
    bag = tmp_path / 'b'
    assert run(bins, 'bags_testbin', 'write', str(bag), '--seconds', '0.5').returncode == 0
    with AnyReader([bag]) as reader:
        n = sum(1 for c, _, raw in reader.messages() if reader.deserialize(raw, c.msgtype))
        assert n == sum(c.msgcount for c in reader.connections) > 0


def test_qos_mismatch_trap_is_detected(bins: Path, tmp_path: Path) -> None:
    """rosbags silently skips a topic whose YAML QoS differs from its channel's; verify says so."""
    bag = tmp_path / 'trap'
    assert run(bins, 'bags_testbin', 'write', str(bag), '--seconds', '0.5').returncode == 0
    meta = bag / 'metadata.yaml'
    meta.write_text(meta.read_text().replace('reliability: reliable', 'reliability: best_effort', 1))
    listed, deserialized, _ = read_with_rosbags(bag)
    assert deserialized.get('/robot_0/joint_states', 0) == 0 < listed['/robot_0/joint_states']
    out = run(bins, 'hitl_bags', 'info', '--verify', str(bag))
    assert out.returncode != 0
    assert 'offered_qos_profiles' in out.stderr


def test_rosbags_bag_reads_in_rust(bins: Path, tmp_path: Path) -> None:
    bag = tmp_path / 'from_rosbags'
    subprocess.run(
        [sys.executable, str(HERE / 'make_rosbags_fixture.py'), str(bag)], check=True, timeout=TIMEOUT_S
    )
    out = run(bins, 'hitl_bags', 'info', '--json', '--verify', str(bag))
    assert out.returncode == 0, out.stderr
    (info,) = json.loads(out.stdout)
    counts = {t['name']: t['message_count'] for t in info['topics']}
    assert counts == {'/joint_states': 20, '/ee_pose': 10, '/camera/image_raw': 4, '/chatter': 3}
    assert info['custom_data'] == {'task': 'square', 'operator': 'scripted'}
    assert info['message_count'] == 37
    assert abs(info['duration_s'] - 0.19) < 1e-9


def test_killed_bag_reindexes_and_reads_in_rosbags(bins: Path, tmp_path: Path) -> None:
    """A bag cut mid-chunk (as a SIGKILL leaves it) is repaired by `hitl_bags reindex`."""
    bag = tmp_path / 'cut'
    assert run(bins, 'bags_testbin', 'write', str(bag), '--seconds', '3').returncode == 0
    mcap = bag / 'cut_0.mcap'
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.6)])
    (bag / 'metadata.yaml').unlink()
    out = run(bins, 'hitl_bags', 'info', str(bag))
    assert out.returncode != 0 and 'reindex' in out.stderr
    out = run(bins, 'hitl_bags', 'reindex', str(bag))
    assert out.returncode == 0, out.stderr
    listed, deserialized, _ = read_with_rosbags(bag)
    assert listed == deserialized and sum(listed.values()) > 0
    assert run(bins, 'hitl_bags', 'info', '--verify', str(bag)).returncode == 0


def test_cli_errors(bins: Path, tmp_path: Path) -> None:
    out = run(bins, 'hitl_bags', 'info', str(tmp_path / 'missing'))
    assert out.returncode != 0 and 'not a bag directory' in out.stderr
    bad = tmp_path / 'bad'
    bad.mkdir()
    (bad / 'metadata.yaml').write_text('rosbag2_bagfile_information: [1, 2')
    out = run(bins, 'hitl_bags', 'info', str(bad))
    assert out.returncode != 0 and 'invalid metadata' in out.stderr
    shutil.copytree(HERE / 'fixtures' / 'rosbags_v9', tmp_path / 'lost')
    (tmp_path / 'lost' / 'rosbags_v9.mcap').unlink()
    out = run(bins, 'hitl_bags', 'info', str(tmp_path / 'lost'))
    assert out.returncode != 0 and 'rosbags_v9.mcap' in out.stderr
    out = run(bins, 'hitl_bags', 'reindex', str(bad))
    assert out.returncode != 0 and 'no .mcap file' in out.stderr


def test_checked_in_definitions_parse_and_hash() -> None:
    """Every schema text in bags/msgdefs parses with rosbags and has the recorded RIHS01 hash."""
    from rosbags.typesys import get_types_from_msg

    defs = HERE.parent / 'msgdefs'
    hashes = dict(line.split() for line in (defs / 'hashes.txt').read_text().splitlines())
    assert len(hashes) >= 15
    for name, rihs in hashes.items():
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg((defs / f'{name}.msg').read_text(), name))
        assert store.hash_rihs01(name) == rihs, name


def test_cli_rejects_corrupt_mcap(bins: Path, tmp_path: Path) -> None:
    bag = tmp_path / 'corrupt'
    shutil.copytree(HERE / 'fixtures' / 'rosbags_v9', bag)
    mcap = bag / 'rosbags_v9.mcap'
    data = bytearray(mcap.read_bytes())
    data[-40:] = b'\xff' * 40  # smash the footer and summary offsets
    mcap.write_bytes(bytes(data))
    out = run(bins, 'hitl_bags', 'info', str(bag))
    assert out.returncode != 0 and 'corrupt MCAP' in out.stderr, out.stderr


def test_same_bag_as_rosbags_writer(bins: Path, tmp_path: Path) -> None:
    """Copying our bag with rosbags' own writer (version 9, mcap) gives the same metadata.yaml
    (up to file names and ros_distro) and the same schemas, QoS and type hashes."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ours = tmp_path / 'ours'
    assert run(bins, 'bags_testbin', 'write', str(ours), '--seconds', '0.3', '--notes').returncode == 0
    theirs = tmp_path / 'theirs'
    with Reader(ours) as reader, Writer(theirs, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for c in reader.connections:
            conns[c.id] = writer.add_connection(
                c.topic,
                c.msgtype,
                msgdef=c.msgdef.data,
                rihs01=c.digest,
                offered_qos_profiles=c.ext.offered_qos_profiles,
            )
        for c, t, raw in reader.messages():
            writer.write(conns[c.id], t, raw)
    yaml = YAML(typ='safe')
    a = yaml.load((ours / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    b = yaml.load((theirs / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert a.pop('ros_distro') == 'jazzy'
    b.pop('ros_distro')
    assert a.pop('relative_file_paths') == ['ours_0.mcap']
    assert b.pop('relative_file_paths') == ['theirs.mcap']
    files_a, files_b = a.pop('files'), b.pop('files')
    assert files_a[0].pop('path') == 'ours_0.mcap' and files_b[0].pop('path') == 'theirs.mcap'
    assert files_a == files_b
    assert a.pop('custom_data') is None and b.pop('custom_data') in (None, {})
    assert a == b
    with Reader(ours) as ra, Reader(theirs) as rb:
        for ca, cb in zip(ra.connections, rb.connections, strict=True):
            assert (ca.topic, ca.msgtype, ca.digest) == (cb.topic, cb.msgtype, cb.digest)
            assert ca.msgdef == cb.msgdef and ca.msgdef.data
            if ca.msgtype != 'std_msgs/msg/String':
                assert 'MSG: std_msgs/Header' in ca.msgdef.data
            assert ca.ext == cb.ext and ca.ext.offered_qos_profiles
        assert [(c.topic, t, raw) for c, t, raw in ra.messages()] == [
            (c.topic, t, raw) for c, t, raw in rb.messages()
        ]


def test_sigkilled_writer_reindexed_reads_in_rosbags(bins: Path, tmp_path: Path) -> None:
    """kill -9 a real-time writer mid-way; after `hitl_bags reindex` rosbags reads every
    message logged at least 1 s before the last write the writer reported."""
    bag = tmp_path / 'killed'
    child = subprocess.Popen(
        [str(bins / 'bags_testbin'), 'write', str(bag), '--seconds', '20', '--realtime',
         '--custom', 'task=square'],
        stdout=subprocess.PIPE,
        text=True,
    )
    times: list[int] = []
    try:
        assert child.stdout is not None
        for line in child.stdout:
            times.append(int(line.split()[2]))
            if len(times) >= 300:
                break
    finally:
        child.kill()  # SIGKILL
        child.wait(timeout=TIMEOUT_S)
    assert child.returncode == -9
    must_have = sum(1 for t in times if t + 10**9 <= times[-1])
    assert must_have > 100
    out = run(bins, 'hitl_bags', 'reindex', str(bag))
    assert out.returncode == 0, out.stderr
    listed, deserialized, _ = read_with_rosbags(bag)
    assert listed == deserialized
    assert sum(deserialized.values()) >= must_have
    doc = YAML(typ='safe').load((bag / 'metadata.yaml').read_text())
    custom = doc['rosbag2_bagfile_information']['custom_data']
    # The repair is recorded (issue 15, decision 0010); the writer's own data is kept.
    assert custom.pop('repaired') == 'reindex'
    assert 'messages kept' in custom.pop('repair_note')
    assert custom == {'task': 'square'}


def project_typestore():
    """ROS 2 Jazzy's types plus this project's hitl_tamp_msgs messages."""
    from rosbags.typesys import get_types_from_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    for path in sorted((ROOT / 'hitl_tamp_msgs' / 'msg').glob('*.msg')):
        store.register(get_types_from_msg(path.read_text(), f'hitl_tamp_msgs/msg/{path.stem}'))
    return store


@pytest.mark.skipif(
    os.environ.get('HITL_NETNS') != '1',
    reason='opens DDS participants: run inside scripts/netns-run (as scripts/test-all does)',
)
def test_recorded_episode_reads_in_rosbags(bins: Path, tmp_path: Path) -> None:
    """A recorder node records an episode a DDS peer publishes; rosbags reads every message."""
    out = tmp_path / 'out'
    recorder = subprocess.Popen(
        [str(bins / 'recorder'), '--ros-args', '-r', '__ns:=/robot_3', '-p', f'out_dir:={out}'],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, 'HITL_REQUIRE_ISOLATION': '1'},
    )
    bag = out / 'square' / 'robot_3' / 'robot_3-0005'
    try:
        demo = run(
            bins, 'recorder_driver', 'demo', '--ns', '/robot_3', '--episode-id', 'robot_3/0005',
            '--messages', '15', '--wait-bag', str(bag),
        )
        assert demo.returncode == 0, demo.stderr
        sent = json.loads(demo.stdout.strip().splitlines()[-1])['sent']
    finally:
        recorder.terminate()
        _, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err
    store = project_typestore()
    deserialized: dict[str, int] = {}
    with AnyReader([bag], default_typestore=store) as reader:
        listed = {c.topic: c.msgcount for c in reader.connections}
        for conn, _t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            deserialized[conn.topic] = deserialized.get(conn.topic, 0) + 1
            if conn.topic == '/robot_3/joint_states':
                assert msg.name[0] == 'panda_joint1'
            if conn.topic == '/robot_3/episode':
                assert msg.task == 'square' and msg.episode_id == 'robot_3/0005'
    # Every recorded topic is listed (those with no publisher too), and counts match what was
    # sent and what deserialized.
    assert {t for t, n in listed.items() if n > 0} == set(sent)
    assert {t: n for t, n in listed.items() if n > 0} == sent
    assert deserialized == sent
    assert '/robot_3/camera/wrist/image_raw' in listed
    doc = YAML(typ='safe').load((bag / 'metadata.yaml').read_text())
    custom = doc['rosbag2_bagfile_information']['custom_data']
    assert custom['task'] == 'square'
    assert custom['seed'] == '42'
    assert custom['mode'] == 'HUMAN'
    assert custom['operator'] == 'scripted'
    assert custom['outcome'] == 'SUCCESS'
    assert custom['robot'] == 'robot_3'
    # The recorded bag exports: one demo (its HUMAN segment), images as uint8 HWC.
    import importlib.util

    import h5py

    spec = importlib.util.spec_from_file_location('export_robomimic', ROOT / 'bags' / 'scripts' / 'export_robomimic.py')
    exporter = importlib.util.module_from_spec(spec)
    sys.modules['export_robomimic'] = exporter
    spec.loader.exec_module(exporter)
    summary = exporter.export([bag], tmp_path / 'demos.hdf5', 'square')
    assert summary['demos'] == 1, summary
    with h5py.File(tmp_path / 'demos.hdf5', 'r') as f:
        g = f['data/demo_0']
        n = g.attrs['num_samples']
        assert g['actions'].shape == (n, 7)
        assert g['obs/agentview_image'].dtype == np.uint8
        assert g['obs/agentview_image'].shape == (n, 84, 84, 3)
