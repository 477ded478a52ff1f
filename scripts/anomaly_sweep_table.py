#!/usr/bin/python3
"""Markdown tables of the anomaly sweep (mdf_offline_eval sweep reports, one
per shard of kinds) and of the state-estimation baselines: RESULTS.md
Table 2 (the operating point), the per-kind sweep tables, the 50 % Time-Mod
crossings, and where sweeping beats global by more than the paired 95 %
bootstrap interval of their difference (the same windows score both, so the
difference is resampled over windows).

Usage: anomaly_sweep_table.py sweep_a.json [sweep_b.json ...]
           [--state state_baselines.json] [--bootstrap N]
"""
import argparse
import json
import random
import sys

METHODS = ["sweeping", "global", "reconstruction"]


def pct(x):
    return "—" if x is None else f"{100 * x:.0f} %"


def rate_ci(r):
    lo, hi = r["ci95"]
    return f"{100 * r['rate']:.0f} % ({100 * lo:.0f}–{100 * hi:.0f})"


def num(x, fmt="{:.3f}"):
    return "—" if x is None else fmt.format(x)


def load_kinds(reports):
    """Kind name -> (summary, windows, report); a kind in two reports is an
    error (the shards split the kinds)."""
    kinds = {}
    for rep in reports:
        for name, summary in rep["kinds"].items():
            if name in kinds:
                raise SystemExit(f"kind {name} is in two reports")
            wins = [w for w in rep["windows"] if w["kind"] == name]
            kinds[name] = (summary, wins, rep)
    return kinds


def hit(window, method, modality):
    r = window[method]
    return r["t"] in window["frames"] and r["modality"] == modality


def paired_difference(windows, modality, a, b, resamples, rng):
    """Time-Mod(a) - Time-Mod(b) and its 95 % percentile bootstrap interval
    over windows."""
    d = [hit(w, a, modality) - hit(w, b, modality) for w in windows]
    if not d:
        return 0.0, (0.0, 0.0)
    n = len(d)
    means = sorted(sum(rng.choice(d) for _ in range(n)) / n
                   for _ in range(resamples))
    return sum(d) / n, (means[int(0.025 * resamples)],
                        means[int(0.975 * resamples) - 1])


def table2(kinds):
    out = ["| kind | magnitude | method | Time (95 % CI) | Time-Mod (95 % CI) "
           "| AUROC | false alarms at 95 % detection |",
           "|---|---|---|---|---|---|---|"]
    for name, (summary, _, _) in kinds.items():
        op = summary["operating_point"]
        point = next(p for p in summary["points"] if p["magnitude"] == op)
        for m in METHODS:
            if m not in point["methods"]:
                continue
            r = point["methods"][m]
            out.append(f"| {name} | {op:g} {summary['unit']} | {m} | "
                       f"{rate_ci(r['time'])} | {rate_ci(r['time_mod'])} | "
                       f"{num(r['auroc'])} | "
                       f"{pct(r['false_alarm_at_95_detection'])} |")
    return out


def sweep_tables(kinds, resamples, seed):
    rng = random.Random(seed)
    out = []
    for name, (summary, wins, _) in kinds.items():
        methods = [m for m in METHODS if m in summary["points"][0]["methods"]]
        out += ["", f"**{name}** ({summary['modality']}, magnitude in "
                f"{summary['unit']}; Time-Mod (95 % CI) / AUROC; last column: "
                "sweeping − global Time-Mod with its paired bootstrap 95 % "
                "interval)", "",
                "| magnitude | " + " | ".join(methods) +
                " | sweeping − global |",
                "|---|" + "---|" * (len(methods) + 1)]
        for p in summary["points"]:
            cells = []
            for m in methods:
                r = p["methods"][m]
                cells.append(f"{rate_ci(r['time_mod'])} / {num(r['auroc'], '{:.2f}')}")
            mag_wins = [w for w in wins if w["magnitude"] == p["magnitude"]]
            d, (lo, hi) = paired_difference(mag_wins, summary["modality"],
                                            "sweeping", "global", resamples,
                                            rng)
            flag = " **beats**" if lo > 0 else (" **loses**" if hi < 0 else "")
            cells.append(f"{100 * d:+.0f} ({100 * lo:+.0f} to {100 * hi:+.0f})"
                         f"{flag}")
            out.append(f"| {p['magnitude']:g} | " + " | ".join(cells) + " |")
    return out


def crossings(kinds):
    out = ["| kind | unit | " + " | ".join(METHODS) + " |",
           "|---|---|" + "---|" * len(METHODS)]
    for name, (summary, _, _) in kinds.items():
        cells = []
        for m in METHODS:
            c = summary["time_mod_50"].get(m)
            if c is None:
                cells.append("—")
            elif c["below_range"]:
                mags = [p["magnitude"] for p in summary["points"]]
                cells.append(f"≤ {min(mags):g}")
            elif c["never"]:
                mags = [p["magnitude"] for p in summary["points"]]
                cells.append(f"> {max(mags):g} (never)")
            else:
                cells.append(f"{c['magnitude']:.2g}")
        out.append(f"| {name} | {summary['unit']} | " + " | ".join(cells) + " |")
    return out


def state_table(state):
    out = ["| cloud | Chamfer mean ± std | median | F-score at "
           f"{1e3 * state['options']['fscore_tau_m']:.0f} mm | estimate closer "
           "(windows) |", "|---|---|---|---|---|"]
    order = ["estimate", "autoencoder", "nearest_neighbour", "mean_cloud",
             "partial"]
    for name in order:
        if name not in state["methods"]:
            continue
        m = state["methods"][name]
        c = m["chamfer_m"]
        closer = "—" if name == "estimate" else pct(m["estimate_better_fraction"])
        out.append(f"| {name} | {1e3 * c['mean']:.1f} ± {1e3 * c['std']:.1f} mm "
                   f"| {1e3 * c['median']:.1f} mm | {m['fscore']['mean']:.3f} "
                   f"| {closer} |")
    return out


def main(argv):
    ap = argparse.ArgumentParser()
    ap.add_argument("reports", nargs="+")
    ap.add_argument("--state")
    ap.add_argument("--bootstrap", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args(argv)
    reports = [json.load(open(p)) for p in a.reports]
    shas = {r["model"]["sha256"] for r in reports}
    if len(shas) != 1:
        raise SystemExit(f"reports of different models: {sorted(shas)}")
    kinds = load_kinds(reports)
    opt = reports[0]["options"]
    lines = [f"model {reports[0]['model']['name']}/"
             f"{reports[0]['model']['version']} sha256 {shas.pop()[:12]}; "
             f"{opt['windows_per_point']} windows per point, "
             f"{opt['nominal_windows']} nominal, "
             f"{opt['calibration_windows']} calibration", "",
             "### Table 2 (operating point)", ""]
    lines += table2(kinds)
    lines += ["", "### 50 % Time-Mod crossing (magnitude)", ""]
    lines += crossings(kinds)
    lines += ["", "### Sweeps"]
    lines += sweep_tables(kinds, a.bootstrap, a.seed)
    if a.state:
        lines += ["", "### State estimation", ""]
        lines += state_table(json.load(open(a.state)))
    print("\n".join(lines))


if __name__ == "__main__":
    main(sys.argv[1:])
