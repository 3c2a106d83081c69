#!/usr/bin/env python3
"""The table and the plot of a `scripts/learn` run: policy success rate (TAMP-gated, over
rollouts without TAMP failure) and validation loss against the training step.

    python3 scripts/learn_report.py OUT

Reads OUT/eval/<step>.json (the harness's final lines), OUT/train/ckpt_<step>.json (the
checkpoints' sidecars: validation loss), OUT/collect.json and OUT/export.json; writes
OUT/results.json, OUT/results.md and OUT/results.svg. Standard library only (the plot is
written as SVG by hand, so nothing needs installing).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

# The paper's TAMP-gated low-dim BC-RNN success rates (%, 200 HITL-TAMP demos, best checkpoint).
PAPER = {
    "square": 100.0, "square_broad": 100.0, "coffee": 100.0, "coffee_broad": 99.3,
    "three_piece_assembly": 100.0, "three_piece_assembly_broad": 84.7,
    "tool_hang": 80.7, "tool_hang_broad": 49.3, "coffee_preparation": 96.0,
}


def load(path: Path):
    try:
        text = path.read_text().strip().splitlines()
        return json.loads(text[-1]) if text else None
    except (OSError, json.JSONDecodeError):
        return None


def valid_loss(sidecar: dict | None):
    """The validation NLL a checkpoint's sidecar recorded last (`losses[].valid_loss`)."""
    if not sidecar:
        return None
    for rec in reversed(sidecar.get("losses") or []):
        v = rec.get("valid_loss") if isinstance(rec, dict) else None
        if isinstance(v, (int, float)):
            return float(v)
    return None


def rows(out: Path) -> list[dict]:
    found = []
    for f in sorted((out / "eval").glob("*.json"), key=lambda p: int(p.stem) if p.stem.isdigit() else -1):
        if not f.stem.isdigit():
            continue
        line = load(f) or {}
        side = None
        p = out / "train" / f"ckpt_{f.stem}.json"
        if p.is_file():
            try:
                side = json.loads(p.read_text())
            except json.JSONDecodeError:
                side = None
        found.append({
            "step": int(f.stem),
            "policy_success_rate": line.get("policy_success_rate"),
            "successes": line.get("successes"),
            "valid_episodes": line.get("valid_episodes"),
            "episodes": line.get("episodes"),
            "tamp_failures": line.get("tamp_failures"),
            "valid_loss": valid_loss(side),
        })
    return found


def svg(task: str, data: list[dict]) -> str:
    w, h, left, right, top, bottom = 640, 360, 60, 60, 40, 50
    pw, ph = w - left - right, h - top - bottom
    steps = [r["step"] for r in data] or [0, 1]
    x0, x1 = min(0, min(steps)), max(steps) or 1
    sx = lambda s: left + pw * (s - x0) / ((x1 - x0) or 1)
    rates = [(r["step"], 100 * r["policy_success_rate"]) for r in data if r["policy_success_rate"] is not None]
    losses = [(r["step"], r["valid_loss"]) for r in data if r["valid_loss"] is not None]
    lo = min((l for _, l in losses), default=0.0)
    hi = max((l for _, l in losses), default=1.0)
    if hi - lo < 1e-9:
        hi = lo + 1.0
    sy_rate = lambda v: top + ph * (1 - v / 100)
    sy_loss = lambda v: top + ph * (1 - (v - lo) / (hi - lo))
    e = []
    e.append(f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">')
    e.append(f'<rect width="{w}" height="{h}" fill="white"/>')
    e.append(f'<text x="{w/2}" y="20" text-anchor="middle" font-size="14">{task}: TAMP-gated BC-RNN, success and validation loss</text>')
    e.append(f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>')
    for v in (0, 25, 50, 75, 100):
        y = sy_rate(v)
        e.append(f'<line x1="{left}" x2="{left+pw}" y1="{y}" y2="{y}" stroke="#ddd"/>')
        e.append(f'<text x="{left-6}" y="{y+4}" text-anchor="end" fill="#1f77b4">{v}%</text>')
    for i in range(5):
        v = lo + (hi - lo) * i / 4
        e.append(f'<text x="{left+pw+6}" y="{sy_loss(v)+4}" fill="#d62728">{v:.2f}</text>')
    for s in steps:
        e.append(f'<text x="{sx(s)}" y="{top+ph+16}" text-anchor="middle">{s}</text>')
    e.append(f'<text x="{left+pw/2}" y="{h-10}" text-anchor="middle">training step</text>')
    paper = PAPER.get(task)
    if paper is not None:
        y = sy_rate(paper)
        e.append(f'<line x1="{left}" x2="{left+pw}" y1="{y}" y2="{y}" stroke="#1f77b4" stroke-dasharray="6 4"/>')
        e.append(f'<text x="{left+4}" y="{y-4}" fill="#1f77b4">paper {paper}%</text>')
    for pts, sy, colour in ((rates, sy_rate, "#1f77b4"), (losses, sy_loss, "#d62728")):
        if pts:
            path = " ".join(f"{sx(s):.1f},{sy(v):.1f}" for s, v in pts)
            e.append(f'<polyline points="{path}" fill="none" stroke="{colour}" stroke-width="2"/>')
            for s, v in pts:
                e.append(f'<circle cx="{sx(s):.1f}" cy="{sy(v):.1f}" r="3" fill="{colour}"/>')
    e.append(f'<text x="{left+8}" y="{top+ph-24}" fill="#1f77b4">— policy success rate (left)</text>')
    e.append(f'<text x="{left+8}" y="{top+ph-8}" fill="#d62728">— validation NLL (right)</text>')
    e.append("</svg>")
    return "\n".join(e)


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    out = Path(sys.argv[1])
    collect = load(out / "collect.json") or {}
    export = load(out / "export.json") or {}
    task = collect.get("task") or out.name.rsplit("-", 1)[0]
    data = rows(out)
    best = max((r for r in data if r["policy_success_rate"] is not None),
               key=lambda r: (r["policy_success_rate"], -r["step"]), default=None)
    result = {"task": task, "demos": export.get("demos"), "samples": export.get("samples"),
              "collect": collect, "checkpoints": data, "best": best, "paper_success_pct": PAPER.get(task)}
    (out / "results.json").write_text(json.dumps(result, indent=2) + "\n")
    lines = [f"# {task}: TAMP-gated BC-RNN", "",
             f"{export.get('demos')} demos ({export.get('samples')} samples) from "
             f"{collect.get('successes')} successful HITL-TAMP episodes of {collect.get('episodes')}.", "",
             "| step | validation NLL | policy success (valid rollouts) | TAMP failures | paper |",
             "|---:|---:|---:|---:|---:|"]
    for r in data:
        rate = "—" if r["policy_success_rate"] is None else f"{100*r['policy_success_rate']:.1f} % ({r['successes']}/{r['valid_episodes']})"
        loss = "—" if r["valid_loss"] is None else f"{r['valid_loss']:.3f}"
        lines.append(f"| {r['step']} | {loss} | {rate} | {r['tamp_failures']} | {PAPER.get(task, '—')} % |")
    if best:
        lines += ["", f"Best checkpoint: step {best['step']}, {100*best['policy_success_rate']:.1f} %."]
    (out / "results.md").write_text("\n".join(lines) + "\n")
    (out / "results.svg").write_text(svg(task, data))
    print(json.dumps({"task": task, "best": best}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
