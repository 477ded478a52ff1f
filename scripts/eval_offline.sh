#!/usr/bin/env bash
# RESULTS.md Table 2 (anomaly localization) and the state-estimation figure:
# collects held-out demonstrations (seeds 5000.., never used for training),
# serves models/peg_insert (newest, or --model NAME[:VERSION]) and runs
# mdf_offline_eval on them. State estimates use 10 deterministic DDIM steps
# (eta 0) whatever the model's sampling defaults.
#
# Usage: scripts/eval_offline.sh [--windows N] [--out DIR] [--model M[:V]]
# Env:   MDF_BUILD_DIR (default build), MDF_EVAL_REPOSITORY (default models),
#        MDF_EVAL_PORT (default 50073)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${MDF_BUILD_DIR:-$root/build}"
port="${MDF_EVAL_PORT:-50073}"
windows=200
out="$root/results/offline"
model=peg_insert
while (($#)); do
  case "$1" in
    --model) model="$2"; shift 2 ;;
    --windows) windows="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
mkdir -p "$out"
# shellcheck source=scripts/eval_lib.sh
source "$root/scripts/eval_lib.sh"

heldout="$out/heldout_5000.h5"
if [[ ! -f "$heldout" ]]; then
  "$build/sim_client/mdf_sim" collect --episodes 40 --workers 1 --seed 5000 \
    --valid_fraction 0.5 --out "$heldout" 2>/dev/null
fi
serve "$model"
"$build/sim_client/mdf_offline_eval" anomaly --server="127.0.0.1:$port" \
  --data="$heldout" --windows="$windows" --seed=1 --out="$out/table2.json" \
  --log_level=warn
"$build/sim_client/mdf_offline_eval" state --server="127.0.0.1:$port" \
  --data="$heldout" --windows=100 --seed=1 --steps=10 --eta=0 \
  --figure="$out/state_estimate.png" \
  --out="$out/state.json" --log_level=warn
stop_server
