#!/usr/bin/python3
"""Tests of the evaluation tables' Python side (scripts/eval_reports.py,
results_table.py, merge_eval_reports.py), standard-library unittest; run by
ctest (tests/CMakeLists.txt) or directly."""
import json
import os
import subprocess
import sys
import tempfile
import unittest

SCRIPTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..",
                       "scripts")
sys.path.insert(0, SCRIPTS)
import eval_reports  # noqa: E402


def report(seeds, successes, sha="a" * 64, **flags):
    """A minimal mdf_sim_client report."""
    all_flags = {"clock": "measured", "latency_ms": "0", "seed": str(seeds[0]),
                 "episodes": str(len(seeds)), "report": "r.json",
                 "split": "dev"}
    all_flags.update(flags)
    episodes = [{"seed": s, "success": ok, "sim_seconds": 4.0,
                 "chunk_latency_s": [0.01], "steps_held": 1,
                 "chunk_records": [{"actions_skipped": 2}]}
                for s, ok in zip(seeds, successes)]
    n, k = len(seeds), sum(successes)
    return {"options": {"history": 2, "clock": all_flags["clock"],
                        "latency_ms": float(all_flags["latency_ms"])},
            "summary": {"episodes": n, "successes": k, "success_rate": k / n,
                        "ci95": [0.0, 1.0], "mean_insertion_s": 4.0,
                        "chunk_latency_p50_s": 0.01,
                        "chunk_latency_p99_s": 0.01},
            "episodes": episodes, "flags": all_flags,
            "model": {"name": "peg_insert", "version": 1, "sha256": sha},
            "split": "dev"}


def run(script, *args):
    return subprocess.run([sys.executable, os.path.join(SCRIPTS, script)] +
                          list(args), capture_output=True, text=True)


class CompatibilityTest(unittest.TestCase):
    def test_shards_of_one_configuration_pool(self):
        a, b = report([1000, 1001], [True, False]), report([1002], [True])
        eval_reports.check_compatible(["a", "b"], [a, b])  # seed, episodes

    def test_different_model_is_refused(self):
        a, b = report([1000], [True]), report([1001], [True], sha="b" * 64)
        with self.assertRaisesRegex(eval_reports.IncompatibleReports,
                                    "sha256"):
            eval_reports.check_compatible(["a", "b"], [a, b])

    def test_different_weight_precision_is_refused(self):
        a, b = report([1000], [True]), report([1001], [True])
        b["model"]["weight_precision"] = "bf16"
        with self.assertRaisesRegex(eval_reports.IncompatibleReports,
                                    "bf16"):
            eval_reports.check_compatible(["a", "b"], [a, b])
        a["model"]["weight_precision"] = "fp32"
        del b["model"]["weight_precision"]  # recorded before: fp32
        eval_reports.check_compatible(["a", "b"], [a, b])

    def test_different_flags_are_refused_by_name(self):
        a = report([1000], [True])
        b = report([1001], [True], clock="paused")
        with self.assertRaisesRegex(eval_reports.IncompatibleReports,
                                    "--clock=paused vs --clock=measured"):
            eval_reports.check_compatible(["a", "b"], [a, b])


class BootstrapTest(unittest.TestCase):
    def test_all_successes(self):
        eps = [{"seed": s, "success": True} for s in range(10)]
        self.assertEqual(eval_reports.bootstrap_ci(eps), (1.0, 1.0))

    def test_deterministic_and_inside_unit_interval(self):
        eps = [{"seed": s, "success": s % 3 != 0} for s in range(30)]
        lo, hi = eval_reports.bootstrap_ci(eps)
        self.assertEqual((lo, hi), eval_reports.bootstrap_ci(eps))
        self.assertTrue(0.0 <= lo < 20 / 30 < hi <= 1.0)

    def test_a_seed_run_twice_counts_once(self):
        # Seed 1 succeeds in 10 runs, seed 2 fails once: two configurations.
        eps = [{"seed": 1, "success": True}] * 10 + [{"seed": 2,
                                                      "success": False}]
        lo, hi = eval_reports.bootstrap_ci(eps)
        self.assertEqual((lo, hi), (0.0, 1.0))


