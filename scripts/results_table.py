#!/usr/bin/python3
"""Markdown tables for RESULTS.md from the JSON reports of the eval scripts.

  results_table.py table1 DIR    rows of scripts/eval_table1.sh (DIR/<row>.json)
  results_table.py history DIR   DIR/history_<h>.json of scripts/eval_history.sh
"""
import json
import os
import sys

TABLE1_ROWS = [
    ("expert", "Scripted expert (privileged state)"),
    ("mdf_policy", "MDF-Policy"),
    ("mdf_wa", "MDF-WA (world-action)"),
    ("mdf_noisy", "MDF-Policy, noisy point cloud"),
    ("mdf_noisy_cond", "MDF-Policy, noisy point cloud shown at a noise "
                       "level (`condition_levels`)"),
    ("mdf_no_wrench_test", "MDF-Policy, wrench discarded at test time"),
    ("mdf_no_wrench_trained", "MDF-Policy, model trained without wrench"),
    ("mdf_no_state", "MDF-Policy without state estimation"),
    ("binary", "Binary-mask baseline (plain diffusion policy)"),
    ("binary_noisy", "Binary-mask baseline, noisy point cloud"),
    ("binary_h2", "Binary-mask baseline, h <= 2, past actions discarded, "
                  "no `pcd_full` (`peg_insert_binary/2`)"),
    ("binary_h2_noisy", "the same baseline, noisy point cloud"),
    ("mdf_h8", "MDF-Policy (`peg_insert_h8/1`, policy windows h <= 8)"),
    ("mdf_h8_noisy", "the same, noisy point cloud"),
    ("mdf_h8_h8", "the same at history 8 (horizon 2)"),
    ("mdf_h8_noisy_h8", "the same at history 8, noisy point cloud"),
    ("binary_h8", "Binary-mask baseline, h <= 8 (`peg_insert_binary/3`)"),
    ("binary_h8_noisy", "the same baseline, noisy point cloud"),
    ("binary_h8_h8", "the same baseline at history 8 (horizon 2)"),
    ("binary_h8_noisy_h8", "the same baseline at history 8, noisy point "
                           "cloud"),
    ("policy_h1", "Policy windows only, h = 1, past actions discarded "
                  "(`peg_insert_policy/2`, not an MDF)"),
    ("policy_h2", "Policy windows only, h <= 2, past actions discarded, "
                  "eta 1, 50 steps (`peg_insert_policy/3`, not an MDF)"),
    ("policy_h2_ddim", "the same model with deterministic DDIM "
                       "(eta 0, 10 steps)"),
]


def load(path):
    with open(path) as f:
        return json.load(f)


def pct(x):
    return f"{100 * x:.0f} %"


def row_cells(report):
    s = report["summary"]
    lo, hi = s["ci95"]
    lat = (f"{1e3 * s['chunk_latency_p50_s']:.1f} / "
           f"{1e3 * s['chunk_latency_p99_s']:.1f} ms"
           if s["chunk_latency_p50_s"] > 0 else "—")
    return [f"{s['successes']}/{s['episodes']}",
            f"**{pct(s['success_rate'])}** ({pct(lo)}–{pct(hi)})",
            f"{s['mean_insertion_s']:.1f} s" if s["successes"] else "—", lat]


def table1(directory):
    print("| configuration | successes | success rate (95 % CI) | "
          "mean insertion time | chunk latency p50 / p99 |")
    print("|---|---|---|---|---|")
    for key, label in TABLE1_ROWS:
        path = os.path.join(directory, key + ".json")
        if not os.path.exists(path):
            continue
        print("| " + " | ".join([label] + row_cells(load(path))) + " |")


def history(directory):
    print("| history h | horizon H | successes | success rate (95 % CI) | "
          "mean insertion time | chunk latency p50 / p99 |")
    print("|---|---|---|---|---|---|")
    files = [f for f in os.listdir(directory)
             if f.startswith("history_") and f.endswith(".json")]
    for f in sorted(files, key=lambda n: int(n[len("history_"):-5])):
        r = load(os.path.join(directory, f))
        o = r["options"]
        print("| " + " | ".join([str(o["history"]), str(o["horizon"])] +
                                row_cells(r)) + " |")


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("table1", "history"):
        sys.exit(__doc__)
    {"table1": table1, "history": history}[sys.argv[1]](sys.argv[2])
