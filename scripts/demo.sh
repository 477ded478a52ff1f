#!/usr/bin/env bash
# The main job: installs dependencies and builds if needed, starts mdf_server
# on the bundled model, runs simulated KUKA iiwa peg-insertion episodes against
# it over gRPC (StreamControl), prints success and chunk latency, and stops the
# server with SIGTERM (graceful drain).
#
# Usage: scripts/demo.sh [--episodes N] [--seed S] [extra mdf_sim_client flags]
#        scripts/demo.sh --serve   only steps 1-2: the same server, kept running
#                                  until Ctrl-C / SIGTERM (for other clients,
#                                  e.g. client/python/examples/)
# The robot asks for consensus sampling (8 samples per chunk) until its wrist
# force senses the first contact, then for one sample per chunk
# (RESULTS.md, "Sampling"); extra flags override that: --num_samples=0
# --contact_num_samples=-1 for one sample throughout (needed with
# --absent=wrench: the switch senses contact with the wrist F/T sensor).
# Latency is charged to the robot (--clock=measured: the simulation runs in
# real time while the server computes a chunk); --clock=paused waits instead.
# It says what it is doing at each step; on a fresh machine the first step
# (apt and the build) takes about 18 minutes and prints its progress.
# Env:   MDF_BUILD_DIR (default build), MDF_DEMO_PORT (default 50061),
#        MDF_DEMO_MODEL (default peg_insert; any model under models/)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_dir="${MDF_BUILD_DIR:-$root/build}"
port="${MDF_DEMO_PORT:-50061}"
metrics_port=$((port + 1000))
episodes=3
seed=1000
extra=()
serve_only=0
while (($#)); do
  case "$1" in
    --serve) serve_only=1; shift ;;
    --episodes) episodes="$2"; shift 2 ;;
    --seed) seed="$2"; shift 2 ;;
    *) extra+=("$1"); shift ;;
  esac
done

echo "demo: [1/4] dependencies and build (fresh machine: ~18 min; later runs: seconds)"
"$root/scripts/build.sh"
echo "demo: build ready in $build_dir"

repo="$root/models"
model_name="${MDF_DEMO_MODEL:-peg_insert}"
if ! compgen -G "$repo/$model_name/*/model.safetensors" >/dev/null; then
  # No trained weights in the repository (a checkout without models/).
  # Serve an UNTRAINED model of the reference size so the whole pipeline runs;
  # its actions are random, so expect 0% success.
  repo="$build_dir/demo_models"
  mkdir -p "$repo/untrained_reference/1"
  [[ -f "$repo/untrained_reference/1/model.safetensors" ]] ||
    "$build_dir/model/mdf_model_tool" make-random --config reference --seed 1 \
      --out "$repo/untrained_reference/1/model.safetensors" >/dev/null
  model_name=untrained_reference
  echo "demo: WARNING: no trained model in models/ yet; serving an untrained" \
       "random-weight model (success will be ~0%)"
fi

log="$build_dir/demo_server.log"
echo "demo: [2/4] starting mdf_server on $model_name (log: $log)"
"$build_dir/server/mdf_server" --model_repository="$repo" \
  --model_name="$model_name" \
  --grpc_address="127.0.0.1:$port" --metrics_address="127.0.0.1:$metrics_port" \
  >"$log" 2>&1 &
server_pid=$!
trap 'kill "$server_pid" 2>/dev/null || true' EXIT

mdfctl="$build_dir/client/mdfctl"
for i in $(seq 1 120); do
  if "$mdfctl" health --target="127.0.0.1:$port" --timeout_ms=500 >/dev/null 2>&1; then break; fi
  if ! kill -0 "$server_pid" 2>/dev/null; then cat "$log"; echo "demo: server died"; exit 1; fi
  if [[ $i == 120 ]]; then cat "$log"; echo "demo: server not SERVING after 60 s"; exit 1; fi
  sleep 0.5
done
echo "demo: server SERVING on 127.0.0.1:$port (metrics on :$metrics_port)"
"$mdfctl" info --target="127.0.0.1:$port" | head -1
if ((serve_only)); then
  echo "demo: serving until Ctrl-C or SIGTERM (then a graceful drain)"
  trap 'kill -TERM "$server_pid" 2>/dev/null || true' INT TERM
  wait "$server_pid" || true
  wait "$server_pid" 2>/dev/null || true
  trap - EXIT
  echo "demo: server stopped"
  exit 0
fi

echo "demo: [3/4] $episodes episodes from seed $seed (15 s of simulated time" \
  "each at most, run in real time)"
# The served configuration of the bundled peg_insert (models/README.md):
# history 4 and horizon 6 (its policy windows had every history up to 4),
# consensus of 8 samples until the first contact.
"$build_dir/sim_client/mdf_sim_client" --server="127.0.0.1:$port" \
  --episodes="$episodes" --seed="$seed" --clock=measured \
  --history=4 --horizon=6 --num_samples=8 --contact_num_samples=1 \
  --report="$build_dir/demo_report.json" "${extra[@]}"
echo "demo: report in $build_dir/demo_report.json"

echo "demo: [4/4] stopping the server (SIGTERM: graceful drain)"
kill -TERM "$server_pid"
wait "$server_pid"
trap - EXIT
echo "demo: server stopped cleanly"
