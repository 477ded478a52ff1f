#!/usr/bin/env bash
# Table 1 of RESULTS.md: closed-loop peg insertion on the simulated cell, each
# row over the same seeds of one split, served over gRPC by mdf_server from
# models/. By default every row runs under the deployment rules: latency
# charged to the robot as measured (--clock=measured: the simulation runs in
# real time while the server thinks), the cell's realistic sensor noise, the
# model's privileged modalities never conditioned on (the server's rule) and
# the demo's sampling (consensus of 8 until the first contact).
#
# Usage: scripts/eval_table1.sh [--split dev|test] [--episodes N] [--seed S]
#                               [--rows a,b,...] [--out DIR]
# Rows under the deployment rules (the served models):
#       mdf_policy mdf_wa mdf_noisy mdf_noisy_episode mdf_no_wrench_test
#       mdf_no_state binary
# Rows of earlier model versions (pinned; their published numbers used
# MDF_EVAL_CLOCK=paused, MDF_EVAL_SAMPLING="--sensor_noise=none" or the
# contact switch, see RESULTS.md Table 1c):
#       expert mdf_noisy_cond mdf_no_wrench_trained binary_v1 binary_noisy
#       binary_h2 binary_h2_noisy policy_h1 policy_h2 policy_h2_ddim
#       mdf_h8 mdf_h8_noisy mdf_h8_h8 mdf_h8_noisy_h8 binary_h8 binary_h8_noisy
#       binary_h8_h8 binary_h8_noisy_h8   (a second _h8: history 8, horizon 2)
# --split dev (default; seeds 1000-1999, from 1000 or --seed) or test (seeds
# 7000-7999, from 7000: one run per row and model, decided before it starts;
# the script refuses to overwrite a test-split report).
# A model is served as NAME (newest version) or NAME:VERSION (pinned), and
# sampled with its own defaults (steps, eta: `mdfctl info`) unless a row
# says otherwise.
# Env:  MDF_BUILD_DIR (default build), MDF_EVAL_REPOSITORY (default models),
#       MDF_EVAL_PORT (default 50071),
#       MDF_EVAL_NOISE_M (translation of the noisy rows, default 0.01 m:
#       mdf_noisy draws a fresh one per frame, mdf_noisy_episode one per
#       episode, as a miscalibrated camera gives),
#       MDF_EVAL_COND_LEVEL (mdf_noisy_cond: the level at which the session
#       shows the partial cloud, SessionOptions.condition_levels; default 200),
#       MDF_EVAL_CLOCK (mdf_sim_client --clock; default measured),
#       MDF_EVAL_SERVED_CONFIG (mdf_sim_client flags of the mdf_* rows that
#       serve the newest peg_insert; default "--history=4 --horizon=6", its
#       served configuration; "--history=2 --horizon=8" for versions up to /8),
#       MDF_EVAL_SAMPLING (mdf_sim_client flags for every served row; default
#       "--num_samples=8 --contact_num_samples=1 --sampling_seed=1", the
#       demo's sampling)
# Writes DIR/<row>.json (mdf_sim_client reports: seeds, split, model sha256,
# every flag) and DIR/table1.md. Default DIR: results/table1_<split>.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${MDF_BUILD_DIR:-$root/build}"
port="${MDF_EVAL_PORT:-50071}"
noise="${MDF_EVAL_NOISE_M:-0.01}"
cond_level="${MDF_EVAL_COND_LEVEL:-200}"
read -ra sampling <<<"${MDF_EVAL_SAMPLING---num_samples=8 --contact_num_samples=1 --sampling_seed=1}"
clock="${MDF_EVAL_CLOCK:-measured}"
h8=(--history=8 --horizon=2 --execute=2)  # t_max 10: h 8 leaves H 2.
# The served peg_insert's configuration (models/README.md, scripts/demo.sh).
read -ra served <<<"${MDF_EVAL_SERVED_CONFIG:---history=4 --horizon=6}"
episodes=50
split=dev
seed=""
out=""
rows="mdf_policy,mdf_wa,mdf_noisy,mdf_noisy_episode,mdf_no_wrench_test,mdf_no_state,binary"
while (($#)); do
  case "$1" in
    --split) split="$2"; shift 2 ;;
    --episodes) episodes="$2"; shift 2 ;;
    --seed) seed="$2"; shift 2 ;;
    --rows) rows="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
