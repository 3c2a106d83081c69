#!/usr/bin/env python3
"""The paper's operator-time table (HITL-TAMP paper, Table 1; issue 16), measured here task by task:
for each task, HITL-TAMP with a fleet of robots per operator (`tests/harness --mode hitl`) and
conventional teleoperation of one robot (`--mode conventional`), both under the same scripted
operator, then a table of demos per operator-minute each way, their ratio, the projected operator
minutes for 200 demos and the human steps per segment, beside the paper's figures.

    tests/tools/paper_table.py [--tasks square,coffee,...] [--robots 6] [--hitl-episodes 3]
                               [--conventional-episodes 3] [--seed 0] [--release] [--out DIR]
    tests/tools/paper_table.py --quick      # Square only, 2 robots x 1 episode, 1 conventional

Writes OUT/results.json, OUT/results.md (the table) and OUT/results.svg (the ratio per task, ours
beside the paper's), OUT/<task>/{hitl,conventional}/ (the harness's own folders). Nothing is
built here: build first (`cargo build --workspace`, or `--release` with `cargo build --release
--workspace`). Standard library only.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

TASKS = [
    "square", "square_broad", "coffee", "coffee_broad", "three_piece_assembly",
    "three_piece_assembly_broad", "tool_hang", "tool_hang_broad", "stack_three",
]

# The paper's Table 1: operator minutes to collect 200 demos, (HITL-TAMP with 6 robots per
# operator, conventional teleoperation); and its human steps per segment where the issue cites
# them. Tasks the table does not list have no paper figure here.
PAPER_MINUTES = {
    "square": (13.5, 35.0),
    "coffee": (22.6, 46.4),
    "tool_hang": (48.0, 97.1),
    "three_piece_assembly": (30.0, 60.0),
    "coffee_preparation": (78.4, 132.7),
}
PAPER_HUMAN_STEPS = {"coffee": 71.6, "tool_hang_broad": 70.4, "coffee_preparation": 43.8}


def run_harness(args: list[str], timeout_s: float) -> dict:
    """Runs `tests/harness ARGS`, returns its final JSON line (or an error record)."""
    cmd = [str(ROOT / "tests" / "harness"), *args]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout_s:.0f} s"}
    lines = [l for l in p.stdout.splitlines() if l.startswith("{")]
    if not lines:
        return {"error": f"exit {p.returncode}, no final line; stderr ends: {p.stderr[-400:]}"}
    out = json.loads(lines[-1])
    out["exit"] = p.returncode
    return out


def row(task: str, hitl: dict, conv: dict) -> dict:
    """One table row from the two runs' final lines."""
    h, c = hitl.get("demos_per_operator_min"), conv.get("demos_per_operator_min")
    ratio = h / c if h and c else None
    paper = PAPER_MINUTES.get(task)
    return {
        "task": task,
        "hitl": {k: hitl.get(k) for k in ("robots", "episodes", "successes", "tamp_failures",
                                          "human_failures", "wall_s", "operator_busy_s",
                                          "operator_busy_fraction", "mean_human_segment_steps",
                                          "error")},
        "conventional": {k: conv.get(k) for k in ("robots", "episodes", "successes",
                                                  "human_failures", "wall_s", "operator_busy_s",
                                                  "mean_human_segment_steps", "error")},
        "hitl_demos_per_operator_min": h,
        "conventional_demos_per_operator_min": c,
        "ratio": ratio,
        "hitl_minutes_for_200": 200.0 / h if h else None,
        "conventional_minutes_for_200": 200.0 / c if c else None,
        "paper_minutes_for_200": paper,
        "paper_ratio": paper[1] / paper[0] if paper else None,
        "human_steps_per_segment": hitl.get("mean_human_segment_steps"),
        "paper_human_steps_per_segment": PAPER_HUMAN_STEPS.get(task),
    }


