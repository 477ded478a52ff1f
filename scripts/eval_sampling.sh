#!/usr/bin/env bash
# Sampling study on the development split: closed-loop success and chunk
# latency of one served model against the number of DDIM steps and of
# consensus chains (the samples drawn per chunk before the first contact;
# one per chunk after it, the demo's contact switch). Every row runs the same
# episode seeds with the same DDIM seed, under the clock given by --clock:
# injected 0 ms (default) makes success independent of the machine's load
# (the paused clock's actions) while each row still records the wall latency
# of its calls; --clock=measured charges that latency to the robot.
#
# Usage: scripts/eval_sampling.sh [--episodes N] [--seed S]
#                                 [--steps 5,10,20,50] [--chains 1,2,4,8]
#                                 [--grid] [--clock injected|measured]
#                                 [--model NAME[:VERSION]] [--out DIR]
#                                 [extra mdf_sim_client flags]
# Without --grid the rows are the two lines through the served setting
# (50 steps, 8 chains): every --steps value at 8 chains and every --chains
# value at 50 steps; --grid runs every pair.
# Defaults: 50 episodes from seed 1000 (--split=dev), model peg_insert.
# Env:  MDF_BUILD_DIR (default build), MDF_EVAL_REPOSITORY (default models),
#       MDF_EVAL_PORT (default 50085), MDF_EVAL_SERVER_FLAGS
# Writes DIR/sampling_<steps>x<chains>.json and DIR/sampling.md.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${MDF_BUILD_DIR:-$root/build}"
port="${MDF_EVAL_PORT:-50085}"
episodes=50
seed=1000
steps_list="5,10,20,50"
chains_list="1,2,4,8"
grid=0
clock=injected
model=peg_insert
out="$root/results/sampling"
extra=()
while (($#)); do
  case "$1" in
    --episodes) episodes="$2"; shift 2 ;;
    --seed) seed="$2"; shift 2 ;;
    --steps) steps_list="$2"; shift 2 ;;
    --chains) chains_list="$2"; shift 2 ;;
    --grid) grid=1; shift ;;
    --clock) clock="$2"; shift 2 ;;
    --model) model="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    *) extra+=("$1"); shift ;;
  esac
done
mkdir -p "$out"
IFS=',' read -ra steps_values <<<"$steps_list"
IFS=',' read -ra chains_values <<<"$chains_list"
pairs=()
for s in "${steps_values[@]}"; do
  for c in "${chains_values[@]}"; do
    if ((grid)) || [[ $s == 50 || $c == 8 ]]; then pairs+=("${s}x${c}"); fi
  done
done

# shellcheck source=scripts/eval_lib.sh
source "$root/scripts/eval_lib.sh"
serve "$model"
"$build/client/mdfctl" info --target="127.0.0.1:$port" | head -2
for pair in "${pairs[@]}"; do
  s="${pair%x*}" c="${pair#*x}"
  echo "eval: $s DDIM steps, $c chains until contact, $episodes episodes"
  "$build/sim_client/mdf_sim_client" --server="127.0.0.1:$port" \
    --split=dev --episodes="$episodes" --seed="$seed" --clock="$clock" \
    --steps="$s" --num_samples="$c" --contact_num_samples=1 \
    --sampling_seed=1 --log_level=warn --report="$out/sampling_$pair.json" \
    "${extra[@]}" | tail -n 2
done
stop_server
python3 "$root/scripts/results_table.py" sampling "$out" >"$out/sampling.md"
cat "$out/sampling.md"
echo "eval: wrote $out/sampling.md"
