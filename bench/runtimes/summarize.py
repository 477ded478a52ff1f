#!/usr/bin/env python3
"""Table of a compare_runtimes.sh run: <out>/rounds/<r>.{cxx,ort}.jsonl.

Each runtime's time is the median over rounds of its per-round median call
time; its ratio to the engine's fp32 is taken within each round (the two ran
seconds apart) and then the median over rounds. GFLOP/s counts
Model::ForwardFlops of the window (linear layers and attention products,
multiply-add = 2), the same work for every runtime; "of peak" divides by the
best fp32 FMA peak (bench/fma_peak.h) measured in the rounds.
"""

import json
import statistics
import sys
from collections import Counter, defaultdict
from pathlib import Path

ORDER = ["engine-fp32", "engine-bf16", "engine-int8", "libtorch", "ort-fp32",
         "ort-int8", "ort-binding"]


def main():
    out = Path(sys.argv[1])
    meta = json.loads((out / "input.json").read_text())
    flops = meta["forward_flops"]
    rows = defaultdict(list)  # runtime -> per-round rows
    per_round = defaultdict(dict)  # round -> runtime -> median_ms
    peak = []
    for f in sorted((out / "rounds").glob("*.jsonl")):
        r = int(f.name.split(".")[0])
        for line in f.read_text().splitlines():
            row = json.loads(line)
            if row["runtime"] == "fma-peak":
                peak.append(row)
            elif "median_ms" in row:
                rows[row["runtime"]].append(row)
                per_round[r][row["runtime"]] = row["median_ms"]
    best_peak = max((p["fp32_gflops"] for p in peak), default=0.0)
    print()
    print(f"window T={meta['T']} (D={meta['D']}, M={meta['M']}), "
          f"{flops / 1e6:.1f} MFLOP per forward, batch 1, one thread; "
          f"{len(per_round)} interleaved rounds")
    if peak:
        print(f"fp32 FMA peak, best of rounds: {best_peak:.1f} GFLOP/s "
              f"(AVX2 {max(p['avx2_gflops'] for p in peak):.1f}, AVX-512 "
              f"{max(p['avx512_gflops'] for p in peak):.1f})")
    print()
    print("| runtime | kernels | median ms | rounds' range | × engine fp32 time "
          "| GFLOP/s | of fp32 FMA peak | rel. error vs engine fp32 |")
    print("|---|---|---|---|---|---|---|---|")
    ratio = {}
    med = {}
    for name in ORDER + sorted(set(rows) - set(ORDER)):
        if name not in rows:
            continue
        ms = [x["median_ms"] for x in rows[name]]
        med[name] = statistics.median(ms)
        ratios = [d[name] / d["engine-fp32"] for d in per_round.values()
                  if name in d and "engine-fp32" in d]
        ratio[name] = statistics.median(ratios) if ratios else float("nan")
        last = rows[name][-1]
        if name == "ort-binding":
            print(f"| {name} (empty graph) | {last.get('kernels', '')} | "
                  f"{med[name]:.4f} | {min(ms):.4f}–{max(ms):.4f} | "
                  f"{ratio[name]:.3f} | | | |")
            continue
        gflops = flops / (med[name] * 1e-3) * 1e-9
        of_peak = f"{gflops / best_peak:.0%}" if best_peak else ""
        err = (f"{statistics.median(x['rel_err'] for x in rows[name]):.1e}"
               if name != "engine-fp32" else "—")
        print(f"| {name} | {last.get('kernels', '')} | {med[name]:.4f} | "
              f"{min(ms):.4f}–{max(ms):.4f} | {ratio[name]:.3f} | "
              f"{gflops:.0f} | {of_peak} | {err} |")
    print()
    if "ort-fp32" in ratio:
        r = ratio["ort-fp32"]
        verdict = "met" if r >= 2.0 else "missed"
        print(f"target 'engine batch-1 forward >= 2x faster than ONNX Runtime "
              f"fp32': {verdict} — ONNX Runtime fp32 takes {r:.2f}x the "
              f"engine fp32's time ({r / 2.0:.0%} of the target)")
        if "ort-binding" in med:
            net = [(d["ort-fp32"] - d["ort-binding"]) / d["engine-fp32"]
                   for d in per_round.values()
                   if {"ort-fp32", "ort-binding", "engine-fp32"} <= d.keys()]
            if net:
                print(f"  without the Node binding's per-call cost "
                      f"({med['ort-binding'] * 1e3:.0f} us): "
                      f"{statistics.median(net):.2f}x")
        for name in ("engine-bf16", "engine-int8"):
            if name in ratio:
                print(f"  ONNX Runtime fp32 vs {name}: "
                      f"{ratio['ort-fp32'] / ratio[name]:.2f}x")
    if "ort-int8" in ratio and "engine-int8" in ratio:
        print(f"ONNX Runtime int8 vs engine int8: "
              f"{ratio['ort-int8'] / ratio['engine-int8']:.2f}x the time")
    opt = out / "ort_optimized"
    for name in ("ort-fp32", "ort-int8"):
        f = opt / f"{name}.onnx"
        if f.exists():
            try:
                import onnx
                ops = Counter(n.op_type for n in onnx.load(str(f)).graph.node)
                print(f"{name} after ONNX Runtime's graph optimizations: "
                      + ", ".join(f"{k} {v}" for k, v in ops.most_common()))
            except Exception as e:  # The summary stands without it.
                print(f"{name}: optimized graph unreadable ({e})")


if __name__ == "__main__":
    main()
