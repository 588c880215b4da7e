"""An external plugin, installed as a user would install it, works like a built-in one.

docs/examples/gossamer-updraft is a separate package (own pyproject.toml, entry
point ``thermal_updraft`` in the group ``gossamer``). It is pip-installed into
a temporary directory, never into the project's environment (other tests must
not see it), and used through ``PYTHONPATH``, so Gossamer finds it only
through the installed dist-info, exactly as after ``pip install``. The checks:

- discovered: ``gossamer plugins`` lists it with that PYTHONPATH and not without;
- used only when a case names it: a case without ``[plugins] extra`` leaves it
  out (summary.json ``left_out``), the example case runs with it active, and
  its force lifts the spider;
- checked like a built-in one: the project's contract test (check_term on
  every registered term) runs on it, and the package's own tests pass against
  the installed copy.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gossamer

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "docs" / "examples" / "gossamer-updraft"
CASE = EXAMPLE / "cases" / "thermal_hover.toml"
GOSSAMER = [sys.executable, "-m", "gossamer.apps.cli"]
# A few steps of the example case on a coarse thread: enough to see which terms take part.
SHORT = ["--set", "threads.nodes=6", "--set", "time.t_end=0.2", "--set", "output.vtk=false", "--quiet"]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site directory holding the installed plugin, a scratch directory to run in)."""
    tmp = tmp_path_factory.mktemp("external_plugin")
    source = tmp / "source"      # a copy: the build leaves build/ and *.egg-info behind
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns(
        "build", "*.egg-info", "__pycache__", ".pytest_cache"))
    site = tmp / "site"
    result = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index",
         "--quiet", "--target", str(site), str(source)],
        capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    entry_points = (site / "gossamer_updraft-0.1.0.dist-info" / "entry_points.txt").read_text()
    assert "[gossamer]" in entry_points and "thermal_updraft = gossamer_updraft.updraft" in entry_points
    # Only the installed copy can be imported from now on: the copy keeps its tests and case.
    shutil.rmtree(source / "gossamer_updraft")
    work = tmp / "work"          # cwd of the subprocesses: neither the source nor the site
    work.mkdir()
    return site, work, source


def environment(site=None):
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if site is not None:
        env["PYTHONPATH"] = str(site)
    env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
    env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    return env


def run(args, site, cwd, timeout=300):
    return subprocess.run(args, capture_output=True, text=True, cwd=cwd, env=environment(site),
                          timeout=timeout)


def test_the_installed_plugin_is_discovered_and_listed_with_its_keys(installed):
    site, work, _ = installed
    without = run([*GOSSAMER, "plugins"], None, work)
    assert without.returncode == 0, without.stderr
    assert "thermal_updraft" not in without.stdout, \
        "gossamer-updraft is installed in the project environment: uninstall it, this test installs it itself"
    listed = run([*GOSSAMER, "plugins"], site, work)
    assert listed.returncode == 0, listed.stderr
    assert "thermal_updraft" in listed.stdout and "(only via [plugins] extra)" in listed.stdout
    assert "from: thermal_updraft" in listed.stdout
    verbose = run([*GOSSAMER, "plugins", "--verbose"], site, work)
    assert verbose.returncode == 0, verbose.stderr
    text = verbose.stdout
    assert "from: plugin 'thermal_updraft', package gossamer-updraft 0.1.0, " \
           "class gossamer_updraft.updraft.ThermalUpdraft" in text
    assert "options [plugins.thermal_updraft]:" in text
    assert "speed  float, m/s, default 1.0: updraft speed U0 at z = 0" in text
    assert "scale_height  float, m, default 2.0:" in text
    assert "active: only when a case names it in [plugins] extra" in text


