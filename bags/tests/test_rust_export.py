"""`hitl_bags export` (Rust, .npz) and `scripts/export_robomimic.py` (Python, HDF5) agree array by
array on the same bags (issue 6: "both must agree").

Bags: a Square episode recorded in-process from the simulator with both cameras
(`bags/examples/osc_replay.rs record --images`), and the rosbags-written episodes of
test_export_robomimic.py (two with a HUMAN segment, one of them unsuccessful, and one without
any, which both skip). Every HDF5 dataset must be the .npz member of the same path with the same
dtype and shape; values are equal exactly, except the actions, computed in float64 by numpy and
by Rust and then rounded to float32, which may differ by one float32 rounding step (BLAS and
Rust may sum a norm in another order): at most 2**-23 apart. The HDF5 attributes equal the
members of `attributes.json`.

Run: `python3 -m pytest bags/tests/test_rust_export.py` (builds the binaries with cargo unless
BAGS_BIN_DIR is set and holds `hitl_bags` and `examples/osc_replay`). No DDS.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
TIMEOUT_S = 300


def load(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, mod)
    spec.loader.exec_module(mod)
    return sys.modules[name]


exporter = load('export_robomimic', HERE.parent / 'scripts' / 'export_robomimic.py')
fixtures = load('test_export_robomimic', HERE / 'test_export_robomimic.py')


@pytest.fixture(scope='session')
def exes() -> dict[str, Path]:
    if env := os.environ.get('BAGS_BIN_DIR'):
        d = Path(env)
        if (d / 'hitl_bags').exists() and (d / 'examples' / 'osc_replay').exists():
            return {'hitl_bags': d / 'hitl_bags', 'osc_replay': d / 'examples' / 'osc_replay'}
    subprocess.run(
        ['cargo', 'build', '-q', '--locked', '-p', 'bags', '--bin', 'hitl_bags', '--example', 'osc_replay'],
        cwd=ROOT, check=True, timeout=1800,
    )
    d = Path(os.environ.get('CARGO_TARGET_DIR', ROOT / 'target')) / 'debug'
    return {'hitl_bags': d / 'hitl_bags', 'osc_replay': d / 'examples' / 'osc_replay'}


def run(exe: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=TIMEOUT_S)


def hdf5_datasets(f: h5py.File) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            out[name] = obj[()]
    f.visititems(visit)
    return out


def hdf5_attrs(f: h5py.File) -> dict[str, dict]:
    out: dict[str, dict] = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and len(obj.attrs):
            out[name] = {k: (v.item() if hasattr(v, 'item') else v) for k, v in obj.attrs.items()}
    f.visititems(visit)
    return out


def test_rust_and_python_exports_agree(exes: dict[str, Path], tmp_path: Path) -> None:
    sim_bag = tmp_path / 'sim'
    p = run(exes['osc_replay'], 'record', str(sim_bag), '--seed', '0', '--images')
    assert p.returncode == 0, p.stderr
    bags = [sim_bag]
    for name, kw in [('ok', {}), ('failed', {'success': False}), ('no_human', {'human': False})]:
        fixtures.write_episode(tmp_path / name, **kw)
        bags.append(tmp_path / name)

    h5 = tmp_path / 'demos.hdf5'
    summary = exporter.export(bags, h5, 'square', valid_fraction=0.34)
    assert summary['demos'] == 3, summary
    npz_path = tmp_path / 'demos.npz'
    p = run(exes['hitl_bags'], 'export', *map(str, bags), '-o', str(npz_path), '--valid', '0.34')
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout.strip().splitlines()[-1]) == {'demos': 3, 'samples': summary['samples']}
    assert 'no_human' in p.stderr and 'no HUMAN segment' in p.stderr

    with h5py.File(h5, 'r') as f, np.load(npz_path) as z:
        want = hdf5_datasets(f)
        attrs = hdf5_attrs(f)
        members = set(z.files) - {'attributes.json'}
        assert members == set(want), (sorted(members ^ set(want)))
        # The sim bag has images, so the comparison covers uint8 HWC arrays too.
        assert 'data/demo_0/obs/agentview_image' in members
        assert 'data/demo_0/obs/robot0_joint_pos' in members
        worst_action = 0.0
        for key, a in want.items():
            b = z[key]
            assert b.dtype == a.dtype, (key, b.dtype, a.dtype)
            assert b.shape == a.shape, (key, b.shape, a.shape)
            if key.endswith('/actions'):
                diff = float(np.max(np.abs(b.astype(np.float64) - a.astype(np.float64)))) if a.size else 0.0
                worst_action = max(worst_action, diff)
                assert diff <= 2.0**-23, (key, diff)
            else:
                assert np.array_equal(a, b), key
        print(f'largest action difference {worst_action:g}')
        rust_attrs = json.loads(z['attributes.json'])
    assert set(rust_attrs) == set(attrs)
    for group, values in attrs.items():
        got = rust_attrs[group]
        assert set(got) == set(values), group
        for k, v in values.items():
            v = v.decode() if isinstance(v, bytes) else v
            assert got[k] == v, (group, k, got[k], v)


def test_export_without_demos_exits_1(exes: dict[str, Path], tmp_path: Path) -> None:
    fixtures.write_episode(tmp_path / 'no_human', human=False)
    p = run(exes['hitl_bags'], 'export', str(tmp_path / 'no_human'), str(tmp_path / 'missing'),
            '-o', str(tmp_path / 'x.npz'))
    assert p.returncode == 1
    assert 'no_human: no HUMAN segment' in p.stderr
    assert 'missing' in p.stderr
    with np.load(tmp_path / 'x.npz') as z:
        assert z['mask/train'].shape == (0,) and z['mask/valid'].shape == (0,)
