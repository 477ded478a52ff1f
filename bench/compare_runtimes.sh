#!/usr/bin/env bash
# Batch-1 forward of one network in every runtime we compare the engine with,
# side by side: the engine at fp32 / bf16 / int8 weights (--weight_precision),
# libtorch (model/train/torch_forward.h) and ONNX Runtime at fp32 and with its
# dynamic int8 quantization, on the same weights and the same input window,
# one thread each, in interleaved rounds (each round runs every runtime once,
# in a rotated order), against the CPU's fp32 FMA peak measured in the same
# rounds. A benchmark, not a test; BENCHMARKS.md "Runtimes side by side" has
# a recorded run.
#
# Usage: bench/compare_runtimes.sh [--model FILE] [--rounds N] [--seconds S]
#                                  [--out DIR]
#   --model    model file (default models/peg_insert/8/model.safetensors)
#   --rounds   interleaved rounds (default 5)
#   --seconds  seconds per runtime per round (default 1)
#   --out      work folder (default $MDF_BUILD_DIR/compare_runtimes)
# Env: MDF_BUILD_DIR (default build; needs bench/mdf_runtime_compare built),
#      MDF_PYTHON (default /usr/bin/python3, Debian's, with python3-torch and
#      python3-onnx: installed with apt-get when missing and run as root),
#      MDF_ORT_VERSION (onnxruntime-node version, default 1.31.1; installed
#      from npm into bench/.runtimes/, which git ignores).
# Run it at `nice` on a shared machine; the output says which runtime is how
# many times the engine's fp32 time in the same rounds.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build_dir="${MDF_BUILD_DIR:-$root/build}"
python="${MDF_PYTHON:-/usr/bin/python3}"
ort_version="${MDF_ORT_VERSION:-1.31.1}"
model="$root/models/peg_insert/8/model.safetensors"
rounds=5
seconds=1
out="$build_dir/compare_runtimes"
while (($# > 0)); do
  case "$1" in
    --model) model="$2"; shift 2 ;;
    --rounds) rounds="$2"; shift 2 ;;
    --seconds) seconds="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    *) sed -n '2,24p' "${BASH_SOURCE[0]}" >&2; exit 2 ;;
  esac
done

bin="$build_dir/bench/mdf_runtime_compare"
if [[ ! -x "$bin" ]]; then
  echo "compare_runtimes: $bin missing; build it first:" >&2
  echo "  cmake --build $build_dir --target mdf_runtime_compare" >&2
  exit 2
fi
if ! "$python" -c 'import torch, onnx' 2>/dev/null; then
  if [[ "$(id -u)" == 0 ]] && command -v apt-get >/dev/null; then
    echo "compare_runtimes: installing python3-torch python3-onnx (apt-get)"
    apt-get install -y python3-torch python3-onnx >/dev/null
  else
    echo "compare_runtimes: $python lacks torch or onnx;" \
      "apt-get install python3-torch python3-onnx" >&2
    exit 2
  fi
fi
ort_dir="$root/bench/.runtimes/onnxruntime-node-$ort_version"
if [[ ! -d "$ort_dir/node_modules/onnxruntime-node" ]]; then
  echo "compare_runtimes: installing onnxruntime-node@$ort_version into $ort_dir"
  mkdir -p "$ort_dir"
  # The CPU binaries ship in the package; skip its optional CUDA download.
  ONNXRUNTIME_NODE_INSTALL=skip npm install --no-audit --no-fund --silent \
    --prefix "$ort_dir" "onnxruntime-node@$ort_version"
fi

rm -rf "$out"
mkdir -p "$out/rounds" "$out/ort_optimized"
echo "compare_runtimes: model $model, $rounds rounds × $seconds s per runtime"
"$bin" prepare --model="$model" --dir="$out"
"$python" "$root/bench/runtimes/export_onnx.py" --model "$model" --dir "$out"

cxx=(fma-peak engine-fp32 engine-bf16 engine-int8 libtorch)
ort=("ort-fp32=$out/mdf_fp32.onnx" "ort-int8=$out/mdf_int8.onnx"
  "ort-binding=$out/identity.onnx")
rotate() {  # rotate N word...: the words, starting at the N-th (mod count).
  local n=$1
  shift
  local a=("$@") i
  for ((i = 0; i < ${#a[@]}; ++i)); do
    printf '%s\n' "${a[$(((i + n) % ${#a[@]}))]}"
  done
}
run_cxx() {
  mapfile -t order < <(rotate "$1" "${cxx[@]}")
  "$bin" time --model="$model" --dir="$out" --seconds="$seconds" \
    --runtimes="$(IFS=,; echo "${order[*]}")" >"$out/rounds/$1.cxx.jsonl"
}
run_ort() {
  mapfile -t order < <(rotate "$1" "${ort[@]}")
  # Round 0 also writes ONNX Runtime's optimized graphs (what it fused).
  local dump=""
  (($1 == 0)) && dump="$out/ort_optimized"
  MDF_ORT_OPTIMIZED_DIR="$dump" node "$root/bench/runtimes/ort_bench.js" \
    "$ort_dir/node_modules" "$out" "$seconds" "${order[@]}" \
    >"$out/rounds/$1.ort.jsonl"
}
for ((r = 0; r < rounds; ++r)); do
  echo "compare_runtimes: round $((r + 1))/$rounds"
  if ((r % 2 == 0)); then run_cxx "$r"; run_ort "$r"; else run_ort "$r"; run_cxx "$r"; fi
done
"$python" "$root/bench/runtimes/summarize.py" "$out"
