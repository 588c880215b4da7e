"""The benchmark runner: one scene per process, its table row, the scaling fit and plot."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np

from benchmarks.__main__ import COLUMNS, fastest_of, fitted_exponent, numpy_all_pairs, plot_scaling, write_csv
from reference.coulomb import far_forces

ROOT = Path(__file__).resolve().parents[1]


def test_runner_writes_one_row_per_scene(tmp_path):
    table = tmp_path / "bench.csv"
    done = subprocess.run([sys.executable, "-m", "benchmarks", "n2u", "--t-end", "0.002", "--csv", str(table)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (row,) = list(csv.DictReader(open(table)))
    assert row["scene"] == "n2u" and row["status"] == "finished"
    assert float(row["t_end"]) == 0.002
    newton, wall, steps = int(row["newton_its"]), float(row["wall_s"]), int(row["steps"])
    assert newton >= steps >= 1
    # Both rounded in the table: ms_per_newton to 0.005 ms, and wall_s to 0.5 ms, which moves 1e3 wall/newton
    # by up to 0.5/newton ms.
    assert abs(float(row["ms_per_newton"]) - 1e3 * wall / newton) <= 0.005 + 0.5 / newton + 1e-9
    assert float(row["numpy_ms"]) > 0.0 and float(row["peak_mb"]) > 0.0
    assert row["wide_vectors"] == "False"  # the session's GOSSAMER_VECTOR_WIDTH=256 (conftest)


def test_a_wall_budget_ends_the_scene_and_keeps_what_was_done():
    from benchmarks.__main__ import run_scene

    row = run_scene("n2u", 1.0, [], budget=1e-9)       # spent after the first step
    assert row["status"] == "budget"
    assert row["steps"] == 1 and 0.0 < row["t_end"] < 1.0


def test_scaling_fit_recovers_a_power_law_and_plots(tmp_path):
    nodes = np.array([100, 200, 400, 800])
    assert abs(fitted_exponent(nodes, 3e-3 * nodes ** 1.5) - 1.5) < 1e-12
    rows = [{"scene": f"n{n // 100}{kind}", "status": "finished", "t_end": 1.0, "ms_per_step": 0.1 * n, "wall_per_sim_s": 1e-3 * n}
            for n in nodes for kind in "tu"]
    plot_scaling(rows, tmp_path / "scaling.png")
    assert (tmp_path / "scaling.png").stat().st_size > 10_000


def test_numpy_yardstick_times_the_all_pairs_sum_of_the_compiled_kernel():
    n = 400
    x = np.random.default_rng(0).standard_normal((n, 3))
    charge = np.full(n, 1e-11)
    ms, forces = numpy_all_pairs(x, charge, repeats=1)
    thread, along = np.arange(n), np.zeros(n, dtype=np.int64)   # one node per thread, none adjacent
    adjacent = np.eye(n + 1, dtype=np.bool_)
    expected, *_ = far_forces(x, charge, thread, along, 0, -1, adjacent, 0, 8.9875517923e9)
    np.testing.assert_allclose(forces, expected, rtol=0, atol=1e-12 * np.abs(expected).max())
    assert 0.0 < ms < 1e4


def test_kernel_timer_prints_one_row_per_size(capsys):
    from benchmarks.kernels import main

    assert main(["40", "60"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[1:]]
    assert [int(r[0]) for r in rows] == [40, 60]
    assert all(float(value) > 0 for r in rows for value in r[1:])


def test_kernel_timer_times_each_thread_count_and_appends_its_rows(tmp_path, capsys):
    import numba

    from benchmarks.kernels import main

    before = numba.get_num_threads()
    table = tmp_path / "threads.csv"
    assert main(["50", "--threads", "1", "2", "--csv", str(table)]) == 0
    assert main(["30", "--csv", str(table)]) == 0
    rows = list(csv.DictReader(open(table)))
    assert [(int(r["n"]), int(r["threads"])) for r in rows] == [(50, 1), (50, 2), (30, 1)]
    assert all(float(r[f"{name}_ms"]) > 0 for r in rows for name in ("forces", "action", "single", "chain"))
    assert numba.get_num_threads() == before      # the process's own thread count is left as it was


def test_repeats_keep_the_fastest_run_and_report_the_slowest():
    runs = [{"scene": "S8u", "wall_s": w, "steps": 39} for w in (2.3, 1.5, 1.8)]
    best = fastest_of(runs + [{"scene": "S8u", "status": "timeout after 10 s"}])
    assert best["wall_s"] == 1.5 and best["wall_s_max"] == 2.3 and best["repeats"] == 3
    only_failed = [{"scene": "S8u", "status": "error: boom"}]
    assert fastest_of(only_failed) == only_failed[0]


def test_csv_written_before_a_new_column_is_rewritten_with_the_new_header(tmp_path):
    path = tmp_path / "results.csv"
    old_fields = [c for c in COLUMNS if c not in ("repeats", "wall_s_max")]
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=old_fields)
        writer.writeheader()
        writer.writerow({"scene": "S1", "wall_s": 0.2})
    write_csv(path, [{"scene": "S8u", "wall_s": 1.5, "repeats": 3, "wall_s_max": 2.3}])
    write_csv(path, [{"scene": "S8t", "wall_s": 0.5, "repeats": 1, "wall_s_max": 0.5}])
    rows = list(csv.DictReader(open(path)))
    assert [r["scene"] for r in rows] == ["S1", "S8u", "S8t"]
    assert rows[0]["wall_s"] == "0.2" and rows[0]["repeats"] == ""
    assert rows[1]["wall_s_max"] == "2.3"


def test_the_stability_check_timer_runs_both_ways_and_finds_the_same_modes(tmp_path):
    """benchmarks/stability_check.py on two tip-charged threads of 10 nodes with slender-body drag: one row per
    way, and the moving modes both found agree to 3e-6 sigma: ARPACK's tolerance 1e-8 on 1/(s - lambda) moves
    lambda by up to 1e-8 |s - lambda|, 1.3e-6 sigma at 130 sigma from the probe s, in each way (measured:
    1.6e-7)."""
    from benchmarks.stability_check import main
    from gossamer_plugins.slender_body.term import SlenderBodyDrag

    with_system = SlenderBodyDrag.action_system
    table = tmp_path / "stability.csv"
    assert main(["--threads", "2", "--nodes", "10", "--csv", str(table)]) == 0
    assert SlenderBodyDrag.action_system is with_system
    rows = list(csv.DictReader(open(table)))
    assert [r["inverse"] for r in rows] == ["augmented", "nested"]
    assert all(float(r["wall_s"]) > 0 for r in rows)
    assert float(rows[0]["difference_over_sigma"]) < 3e-6