class ScriptsTest(unittest.TestCase):
    def setUp(self):
        self.dir = tempfile.TemporaryDirectory()

    def tearDown(self):
        self.dir.cleanup()

    def write(self, name, r):
        path = os.path.join(self.dir.name, name)
        with open(path, "w") as f:
            json.dump(r, f)
        return path

    def test_table_pools_repeats_into_one_row(self):
        self.write("mdf_policy.json", report([1000, 1001], [True, True]))
        self.write("mdf_policy@2.json", report([1002, 1003], [True, False]))
        out = run("results_table.py", "table1", self.dir.name)
        self.assertEqual(out.returncode, 0, out.stderr)
        self.assertIn("| MDF-Policy | 3/4 |", out.stdout)

    def test_table_refuses_a_row_of_two_models(self):
        self.write("mdf_policy.json", report([1000], [True]))
        self.write("mdf_policy@2.json", report([1001], [True], sha="c" * 64))
        out = run("results_table.py", "table1", self.dir.name)
        self.assertNotEqual(out.returncode, 0)
        self.assertIn("sha256", out.stderr)

    def test_table_refuses_a_row_of_two_flag_sets(self):
        self.write("latency_200.json", report([1000], [True]))
        self.write("latency_200@2.json",
                   report([1001], [True], latency_ms="100"))
        out = run("results_table.py", "latency", self.dir.name)
        self.assertNotEqual(out.returncode, 0)
        self.assertIn("--latency_ms=100 vs --latency_ms=0", out.stderr)

    def test_latency_table(self):
        self.write("latency_0.json",
                   report([1000, 1001], [True, True], clock="injected"))
        self.write("latency_200.json", report(
            [1000, 1001], [True, False], clock="injected", latency_ms="200"))
        out = run("results_table.py", "latency", self.dir.name)
        self.assertEqual(out.returncode, 0, out.stderr)
        lines = out.stdout.splitlines()
        self.assertTrue(lines[2].startswith("| 0 ms (injected) | 2/2 |"))
        self.assertTrue(lines[3].startswith("| 200 ms (injected) | 1/2 |"))
        self.assertIn("| 2.00 | 1.0 |", lines[3])

    def test_sampling_table_orders_rows_by_steps_then_chains(self):
        for steps, chains, wins in ((50, 8, [True, True]),
                                    (5, 8, [False, False]),
                                    (50, 1, [True, False])):
            r = report([1000, 1001], wins, clock="injected",
                       steps=str(steps), num_samples=str(chains))
            r["options"].update(steps=steps, num_samples=chains)
            self.write(f"sampling_{steps}x{chains}.json", r)
        out = run("results_table.py", "sampling", self.dir.name)
        self.assertEqual(out.returncode, 0, out.stderr)
        rows = out.stdout.splitlines()[2:]
        self.assertEqual(len(rows), 3)
        self.assertTrue(rows[0].startswith("| 5 | 8 | 0/2 |"), rows[0])
        self.assertTrue(rows[1].startswith("| 50 | 1 | 1/2 |"), rows[1])
        self.assertTrue(rows[2].startswith("| 50 | 8 | 2/2 |"), rows[2])
        self.assertIn("| 2.00 | 1.0 |", rows[2])

    def test_robots_table_pools_each_rows_robots(self):
        self.write("robots_1@0.json", report([1000, 1001], [True, True]))
        self.write("robots_2@0.json", report([1000], [True]))
        self.write("robots_2@1.json", report([1001], [False]))
        out = run("results_table.py", "robots", self.dir.name)
        self.assertEqual(out.returncode, 0, out.stderr)
        lines = out.stdout.splitlines()
        self.assertTrue(lines[2].startswith("| 1 | 2/2 |"), lines[2])
        self.assertTrue(lines[3].startswith("| 2 | 1/2 |"), lines[3])

    def test_robots_table_refuses_robots_of_different_models(self):
        self.write("robots_2@0.json", report([1000], [True]))
        self.write("robots_2@1.json", report([1001], [True], sha="c" * 64))
        out = run("results_table.py", "robots", self.dir.name)
        self.assertNotEqual(out.returncode, 0)
        self.assertIn("sha256", out.stderr)

    def test_merge_refuses_different_models_and_merges_shards(self):
        a = self.write("a.json", report([1000, 1001], [True, False]))
        b = self.write("b.json", report([1002], [True]))
        c = self.write("c.json", report([1003], [True], sha="d" * 64))
        bad = run("merge_eval_reports.py", a, c)
        self.assertNotEqual(bad.returncode, 0)
        self.assertIn("sha256", bad.stderr)
        good = run("merge_eval_reports.py", a, b)
        self.assertEqual(good.returncode, 0, good.stderr)
        merged = json.loads(good.stdout)
        self.assertEqual(merged["summary"]["successes"], 2)
        self.assertEqual(merged["model"]["sha256"], "a" * 64)
        self.assertEqual(merged["split"], "dev")
        self.assertNotIn("seed", merged["flags"])
        self.assertEqual(len(merged["summary"]["bootstrap_ci95"]), 2)


if __name__ == "__main__":
    unittest.main()
