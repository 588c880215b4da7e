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

import pytest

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
    # It acts: near the ground its push is U0 times the drag coefficient of two straight 0.5 m
    # threads and the body, 1.5 m/s x 8 uN s/m = 12 uN; and the spider that sinks without it
    # (lift 0.3 uN, weight 9.8 uN) rises with it.
    assert 5e-6 < named["force_balance"]["thermal_updraft"] < 2e-5
    assert named["final_velocity"][2] > 0.05 > 0 > not_named["final_velocity"][2]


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
