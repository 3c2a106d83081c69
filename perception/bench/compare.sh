#!/usr/bin/env bash
# Generates seeded scenes of every task and runs the Rust bench and (if Open3D imports) the
# Open3D script on the same files, one task at a time with that task's models, printing each
# summary line. Both run on one core (taskset -c $CORE, OMP_NUM_THREADS=1).
#
#   perception/bench/compare.sh [SEEDS=20] [REPEAT=5] [OUT=/tmp/perception-scenes] [CORE=0]
set -euo pipefail
SEEDS=${1:-20}
REPEAT=${2:-5}
OUT=${3:-/tmp/perception-scenes}
CORE=${4:-0}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
cd "$ROOT"
cargo build --release -p perception --bins >&2
BIN=${CARGO_TARGET_DIR:-target}/release
rm -rf "$OUT"
"$BIN/perception_gen_scenes" --out "$OUT" --seeds "$SEEDS" > /dev/null
for task in square stack_three coffee; do
  echo "== $task: rust"
  taskset -c "$CORE" "$BIN/perception_bench" --repeat "$REPEAT" --models "$OUT/models_$task.json" "$OUT/${task}"_[0-9]*.json | tail -1
  if python3 -c 'import open3d' 2>/dev/null; then
    echo "== $task: open3d"
    OMP_NUM_THREADS=1 taskset -c "$CORE" python3 perception/bench/open3d_bench.py --repeat "$REPEAT" \
      --models "$OUT/models_$task.json" "$OUT/${task}"_[0-9]*.json | tail -1
  fi
done
echo "== all tasks, all models: rust"
taskset -c "$CORE" "$BIN/perception_bench" --repeat "$REPEAT" --models "$OUT/models.json" "$OUT"/*_[0-9]*.json | tail -1
