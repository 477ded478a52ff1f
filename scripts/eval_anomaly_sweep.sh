#!/usr/bin/env bash
# RESULTS.md Table 2 and "Anomaly sweeps": accuracy and detection of MDF
# sweeping, MDF global and the reconstruction baseline against anomaly
# magnitude, under the deployment rules (no pcd_full or reward in the
# window, z-scores from nominal statistics only; sim_client/anomaly_sweep.h),
# then EstimateState against its baselines (upper bound, mean cloud,
# nearest neighbour). One command reproduces every number and plot.
#
# Windows come from held-out demonstrations on seeds 8000.. (collected here,
# never used for training or by another study); the nominal scales and the
# global/reconstruction statistics from the calibration demos (seeds
# 6000-6049, the model's monitor calibration set); the state baselines
# search the training demos (seeds 0-499). The Table 2 operating point of
# every kind is DefaultOperatingPoint in sim_client/anomaly_sweep.cc, fixed
# before the run. Kinds run as parallel shards against one server with as
# many engine threads; each shard repeats the (seeded, identical) nominal and
# calibration windows.
#
# Usage: scripts/eval_anomaly_sweep.sh [--model M[:V]] [--out DIR]
#          [--windows_per_point N] [--nominal_windows N]
#          [--calibration_windows N] [--state_windows N] [--shards 1..7]
# Env:   MDF_BUILD_DIR (default build), MDF_DATA_DIR (default data),
#        MDF_EVAL_REPOSITORY (default models), MDF_EVAL_PORT (default 50075)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${MDF_BUILD_DIR:-$root/build}"
data="${MDF_DATA_DIR:-$root/data}"
port="${MDF_EVAL_PORT:-50075}"
model=peg_insert:8
out="$root/results/anomaly_sweep_v8"
per_point=30
nominal=60
calibration=30
state_windows=100
shards=4
while (($#)); do
  case "$1" in
    --model) model="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --windows_per_point) per_point="$2"; shift 2 ;;
    --nominal_windows) nominal="$2"; shift 2 ;;
    --calibration_windows) calibration="$2"; shift 2 ;;
    --state_windows) state_windows="$2"; shift 2 ;;
    --shards) shards="$2"; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
mkdir -p "$out" "$data"
name="${model%%:*}" version="${model##*:}"
[[ "$model" == *:* ]] || version=0
model_file="${MDF_EVAL_REPOSITORY:-$root/models}/$name/$version/model.safetensors"
# shellcheck source=scripts/eval_lib.sh
source "$root/scripts/eval_lib.sh"

collect() {  # collect FILE SEED EPISODES
  [[ -f "$1" ]] && return 0
  nice -n 15 "$build/sim_client/mdf_sim" collect --episodes "$3" --workers 1 \
    --seed "$2" --valid_fraction 0.5 --out "$1" 2>/dev/null
}
heldout="$out/heldout_8000.h5"
collect "$heldout" 8000 60
collect "$data/heldout_demos_noisy.h5" 6000 50
collect "$data/peg_demos_v2_noisy.h5" 0 500

MDF_EVAL_SERVER_FLAGS="--engine_threads=$shards ${MDF_EVAL_SERVER_FLAGS:-}"
serve "$model"

kinds=(wrench_step wrench_drift cloud_outliers cloud_shift cloud_occlusion
  stale_cloud proprio_glitch)
groups=()
for ((s = 0; s < shards; s++)); do groups+=(""); done
for i in "${!kinds[@]}"; do
  g=$((i % shards))
  groups[g]="${groups[g]:+${groups[g]},}${kinds[i]}"
done
sweep() {  # sweep KINDS REPORT_STEM [flags...]: one shard in the background
  local kinds="$1" stem="$2"
  shift 2
  nice -n 15 "$build/sim_client/mdf_offline_eval" sweep \
    --server="127.0.0.1:$port" --data="$heldout" \
    --calibration_data="$data/heldout_demos_noisy.h5" \
    --model_file="$model_file" --kinds="$kinds" \
    --windows_per_point="$per_point" --nominal_windows="$nominal" \
    --calibration_windows="$calibration" --seed=1 --timeout_s=600 \
    --plot_dir="$out" --out="$out/$stem.json" --log_level=warn "$@" \
    >"$out/$stem.txt" &
  pids+=($!)
}
pids=()
for g in "${groups[@]}"; do sweep "$g" "sweep_${g//,/+}"; done
for p in "${pids[@]}"; do wait "$p"; done
# Uniform windows start in contact rarely (the last frames of a demo): the
# wrench kinds again with every onset in contact.
pids=()
sweep wrench_step sweep_contact_wrench_step --wrench_phase=contact
sweep wrench_drift sweep_contact_wrench_drift --wrench_phase=contact
for p in "${pids[@]}"; do wait "$p"; done

nice -n 15 "$build/sim_client/mdf_offline_eval" state \
  --server="127.0.0.1:$port" --data="$heldout" \
  --train_data="$data/peg_demos_v2_noisy.h5" --model_file="$model_file" \
  --windows="$state_windows" --seed=1 --steps=10 --eta=0 \
  --figure="$out/state_estimate.png" --hole_figure="$out/state_hole.png" \
  --out="$out/state_baselines.json" --log_level=warn
stop_server
python3 "$root/scripts/anomaly_sweep_table.py" "$out"/sweep_*.json \
  --state "$out/state_baselines.json" >"$out/tables.md"
cat "$out/tables.md"
