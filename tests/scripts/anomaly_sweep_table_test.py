#!/usr/bin/python3
"""Tests of scripts/anomaly_sweep_table.py: the paired sweeping-vs-global
difference, the crossing cells and the refusal to mix models or repeat a
kind; standard-library unittest, run by ctest or directly."""
import os
import random
import subprocess
import sys
import json
import tempfile
import unittest

SCRIPTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..",
                       "scripts")
sys.path.insert(0, SCRIPTS)
import anomaly_sweep_table as t  # noqa: E402


def window(kind, mag, sweeping_t, global_t, frames=(3,), modality="wrench"):
    return {"kind": kind, "magnitude": mag, "frames": list(frames),
            "sweeping": {"t": sweeping_t, "modality": modality},
            "global": {"t": global_t, "modality": modality},
            "reconstruction": {"t": 0, "modality": "proprio"}}


def point(mag, rate):
    r = {"hits": 1, "n": 2, "rate": rate, "ci95": [0.1, 0.9]}
    m = {"time": r, "time_mod": r, "auroc": 0.7,
         "false_alarm_at_95_detection": 0.4}
    return {"magnitude": mag, "methods": {k: m for k in t.METHODS}}


def report(kinds, sha="a" * 64):
    out = {"model": {"name": "peg_insert", "version": 8, "sha256": sha},
           "options": {"windows_per_point": 2, "nominal_windows": 4,
                       "calibration_windows": 2},
           "kinds": {}, "windows": []}
    for k in kinds:
        out["kinds"][k] = {
            "modality": "wrench", "unit": "sigma", "operating_point": 2,
            "points": [point(1, 0.0), point(2, 1.0)],
            "time_mod_50": {"sweeping": {"magnitude": 1.4, "below_range": False,
                                         "never": False},
                            "global": {"magnitude": None, "below_range": True,
                                       "never": False},
                            "reconstruction": {"magnitude": None,
                                               "below_range": False,
                                               "never": True}}}
        out["windows"] += [window(k, 2, 3, 5), window(k, 2, 3, 3)]
    return out


class PairedDifferenceTest(unittest.TestCase):
    def test_all_wins_give_an_interval_above_zero(self):
        wins = [window("w", 1, 3, 5)] * 10
        d, (lo, hi) = t.paired_difference(wins, "wrench", "sweeping", "global",
                                          200, random.Random(0))
        self.assertEqual(d, 1.0)
        self.assertEqual((lo, hi), (1.0, 1.0))

    def test_ties_give_zero_and_a_wrong_modality_is_a_miss(self):
        wins = [window("w", 1, 3, 3)] * 4
        self.assertEqual(t.paired_difference(wins, "wrench", "sweeping",
                                             "global", 50,
                                             random.Random(0))[0], 0.0)
        self.assertFalse(t.hit(window("w", 1, 3, 3, modality="proprio"),
                               "sweeping", "wrench"))


class TablesTest(unittest.TestCase):
    def test_crossing_cells_say_below_range_and_never(self):
        rows = t.crossings(t.load_kinds([report(["wrench_step"])]))
        self.assertIn("| wrench_step | sigma | 1.4 | ≤ 1 | > 2 (never) |", rows)

    def test_table2_reads_the_operating_point(self):
        rows = t.table2(t.load_kinds([report(["wrench_step"])]))
        self.assertEqual(len(rows), 2 + len(t.METHODS))
        self.assertTrue(rows[2].startswith("| wrench_step | 2 sigma | sweeping"))
        self.assertIn("100 %", rows[2])

    def test_a_kind_in_two_reports_is_refused(self):
        with self.assertRaises(SystemExit):
            t.load_kinds([report(["a"]), report(["a"])])

    def test_reports_of_two_models_are_refused(self):
        with tempfile.TemporaryDirectory() as d:
            paths = []
            for i, sha in enumerate(["a" * 64, "b" * 64]):
                p = os.path.join(d, f"{i}.json")
                with open(p, "w") as f:
                    json.dump(report([f"k{i}"], sha), f)
                paths.append(p)
            r = subprocess.run([sys.executable,
                                os.path.join(SCRIPTS, "anomaly_sweep_table.py"),
                                *paths], capture_output=True, text=True)
            self.assertNotEqual(r.returncode, 0)
            self.assertIn("different models", r.stderr)


if __name__ == "__main__":
    unittest.main()
