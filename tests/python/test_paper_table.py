"""`tests/tools/paper_table.py` (issue 16, the paper's operator-time table): its `--quick` variant
runs HITL-TAMP (2 robots) and conventional teleoperation (1 robot) of Square through the harness
and writes the table, the JSON and the plot; bad arguments are refused naming them.

Needs the nodes and the harness built (`cargo build --workspace`); runs inside the suite's private
network namespace (scripts/netns-run), as every test that opens DDS. Bounded by subprocess
timeouts.
"""
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
TOOL = REPO / "tests" / "tools" / "paper_table.py"


def test_quick_table_has_both_rates_their_ratio_and_the_papers(tmp_path):
    p = subprocess.run([sys.executable, str(TOOL), "--quick", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    data = json.loads((tmp_path / "results.json").read_text())
    (r,) = data["rows"]
    assert r["task"] == "square"
    assert r["hitl"]["successes"] == 2 and r["conventional"]["successes"] == 1
    h, c = r["hitl_demos_per_operator_min"], r["conventional_demos_per_operator_min"]
    assert h > 0 and c > 0
    assert abs(r["ratio"] - h / c) < 1e-9
    assert abs(r["hitl_minutes_for_200"] - 200 / h) < 1e-9
    assert r["paper_minutes_for_200"] == [13.5, 35.0]
    md = (tmp_path / "results.md").read_text()
    assert "| square |" in md and "2.59×" in md
    assert (tmp_path / "results.svg").read_text().startswith("<svg")


def test_unknown_tasks_and_bad_counts_are_refused():
    for args, needle in [(["--tasks", "nosuch"], "nosuch"), (["--robots", "0"], "--robots")]:
        p = subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 2 and needle in p.stderr, p.stderr
