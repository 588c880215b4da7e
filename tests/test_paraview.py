"""ParaView itself opens a run: pvbatch (headless, under xvfb-run) runs docs/paraview_tubes.py.

pvbatch runs ParaView's own Python (Debian 12: ParaView 5.11, system Python
3.11), not this virtual environment; the script reports what ParaView read as
JSON and saves a screenshot of the threads as tubes.
"""

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from gossamer.io.vtk import read_collection, read_frame
from tiny import tiny_case

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "paraview_tubes.py"
PVBATCH, XVFB_RUN = shutil.which("pvbatch"), shutil.which("xvfb-run")
pytestmark = pytest.mark.skipif(
    PVBATCH is None or XVFB_RUN is None,
    reason="ParaView's pvbatch or xvfb-run is not installed (Debian: paraview python3-paraview xvfb xauth; "
           "`make test` installs them)")

TINY = tiny_case(nodes=8, every=0.005)
SIZE = (400, 600)
# pvbatch now and then cannot reach the Xvfb that xvfb-run started ("bad X server connection.
# DISPLAY=:100", SIGABRT in vtkXOpenGLRenderWindow::CreateAWindow before the script runs): 2 of 8 runs
# back to back on 2026-12-18, and three tries in a row twice within a test suite, each on the display
# number the last server had just left. Each try takes a display number of its own (xvfb-run -a
# searches upward from -n; 16 of 16 such runs back to back passed), and a refused run is started
# again after a pause that grows.
WINDOW_REFUSED = "CreateAWindow"
TRIES = 5
FIRST_DISPLAY = 200


def pvbatch(arguments: list[str]) -> subprocess.CompletedProcess:
    """pvbatch under xvfb-run with ParaView's own Python; a run whose window Xvfb refused is repeated."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    for attempt in range(TRIES):
        if attempt:
            time.sleep(attempt)
        display = FIRST_DISPLAY + TRIES * (os.getpid() % 1000) + attempt
        result = subprocess.run([XVFB_RUN, "-a", "-n", str(display), PVBATCH, *arguments], capture_output=True,
                                text=True, timeout=300, env=env)
        if result.returncode == 0 or WINDOW_REFUSED not in result.stderr:
            break
    return result


def test_paraview_reads_the_series_and_draws_tubes(tmp_path):
    case = tmp_path / "tiny.toml"
    case.write_text(TINY)
    run = tmp_path / "run"
    made = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "--out", str(run), "--quiet"],
                          capture_output=True, text=True, timeout=300)
    assert made.returncode == 0, made.stderr

    shot, info_file = tmp_path / "paraview.png", tmp_path / "paraview.json"
    result = pvbatch([str(SCRIPT), str(run), "--screenshot", str(shot), "--info", str(info_file),
                      "--size", *map(str, SIZE), "--color-by", "tension"])
    if "No module named 'paraview'" in result.stderr:
        pytest.fail("pvbatch cannot import paraview.simple: install Debian's python3-paraview "
                    "(the paraview package only recommends it)")
    assert result.returncode == 0, result.stderr[:1500] + " ... " + result.stderr[-1500:]

    info = json.loads(info_file.read_text())
    frames = read_collection(run / "threads.pvd")
    assert info["times"] == [t for t, _ in frames]  # the .pvd timesteps, exactly as written
    mesh = read_frame(frames[-1][1])
    assert info["time_shown"] == frames[-1][0]
    assert info["points"] == len(mesh.points) == 17
    assert info["cells"] == 3  # the spider's vertex and two poly-lines
    assert info["point_arrays"] == sorted(mesh.point_data)
    assert {"velocity", "charge", "curvature", "tension", "force_coulomb"} <= set(info["point_arrays"])
    assert info["cell_arrays"] == ["thread"] and "TimeValue" in info["field_arrays"]
    # Tubes around both threads: 9 points each on 16 sides at least.
    assert info["tube_points"] >= 2 * 9 * 16
    # The threads lie in the y-z plane, so the tubes are as thick along x as their radius says
    # (a 16-sided tube spans between 2r cos(11.25 deg) = 0.98 x 2r and 2r).
    x0, x1 = info["tube_bounds"][:2]
    assert 0.97 * 2 * info["tube_radius"] <= x1 - x0 <= 1.01 * 2 * info["tube_radius"]
    tension = mesh.point_data["tension"]
    lo, hi = info["color_range"]  # ParaView's range of the tubes' tension: the threads' range
    assert lo == pytest.approx(tension.min(), rel=1e-6) and hi == pytest.approx(tension.max(), rel=1e-6)

    image = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert image.shape[1::-1] == SIZE
    # Not blank: besides labels, tubes in colour-map colours (channel spread > 20; text is grey).
    assert np.mean(np.abs(image - 255).max(axis=2) > 10) > 0.01
    assert np.mean(image.max(axis=2) - image.min(axis=2) > 20) > 0.002
