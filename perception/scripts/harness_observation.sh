#!/usr/bin/env bash
# Issue 7, "through the node": TAMP-gated Square episodes with the gates observing
# objects/estimated (one perception node per robot) or objects/ground_truth at a noise level,
# through tests/harness. Every run is one episode per robot (--episodes 1) with its own base
# seed, so robot i's episode in run k has the seed S + k + 10000 i, the same seeds as
# `tests/harness --robots R --episodes K --seed S`. One episode per run because sim_robot's
# camera topics stall after a reset (their schedule is in simulated time since the reset,
# so after a reset nothing is rendered until the new episode's time passes the previous
# episode's length; see perception/README.md) and a gate observing estimates then never gets
# an estimate of the new scene.
#
#   perception/scripts/harness_observation.sh OBSERVATION NOISE [RUNS] [ROBOTS] [SEED] [OUT]
#
# OBSERVATION: ground_truth | estimated; NOISE: 0 | 1 | 2. Prints each run's final JSON line
# and a total: episodes, successes, TAMP / human failures. Builds nothing (tests/harness).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
obs=${1:?ground_truth or estimated}
noise=${2:?0, 1 or 2}
runs=${3:-10}
robots=${4:-2}
seed=${5:-200}
out=${6:-/tmp/harness-observation}
mkdir -p "$out"
total=0 ok=0 tamp=0 human=0
for ((k = 0; k < runs; k++)); do
  dir="$out/$obs-L$noise-s$((seed + k))"
  line=$("$root/tests/harness" --task square --robots "$robots" --episodes 1 --mode hitl \
    --seed $((seed + k)) --observation "$obs" --noise-level "$noise" --out "$dir" \
    2>"$dir.stderr" | tail -n 1) || true
  echo "$line"
  read -r e s t h < <(python3 -c 'import json,sys
d=json.loads(sys.argv[1]) if sys.argv[1].startswith("{") else {}
print(d.get("episodes",0), d.get("successes",0), d.get("tamp_failures",0), d.get("human_failures",0))' "$line")
  total=$((total + e)) ok=$((ok + s)) tamp=$((tamp + t)) human=$((human + h))
done
echo "{\"observation\":\"$obs\",\"noise_level\":$noise,\"runs\":$runs,\"robots\":$robots,\"seed\":$seed,\"episodes\":$total,\"successes\":$ok,\"tamp_failures\":$tamp,\"human_failures\":$human}"