def test_the_plugin_takes_part_only_in_cases_that_name_it(installed, tmp_path):
    site, work, _ = installed
    summaries = {}
    for label, extra in (("named", []), ("not_named", ["--set", "plugins.extra=[]"])):
        out = tmp_path / label
        result = run([*GOSSAMER, "run", str(CASE), "--out", str(out), *SHORT, *extra], site, work)
        assert result.returncode == 0, result.stderr
        summaries[label] = json.loads((out / "summary.json").read_text())
    named, not_named = summaries["named"], summaries["not_named"]
    assert "thermal_updraft" in named["plugins"] and "thermal_updraft" not in named["left_out"]
    assert "thermal_updraft" not in not_named["plugins"]
    assert not_named["left_out"]["thermal_updraft"] == "not requested ([plugins] extra)"
    # It acts: the spider that sinks without it (lift 0.3 uN, weight 9.8 uN) rises with it.
    assert named["final_velocity"][2] > 0.05 > 0 > not_named["final_velocity"][2]


def updraft_push(x, threads, nodes, U0=1.5, H=2.0, mu=18.37e-6, r_t=300e-9, r_s=1e-3, l_t=0.5):
    """The z force (N) of the updraft u(z) = U0 exp(-z/H) on threads of straight edges and the body,
    written here from the plugin's documented formula: sum_k dl_k u(z_k) (eta_perp + (eta_par -
    eta_perp) t_z^2) + 6 pi mu r_s u(z_0), with Voronoi lengths dl_k (the spider's node takes the
    threads' half edges) and node tangents the normalised sum of the unit edge vectors beside it."""
    log = np.log(l_t / r_t)
    eta_par, eta_perp = 2 * np.pi * mu / (log - 0.5), 4 * np.pi * mu / (log + 0.5)

    def drag(share, z, tangent):
        tangent = tangent / np.linalg.norm(tangent, axis=-1, keepdims=True)
        return np.sum(share * U0 * np.exp(-z / H) * (eta_perp + (eta_par - eta_perp) * tangent[..., 2] ** 2))

    dl = l_t / nodes
    total, first_edges = 6 * np.pi * mu * r_s * U0 * np.exp(-x[0, 2] / H), np.zeros(3)
    for thread in range(threads):
        chain = np.concatenate([[0], 1 + thread * nodes + np.arange(nodes)])
        edges = np.diff(x[chain], axis=0)
        unit = edges / np.linalg.norm(edges, axis=1)[:, None]
        first_edges += unit[0]
        inner = unit[:-1] + unit[1:]                               # nodes 1 .. N_t - 1 of the thread
        total += drag(dl, x[chain[1:-1], 2], inner) + drag(0.5 * dl, x[chain[-1], 2], unit[-1])
    return total + drag(0.5 * dl * threads, x[0, 2], first_edges)  # the spider's node: all first edges


def test_the_plugins_push_is_its_documented_drag(installed, tmp_path):
    """summary.json's force balance of the term against its formula evaluated on the final frame."""
    site, work, _ = installed
    out = tmp_path / "frames"
    result = run([*GOSSAMER, "run", str(CASE), "--out", str(out), "--set", "threads.nodes=6",
                  "--set", "time.t_end=0.2", "--quiet"], site, work)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    positions = gossamer.load(out).positions
    expected = updraft_push(positions, threads=2, nodes=6)
    # About U0 times the drag coefficient of two straight threads and the body near the ground,
    # 1.5 m/s x 8 uN s/m = 12 uN. The last frame is the final state in float64: measured agreement
    # to the last bit; the bound 1e-9 leaves room for summation order and nothing for a wrong formula.
    assert summary["force_balance"]["thermal_updraft"] == pytest.approx(expected, rel=1e-9)


def test_the_plugin_passes_the_contract_test_of_the_built_in_terms(installed):
    site, _, _ = installed
    # tests/test_contract.py runs check_term on every registered term (two scenes each) and checks
    # names and docs; with the plugin on the path its parametrisation includes thermal_updraft.
    result = run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                  "tests/test_contract.py", "-k", "thermal_updraft or vectorised"], site, ROOT)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "3 passed" in result.stdout, result.stdout


def test_the_packages_own_tests_pass_against_the_installed_copy(installed):
    site, work, source = installed
    # The tests of the copied source tree, whose package directory the fixture removed: what they
    # import is the installed copy, found on PYTHONPATH.
    result = run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs",
                  str(source / "tests")], site, work)
    assert result.returncode == 0, result.stdout + result.stderr
    assert " passed" in result.stdout and "skipped" not in result.stdout, result.stdout   # entry point checked
