#!/usr/bin/env bash
# Data-parallel scaling of `mdf_train mdf` on this machine: for each rank
# count N, N local ranks (127.0.0.1, GLOO_SOCKET_IFNAME=lo) train the same
# recipe, and one table row reports steps/s, the all-reduce time and payload
# per step (rank 0's summary line) and the time until the validation loss
# first reaches a target (every run's worst final loss unless given).
#
# Usage: scripts/bench_data_parallel.sh [--ranks "1 2 4"] [--steps 400]
#          [--batch 64] [--scaling strong|weak] [--target_loss X]
#          [--out DIR] [--ae FILE] [-- extra mdf_train flags]
#   strong: --batch is the step's batch, split over the ranks (the same
#           recipe for every N); weak: --batch per rank.
# The model is mdf_train's default size (d_model 128, 4 layers).
# Env: MDF_BUILD_DIR (default: build), MDF_BENCH_THREADS (torch threads per
#      rank, default 1: on cores other work shares, torch's OpenMP threads
#      wait for each other at every barrier, and a process with 2 threads
#      ran 20x slower than with 1 here).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bin="${MDF_BUILD_DIR:-$root/build}/model/train/mdf_train"
threads="${MDF_BENCH_THREADS:-1}"
ranks="1 2 4" steps=400 batch=64 scaling=strong target="" out=/tmp/mdf_dp_bench
ae=""
extra=()
while (($# > 0)); do
  case "$1" in
    --ranks) ranks="$2"; shift 2 ;;
    --steps) steps="$2"; shift 2 ;;
    --batch) batch="$2"; shift 2 ;;
    --scaling) scaling="$2"; shift 2 ;;
    --target_loss) target="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --ae) ae="$2"; shift 2 ;;
    --) shift; extra=("$@"); break ;;
    *) echo "bench_data_parallel: unknown argument $1" >&2; exit 2 ;;
  esac
done
[[ -x "$bin" ]] || { echo "bench_data_parallel: build $bin first" >&2; exit 1; }
mkdir -p "$out"
data="$out/synth.h5"
if [[ ! -f "$data" ]]; then
  echo "bench_data_parallel: synthetic data $data"
  "$bin" synth --episodes 60 --episode_length 40 --points 256 --seed 1 \
    --out "$data" --log_level warn
fi
if [[ -z "$ae" ]]; then
  ae="$out/ae.safetensors"
  if [[ ! -f "$ae" ]]; then
    echo "bench_data_parallel: stage-1 autoencoder $ae (one process)"
    "$bin" ae --data "$data" --out "$ae" --steps 300 --batch_size 16 \
      --latent_dim 32 --threads "$threads" --seed 1 --progress=false \
      --checkpoint_every 0 --log_level warn
  fi
fi

for n in $ranks; do
  per_rank=$batch
  if [[ "$scaling" == strong ]]; then per_rank=$((batch / n)); fi
  port=$((20000 + RANDOM % 20000))
  echo "bench_data_parallel: $n rank(s) x batch $per_rank, $threads thread(s)" \
    "each; load average $(cut -d' ' -f1-3 /proc/loadavg)"
  pids=()
  for ((r = 0; r < n; r++)); do
    env WORLD_SIZE="$n" RANK="$r" MASTER_ADDR=127.0.0.1 MASTER_PORT="$port" \
      GLOO_SOCKET_IFNAME=lo \
      "$bin" mdf --data "$data" --ae "$ae" --out "$out/model_$n.safetensors" \
      --steps "$steps" --batch_size "$per_rank" --warmup_steps 50 \
      --threads "$threads" --seed 1 \
      --eval_every 25 --checkpoint_every 0 --nominal_windows 0 \
      --progress=false --log_level debug "${extra[@]}" \
      >"$out/ranks_$n.rank$r.log" 2>&1 &
    pids+=($!)
  done
  for p in "${pids[@]}"; do wait "$p"; done
done

/usr/bin/python3 - "$out" "$scaling" "$batch" "$target" $ranks <<'PY'
import re, sys
out, scaling, batch, target, ranks = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5:]
runs = {}
for n in ranks:
    log = open(f"{out}/ranks_{n}.rank0.log").read()
    evals = [(int(s), float(v), float(t)) for s, v, t in
             re.findall(r"step (\d+) train \S+ valid (\S+) at (\S+) s", log)]
    m = re.search(r"mdf: ([\d.]+) steps/s over", log)
    ar = re.search(r"all-reduce ([\d.]+) ms/step \((\d+) % of a step\), ([\d.]+) MB/step", log)
    runs[n] = dict(evals=evals, sps=float(m.group(1)),
                   ar_ms=float(ar.group(1)) if ar else 0.0,
                   ar_pct=int(ar.group(2)) if ar else 0,
                   mb=float(ar.group(3)) if ar else 0.0)
goal = float(target) if target else max(r["evals"][-1][1] for r in runs.values())
print(f"\nscaling: {scaling}, batch {batch} ({'per step' if scaling == 'strong' else 'per rank'}); "
      f"target validation loss {goal:.4f}")
print("| ranks | batch per rank | steps/s | windows/s | all-reduce ms/step (share) | payload MB/step "
      "| valid loss at the end | time to target |")
print("|---|---|---|---|---|---|---|---|")
for n, r in runs.items():
    per_rank = batch // int(n) if scaling == "strong" else batch
    hit = next(((s, t) for s, v, t in r["evals"] if v <= goal), None)
    when = f"{hit[1]:.0f} s (step {hit[0]})" if hit else "not reached"
    ar = f"{r['ar_ms']:.1f} ({r['ar_pct']} %)" if int(n) > 1 else "-"
    mb = f"{r['mb']:.3f}" if int(n) > 1 else "-"
    print(f"| {n} | {per_rank} | {r['sps']:.2f} | {r['sps'] * per_rank * int(n):.0f} | {ar} | {mb} "
          f"| {r['evals'][-1][1]:.4f} | {when} |")
print("\nvalidation loss by step:")
steps = sorted({s for r in runs.values() for s, _, _ in r["evals"]})
print("| step | " + " | ".join(f"{n} rank(s)" for n in runs) + " |")
print("|---|" + "---|" * len(runs))
for s in steps:
    row = [next((f"{v:.4f}" for t, v, _ in r["evals"] if t == s), "-") for r in runs.values()]
    print(f"| {s} | " + " | ".join(row) + " |")
PY
