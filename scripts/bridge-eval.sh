#!/usr/bin/env bash
# Evaluates one model in the real HighwayEnv (Python highway-env 1.12.1) through the inference daemon on
# held-out seeds, beside the native simulator's `spikedrive eval` of the same model and seeds (the batch
# comparison of docs/bridge.md). Writes OUT.json (every episode of both simulators, the agreement per
# seed) and OUT.txt (the per-seed table), each atomically once the run is complete.
#   usage: scripts/bridge-eval.sh MODEL OUT [FIRST_SEED [EPISODES [BRIDGE_OPTION...]]]  (defaults: 100, 50)
# (bridge options, e.g. --reference-white, go to tools/highway_bridge.py as they are).
# SPIKEDRIVE_BIN names the binary to use (default: target/release/spikedrive, built if absent).
set -euo pipefail
[ $# -ge 2 ] || { sed -n 2,8p "$0"; exit 2; }
model=$1 out=$2 seed=${3:-100} episodes=${4:-50}
shift $(($# < 4 ? $# : 4))
root=$(cd "$(dirname "$0")/.." && pwd)
py=$("$root/scripts/setup-python.sh")
bin=${SPIKEDRIVE_BIN:-$root/target/release/spikedrive}
[ -x "$bin" ] || (cd "$root" && cargo build --release --quiet)
[ -f "$model/manifest.json" ] || { echo "bridge-eval: $model holds no model (manifest.json)" >&2; exit 2; }
mkdir -p "$(dirname "$out")"
prefix="bridge-eval-$$"
"$bin" daemon --model "$model" --service-prefix "$prefix" --quiet &
daemon=$!
# Temporary files of this run only: a second run for the same OUT neither reads nor removes them.
json_tmp="$out.json.$$.tmp" txt_tmp="$out.txt.$$.tmp"
trap 'kill "$daemon" 2>/dev/null || true; wait "$daemon" 2>/dev/null || true; rm -f "$json_tmp" "$txt_tmp"' EXIT
"$py" "$root/tools/highway_bridge.py" --model "$model" --service-prefix "$prefix" \
    --seed "$seed" --episodes "$episodes" --native "$bin" "$@" >"$json_tmp" 2>"$txt_tmp"
sync "$json_tmp" "$txt_tmp"
mv "$json_tmp" "$out.json"
mv "$txt_tmp" "$out.txt"
sync "$(dirname "$out")"
tail -n 4 "$out.txt"