case "$split" in
  dev) seed="${seed:-1000}" ;;
  test)
    if [[ -n "$seed" ]]; then
      echo "eval: the test split always starts at its first seed" >&2
      exit 2
    fi
    seed=7000 ;;
  *) echo "eval: --split must be dev or test, got '$split'" >&2; exit 2 ;;
esac
out="${out:-$root/results/table1_$split}"
mkdir -p "$out"

# shellcheck source=scripts/eval_lib.sh
source "$root/scripts/eval_lib.sh"

run() {  # run ROW MODEL[:VERSION] [mdf_sim_client flags...]
  local row="$1" model="$2"
  shift 2
  if [[ $split == test && -f "$out/$row.json" ]]; then
    echo "eval: $out/$row.json exists: the test split is run once per row" >&2
    return 0
  fi
  serve "$model"
  echo "eval: $row ($model, $split split from seed $seed, clock $clock," \
    "${sampling[*]} $*)"
  "$build/sim_client/mdf_sim_client" --server="127.0.0.1:$port" \
    --split="$split" --episodes="$episodes" --seed="$seed" \
    --report="$out/$row.json" --log_level=warn --clock="$clock" \
    "${sampling[@]}" "$@" | tail -n 4
}

IFS=',' read -ra selected <<<"$rows"
for row in "${selected[@]}"; do
  case "$row" in
    expert)
      echo "eval: expert (scripted, no server)"
      "$build/sim_client/mdf_sim_client" --policy=expert --split="$split" \
        --episodes="$episodes" --seed="$seed" --report="$out/expert.json" \
        --log_level=warn | tail -n 1 ;;
    mdf_policy) run "$row" peg_insert "${served[@]}" ;;
    mdf_wa) run "$row" peg_insert "${served[@]}" --mode=world_action ;;
    mdf_noisy) run "$row" peg_insert "${served[@]}" --pcd_translate_m="$noise" ;;
    mdf_noisy_episode) run "$row" peg_insert "${served[@]}" --pcd_episode_offset_m="$noise" ;;
    mdf_noisy_cond)
      run "$row" peg_insert --pcd_translate_m="$noise" \
        --condition_levels=pcd_partial="$cond_level" ;;
    mdf_no_wrench_test) run "$row" peg_insert "${served[@]}" --absent=wrench ;;
    mdf_no_wrench_trained) run "$row" peg_insert_no_wrench ;;
    mdf_no_state) run "$row" peg_insert "${served[@]}" --estimate_state=false ;;
    binary) run "$row" peg_insert_binary --estimate_state=false ;;
    binary_v1) run "$row" peg_insert_binary:1 --estimate_state=false ;;
    binary_noisy)
      run "$row" peg_insert_binary:1 --estimate_state=false \
        --pcd_translate_m="$noise" ;;
    binary_h2) run "$row" peg_insert_binary:2 --estimate_state=false ;;
    binary_h2_noisy)
      run "$row" peg_insert_binary:2 --estimate_state=false \
        --pcd_translate_m="$noise" ;;
    mdf_h8) run "$row" peg_insert_h8:1 ;;
    mdf_h8_noisy) run "$row" peg_insert_h8:1 --pcd_translate_m="$noise" ;;
    mdf_h8_h8) run "$row" peg_insert_h8:1 "${h8[@]}" ;;
    mdf_h8_noisy_h8)
      run "$row" peg_insert_h8:1 "${h8[@]}" --pcd_translate_m="$noise" ;;
    binary_h8) run "$row" peg_insert_binary:3 --estimate_state=false ;;
    binary_h8_noisy)
      run "$row" peg_insert_binary:3 --estimate_state=false \
        --pcd_translate_m="$noise" ;;
    binary_h8_h8) run "$row" peg_insert_binary:3 --estimate_state=false "${h8[@]}" ;;
    binary_h8_noisy_h8)
      run "$row" peg_insert_binary:3 --estimate_state=false "${h8[@]}" \
        --pcd_translate_m="$noise" ;;
    policy_h1) run "$row" peg_insert_policy:2 --history=1 ;;
    policy_h2) run "$row" peg_insert_policy:3 --history=2 --sampling_seed=1 ;;
    policy_h2_ddim)
      run "$row" peg_insert_policy:3 --history=2 --eta=0 --steps=10 ;;
    *) echo "unknown row $row" >&2; exit 2 ;;
  esac
done
stop_server
python3 "$root/scripts/results_table.py" table1 "$out" >"$out/table1.md"
cat "$out/table1.md"
