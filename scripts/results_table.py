#!/usr/bin/python3
"""Markdown tables for RESULTS.md from the JSON reports of the eval scripts.

  results_table.py table1 DIR    rows of scripts/eval_table1.sh (DIR/<row>.json)
  results_table.py history DIR   DIR/history_<h>.json of scripts/eval_history.sh
  results_table.py latency DIR   DIR/latency_<ms>.json of scripts/eval_latency.sh
  results_table.py robots DIR    DIR/robots_<N>@<i>.json of scripts/eval_robots.sh
  results_table.py test_split DIR  one row per model of scripts/eval_test_split.sh

A row pools DIR/<row>.json with its repeats or shards DIR/<row>@<any>.json
(e.g. mdf_policy@run2.json); they must have served the same model file
(sha256) with the same flags and options, else the table is refused with the
reason (eval_reports.py). Every row gives the Wilson interval over episodes
and a bootstrap interval over configurations (the episode seeds).
"""
import glob
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import eval_reports  # noqa: E402

TABLE1_ROWS = [
    ("expert", "Scripted expert (privileged state)"),
    ("mdf_policy", "MDF-Policy"),
    ("mdf_wa", "MDF-WA (world-action)"),
    ("mdf_noisy", "MDF-Policy, noisy point cloud (fresh offset per frame)"),
    ("mdf_noisy_episode", "MDF-Policy, miscalibrated camera (one offset per "
                          "episode)"),
    ("mdf_noisy_cond", "MDF-Policy, noisy point cloud shown at a noise "
                       "level (`condition_levels`)"),
    ("mdf_no_wrench_test", "MDF-Policy, wrench discarded at test time"),
    ("mdf_no_wrench_trained", "MDF-Policy, model trained without wrench"),
    ("mdf_no_state", "MDF-Policy without state estimation"),
    ("binary", "Binary-mask baseline (plain diffusion policy)"),
    ("binary_v1", "Binary-mask baseline (`peg_insert_binary/1`)"),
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


def pct(x):
    return f"{100 * x:.0f} %"


def row_paths(directory, key):
    """DIR/<key>.json and its repeats DIR/<key>@*.json, sorted."""
    first = os.path.join(directory, key + ".json")
    paths = [first] if os.path.exists(first) else []
    return paths + sorted(glob.glob(os.path.join(directory, key + "@*.json")))


def load_row(paths):
    """One row's reports pooled into one (summary over all episodes);
    exits with the reason if they may not share a row."""
    reports = [eval_reports.load(p) for p in paths]
    try:
        eval_reports.check_compatible(paths, reports)
    except eval_reports.IncompatibleReports as e:
        sys.exit(f"results_table: {e}")
    if len(reports) == 1:
        return reports[0]
    episodes = [e for r in reports for e in r["episodes"]]
    wins = [e for e in episodes if e["success"]]
    lats = sorted(x for e in episodes for x in e.get("chunk_latency_s", []))
    n = len(episodes)
    p = len(wins) / n if n else 0.0
    z = 1.96
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * (p * (1 - p) / n + z * z / (4 * n * n)) ** 0.5 / denom
    def q(v, f):
        return v[min(len(v) - 1, int(f * (len(v) - 1)))] if v else 0.0
    merged = dict(reports[0])
    merged["episodes"] = episodes
    merged["summary"] = {
        "episodes": n, "successes": len(wins), "success_rate": p,
        "ci95": [max(0.0, centre - half), min(1.0, centre + half)],
        "mean_insertion_s": (sum(e["sim_seconds"] for e in wins) / len(wins)
                             if wins else 0.0),
        "chunk_latency_p50_s": q(lats, 0.5),
        "chunk_latency_p99_s": q(lats, 0.99)}
    return merged


def row_cells(report):
    s = report["summary"]
    lo, hi = s["ci95"]
    blo, bhi = eval_reports.bootstrap_ci(report["episodes"])
    lat = (f"{1e3 * s['chunk_latency_p50_s']:.1f} / "
           f"{1e3 * s['chunk_latency_p99_s']:.1f} ms"
           if s["chunk_latency_p50_s"] > 0 else "—")
    return [f"{s['successes']}/{s['episodes']}",
            f"**{pct(s['success_rate'])}** ({pct(lo)}–{pct(hi)})",
            f"{pct(blo)}–{pct(bhi)}",
            f"{s['mean_insertion_s']:.1f} s" if s["successes"] else "—", lat]


def chunk_records(report):
    return [c for e in report["episodes"] for c in e.get("chunk_records", [])]


def late_cells(report):
    """Actions skipped per chunk and steps held per episode: what the
    charged latency cost the robot."""
    records = chunk_records(report)
    skipped = (sum(c["actions_skipped"] for c in records) / len(records)
               if records else 0.0)
    held = (sum(e.get("steps_held", 0) for e in report["episodes"]) /
            max(1, len(report["episodes"])))
    return [f"{skipped:.2f}", f"{held:.1f}"]


HEAD = ("successes | success rate (95 % CI) | bootstrap 95 % CI (seeds) | "
        "mean insertion time | chunk latency p50 / p99 |")


def table1(directory):
    print("| configuration | " + HEAD)
    print("|---|---|---|---|---|---|")
    for key, label in TABLE1_ROWS:
        paths = row_paths(directory, key)
        if not paths:
            continue
        print("| " + " | ".join([label] + row_cells(load_row(paths))) + " |")


def history(directory):
    print("| history h | horizon H | " + HEAD)
    print("|---|---|---|---|---|---|---|")
    keys = [f[:-5] for f in os.listdir(directory)
            if f.startswith("history_") and f.endswith(".json")
            and "@" not in f]
    for key in sorted(keys, key=lambda k: int(k[len("history_"):])):
        r = load_row(row_paths(directory, key))
        o = r["options"]
        print("| " + " | ".join([str(o["history"]), str(o["horizon"])] +
                                row_cells(r)) + " |")


def sampling(directory):
    """Success and latency vs DDIM steps and consensus chains
    (DIR/sampling_<steps>x<chains>.json)."""
    print("| DDIM steps | chains until contact | " + HEAD +
          " actions skipped / chunk | steps held / episode |")
    print("|---|---|---|---|---|---|---|---|---|")
    keys = [f[:-5] for f in os.listdir(directory)
            if f.startswith("sampling_") and f.endswith(".json")
            and "@" not in f]

    def order(key):  # by steps, then chains
        steps, chains = key[len("sampling_"):].split("x")
        return int(steps), int(chains)

    for key in sorted(keys, key=order):
        r = load_row(row_paths(directory, key))
        o = r["options"]
        print("| " + " | ".join([str(o["steps"]), str(o["num_samples"])] +
                                row_cells(r) + late_cells(r)) + " |")


def latency(directory):
    """Success vs injected latency (DIR/latency_<ms>.json)."""
    print("| latency charged | " +
          HEAD.replace("chunk latency", "call latency (wall)") +
          " actions skipped / chunk | steps held / episode |")
    print("|---|---|---|---|---|---|---|---|")
    keys = [f[:-5] for f in os.listdir(directory)
            if f.startswith("latency_") and f.endswith(".json")
            and "@" not in f]
    def order(key):  # injected by latency, then measured
        ms = key[len("latency_"):]
        return float(ms) if ms.replace(".", "", 1).isdigit() else float("inf")

    for key in sorted(keys, key=order):
        r = load_row(row_paths(directory, key))
        o = r["options"]
        records = chunk_records(r)
        jitter = (f" ± {o['latency_jitter_ms']:g}"
                  if o.get("latency_jitter_ms") else "")
        label = f"{o.get('latency_ms', 0):g}{jitter} ms ({o.get('clock')})"
        if o.get("clock") == "measured":
            charged = sorted(c["latency_s"] for c in records)
            label = (f"measured: p50 "
                     f"{1e3 * charged[len(charged) // 2]:.0f} ms"
                     if charged else "measured")
        print("| " + " | ".join([label] + row_cells(r) + late_cells(r)) +
              " |")


def robots(directory):
    """Robots at once (DIR/robots_<N>@<i>.json, robot i of N): one row per
    N, the N robots' reports pooled (different seeds, one served model)."""
    print("| robots at once | " + HEAD +
          " actions skipped / chunk | steps held / episode |")
    print("|---|---|---|---|---|---|---|---|")
    counts = sorted({int(f[len("robots_"):].split("@")[0])
                     for f in os.listdir(directory)
                     if f.startswith("robots_") and f.endswith(".json")})
    for n in counts:
        r = load_row(row_paths(directory, f"robots_{n}"))
        print("| " + " | ".join([str(n)] + row_cells(r) + late_cells(r)) +
              " |")


def test_split(directory):
    """One row per served model file (DIR/<model>_v<version>.json): the
    headline runs on the frozen test split, with the model's sha256."""
    print("| served model (sha256) | split, seeds | " + HEAD)
    print("|---|---|---|---|---|---|---|")
    keys = sorted(f[:-5] for f in os.listdir(directory)
                  if f.endswith(".json") and "@" not in f)
    for key in keys:
        r = load_row(row_paths(directory, key))
        m = r.get("model", {})
        seeds = [e["seed"] for e in r["episodes"]]
        label = (f"{m.get('name', key)} v{m.get('version', '?')} "
                 f"(`{m.get('sha256', '')[:12]}`)")
        where = (f"{r.get('split', '?')}, {min(seeds)}–{max(seeds)}"
                 if seeds else r.get("split", "?"))
        print("| " + " | ".join([label, where] + row_cells(r)) + " |")


if __name__ == "__main__":
    commands = {"table1": table1, "history": history, "latency": latency,
                "sampling": sampling,
                "robots": robots, "test_split": test_split}
    if len(sys.argv) != 3 or sys.argv[1] not in commands:
        sys.exit(__doc__)
    commands[sys.argv[1]](sys.argv[2])