def fmt(v, digits=1) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def markdown(rows: list[dict], meta: dict) -> str:
    out = [
        f"Operator time, HITL-TAMP ({meta['robots']} robots per operator, {meta['hitl_episodes']} "
        f"episodes each) against conventional teleoperation (1 robot, {meta['conventional_episodes']} "
        f"episodes), the same scripted operator; seed {meta['seed']}, {meta['profile']} build, "
        f"commit {meta['commit']}, {meta['date']}.",
        "",
        "| task | HITL demos/op-min | conv. demos/op-min | ratio | paper ratio | op-min for 200, HITL / conv. | paper | human steps/segment | paper | conv. steps/episode | operator busy, HITL | successes HITL, conv. |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        p = r["paper_minutes_for_200"]
        out.append(
            f"| {r['task']} | {fmt(r['hitl_demos_per_operator_min'])} | "
            f"{fmt(r['conventional_demos_per_operator_min'])} | {fmt(r['ratio'], 2)}× | "
            f"{fmt(r['paper_ratio'], 2) + '×' if r['paper_ratio'] else '–'} | "
            f"{fmt(r['hitl_minutes_for_200'])} / {fmt(r['conventional_minutes_for_200'])} | "
            f"{f'{p[0]} / {p[1]}' if p else '–'} | {fmt(r['human_steps_per_segment'])} | "
            f"{fmt(r['paper_human_steps_per_segment'])} | "
            f"{fmt(r['conventional']['mean_human_segment_steps'])} | "
            f"{fmt(r['hitl'].get('operator_busy_fraction') and 100 * r['hitl']['operator_busy_fraction'], 0)} % | "
            f"{fmt(r['hitl']['successes'])}/{fmt(r['hitl']['episodes'])}, "
            f"{fmt(r['conventional']['successes'])}/{fmt(r['conventional']['episodes'])} |"
        )
    return "\n".join(out) + "\n"


def svg(rows: list[dict]) -> str:
    """Grouped bars: our ratio and the paper's per task."""
    w, h, left, bottom, top = 120 + 90 * len(rows), 320, 60, 90, 30
    vmax = max([3.0] + [r["ratio"] or 0 for r in rows] + [r["paper_ratio"] or 0 for r in rows])
    y = lambda v: top + (h - top - bottom) * (1 - v / vmax)  # noqa: E731
    e = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">',
         f'<text x="{left}" y="18" font-size="14">Demos per operator-minute, HITL-TAMP over conventional</text>']
    for t in range(int(vmax) + 1):
        e.append(f'<line x1="{left}" x2="{w - 20}" y1="{y(t):.1f}" y2="{y(t):.1f}" stroke="#ddd"/>')
        e.append(f'<text x="{left - 8}" y="{y(t) + 4:.1f}" text-anchor="end">{t}×</text>')
    for i, r in enumerate(rows):
        x0 = left + 20 + 90 * i
        for j, (v, colour) in enumerate([(r["ratio"], "#1f77b4"), (r["paper_ratio"], "#ff7f0e")]):
            if v:
                e.append(f'<rect x="{x0 + 28 * j}" y="{y(v):.1f}" width="26" height="{y(0) - y(v):.1f}" fill="{colour}"/>')
                e.append(f'<text x="{x0 + 28 * j + 13}" y="{y(v) - 4:.1f}" text-anchor="middle" font-size="10">{v:.1f}</text>')
        e.append(f'<text transform="translate({x0 + 27},{h - bottom + 14}) rotate(30)" font-size="11">{r["task"]}</text>')
    e.append(f'<rect x="{w - 170}" y="{top}" width="12" height="12" fill="#1f77b4"/><text x="{w - 152}" y="{top + 11}">measured here</text>')
    e.append(f'<rect x="{w - 170}" y="{top + 18}" width="12" height="12" fill="#ff7f0e"/><text x="{w - 152}" y="{top + 29}">paper (Table 1)</text>')
    e.append("</svg>")
    return "\n".join(e) + "\n"


def report(out: Path) -> int:
    """Rewrites results.md and results.svg from OUT/results.json."""
    data = json.loads((out / "results.json").read_text())
    (out / "results.md").write_text(markdown(data["rows"], data["meta"]))
    (out / "results.svg").write_text(svg(data["rows"]))
    print(markdown(data["rows"], data["meta"]))
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default=",".join(TASKS), help="comma-separated task ids")
    ap.add_argument("--robots", type=int, default=6, help="HITL-TAMP fleet size (the paper: 6)")
    ap.add_argument("--hitl-episodes", type=int, default=3, help="episodes per robot")
    ap.add_argument("--conventional-episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--release", action="store_true", help="run the release binaries")
    ap.add_argument("--timeout-s", type=float, default=1800.0, help="per harness run")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--quick", action="store_true", help="Square, 2 robots x 1 episode, 1 conventional")
    ap.add_argument("--report-only", action="store_true", help="rewrite the table and plot of --out from its results.json")
    a = ap.parse_args()
    if a.report_only:
        if a.out is None:
            print("paper_table: --report-only needs --out", file=sys.stderr)
            return 2
        return report(a.out.resolve())
    if a.quick:
        a.tasks, a.robots, a.hitl_episodes, a.conventional_episodes = "square", 2, 1, 1
    tasks = [t for t in a.tasks.split(",") if t]
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        print(f"paper_table: unknown task(s) {unknown}; valid: {', '.join(TASKS)}", file=sys.stderr)
        return 2
    for name in ("robots", "hitl_episodes", "conventional_episodes"):
        if getattr(a, name) < 1:
            print(f"paper_table: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    out = (a.out or ROOT / "harness_out" / f"paper-table-{int(time.time())}").resolve()
    out.mkdir(parents=True, exist_ok=True)
    common = ["--release"] if a.release else []
    rows = []
    for task in tasks:
        print(f"[paper_table] {task}: HITL-TAMP, {a.robots} robots x {a.hitl_episodes}", file=sys.stderr)
        hitl = run_harness([*common, "--task", task, "--robots", str(a.robots), "--episodes",
                            str(a.hitl_episodes), "--mode", "hitl", "--seed", str(a.seed),
                            "--out", str(out / task / "hitl")], a.timeout_s)
        print(f"[paper_table] {task}: conventional, 1 robot x {a.conventional_episodes}", file=sys.stderr)
        conv = run_harness([*common, "--task", task, "--robots", "1", "--episodes",
                            str(a.conventional_episodes), "--mode", "conventional", "--seed",
                            str(a.seed + 500000), "--out", str(out / task / "conventional")], a.timeout_s)
        rows.append(row(task, hitl, conv))
        print(f"[paper_table] {task}: ratio {fmt(rows[-1]['ratio'], 2)}", file=sys.stderr)
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip() or "unknown"
    meta = {"robots": a.robots, "hitl_episodes": a.hitl_episodes,
            "conventional_episodes": a.conventional_episodes, "seed": a.seed,
            "profile": "release" if a.release else "debug", "commit": commit,
            "date": time.strftime("%Y-%m-%d")}
    (out / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2) + "\n")
    (out / "results.md").write_text(markdown(rows, meta))
    (out / "results.svg").write_text(svg(rows))
    print(markdown(rows, meta))
    print(f"[paper_table] wrote {out}/results.md, results.svg, results.json", file=sys.stderr)
    failed = [r["task"] for r in rows if r["ratio"] is None]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
