"""The compiled kernels use the machine's cores, and the thread count changes no result.

The parallel kernels (the all-pairs forces and Jacobian action, the tree's
near and far actions) split their work so that each output is summed by one
thread in a fixed order: 1 and 2 threads must agree bit for bit, and a run
gives the same history whatever GOSSAMER_THREADS says.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import numpy as np
import pytest

from gossamer import GossamerError
from gossamer.core import threads
from gossamer_plugins.coulomb.direct import all_pairs_action, all_pairs_forces, high_low
from gossamer_plugins.coulomb.tree import TreeLinearisation

pytestmark = pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two cores")


def cloud(n, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n, 3)) * 0.05
    return x, np.abs(rng.standard_normal(n)) * 1e-11, rng.standard_normal((n, 3))


def with_threads(count, function):
    before = numba.get_num_threads()
    numba.set_num_threads(count)
    try:
        return function()
    finally:
        numba.set_num_threads(before)


@pytest.mark.parametrize("n", [700, 3000])  # 11 and 16 tiles: fewer and as many tiles as blocks
def test_the_all_pairs_passes_give_the_same_bits_on_one_and_two_threads(n):
    x, q, d = cloud(n)
    X, D, zero = np.ascontiguousarray(x.T), np.ascontiguousarray(d.T), np.zeros(n)
    high, low, span = high_low(x, np.float32)

    def passes():
        forces, close = all_pairs_forces(*X, q, 9e9, 1e-4)
        action = all_pairs_action(*X, zero, zero, zero, q, 9e9, *D, 1.0)
        single = all_pairs_action(*high, *low, (q / q.max()).astype(np.float32), 1.0,
                                  *np.ascontiguousarray(d.T, dtype=np.float32), np.float32(1.0))
        return forces, close, action, single

    one, two = with_threads(1, passes), with_threads(2, passes)
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)
    # And the forces are the pairs' forces (a plain numpy sum: 1e-14 of the largest).
    r = x[:, None, :] - x[None, :, :]
    dist = np.linalg.norm(r, axis=2)
    np.fill_diagonal(dist, np.inf)
    reference = ((9e9 * q[:, None] * q[None, :] / dist ** 3)[:, :, None] * r).sum(axis=1)
    assert np.abs(one[0] - reference).max() <= 1e-13 * np.abs(reference).max()
    assert one[1] == np.count_nonzero(dist < 1e-2)


def test_the_tree_action_gives_the_same_bits_on_one_and_two_threads():
    x, q, d = cloud(5000, seed=3)
    one = with_threads(1, lambda: TreeLinearisation(x, q, 9e9, 0.6, 16).action(d))
    two = with_threads(2, lambda: TreeLinearisation(x, q, 9e9, 0.6, 16).action(d))
    np.testing.assert_array_equal(one, two)


def test_the_thread_count_is_asked_by_name_and_a_bad_value_refused():
    assert threads.threads_asked({}) is None and threads.threads_asked({"GOSSAMER_THREADS": "auto"}) is None
    assert threads.threads_asked({"GOSSAMER_THREADS": "3"}) == 3
    for bad in ("0", "two", "-1"):
        with pytest.raises(GossamerError, match="GOSSAMER_THREADS is .* positive integer"):
            threads.threads_asked({"GOSSAMER_THREADS": bad})


CASE = """[threads]
count = 3
nodes = 40
length = 0.05
[charge]
total = 3e-9
distribution = "uniform"
[air]
[field]
model = "morley"
[time]
t_end = 0.05
[output]
vtk = false
"""


def test_a_run_gives_the_same_history_on_one_and_two_threads(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(CASE)   # 120 charged nodes: Newton-Krylov with the all-pairs passes
    histories = {}
    for count in ("1", "2"):
        out = tmp_path / f"threads{count}"
        env = {**os.environ, "GOSSAMER_THREADS": count}
        done = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "--out", str(out)],
                              capture_output=True, text=True, timeout=300, env=env)
        assert done.returncode == 0, done.stderr
        assert f"compiled kernels' threads: {count} (GOSSAMER_THREADS={count})" in done.stderr
        histories[count] = (out / "history.csv").read_text()
    assert histories["1"] == histories["2"]


def test_blas_keeps_one_thread_unless_the_environment_says_otherwise():
    """``import gossamer`` before numpy holds BLAS to one thread (its pool only spins beside the kernels'
    threads: S8t with slender-body drag spent 6.7 s of system time in 10 s of wall time without it); a value
    the environment gives stays."""
    probe = ("import os, gossamer, numpy; print(os.environ['OPENBLAS_NUM_THREADS'], "
             "os.environ['OMP_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    held = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True)
    assert held.stdout.split() == ["1", "1"]
    given = subprocess.run([sys.executable, "-c", probe], env={**env, "OPENBLAS_NUM_THREADS": "3"},
                           capture_output=True, text=True, check=True)
    assert given.stdout.split() == ["3", "1"]
