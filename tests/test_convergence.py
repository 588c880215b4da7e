"""Error against run time (gossamer.apps.convergence): orders, references, CSV, plot, refusals.

The case is one short, stiff thread (5 nodes, Y = 2e12 Pa) in a uniform field: its
spider relaxes in tau = m/c = 0.1 s, and every force stays along z, so the
closed form of docs/validation.md gives its terminal velocity and, the thread
being rigid to 1e-6 of its length, the rigid-thread trajectory z(t).
"""

import math
import subprocess
import sys

import numpy as np
import pytest

from gossamer import case_from_dict
from gossamer.apps.convergence import (COLUMNS, STUDIES, Settings, Study, closed_form, material_points, observed_order,
                                  read_csv, rigid_trajectory, run_variant)
from gossamer.core.errors import CaseError

TINY = {"spider": {"mass": 8.5e-8},
        "threads": {"count": 1, "nodes": 5, "length": 0.05, "youngs_modulus": 2e12},
        "charge": {"total": 1.5e-10}, "air": {}, "field": {"model": "uniform", "E0": 1e4},
        "time": {"t_end": 0.3, "dt_max": 0.02}}

SETTINGS = dict(fixed_dt=[0.02, 0.01, 0.005], reference_dt=0.00125, dt_max=[0.1, 0.02], nodes=[3, 5],
                reference_nodes=10, nodes_dt=0.02, ftol=[1e-4, 1e-8])


@pytest.fixture(scope="module")
def study():
    s = Study(case_from_dict(TINY, "tiny"), STUDIES, Settings(**SETTINGS), echo=False, name="tiny")
    s.execute()
    return s


def rows_of(study, name, setting):
    return [r for r in study.rows if r["study"] == name and r["setting"] == setting]


def test_closed_form_is_the_validation_formula():
    # docs/validation.md: E0 = 1e4 V/m, Q_t = 1.5 nC, l_t = 0.5 m, N_t = 100: v_t = 1.154432 m/s.
    raw = {"threads": {"count": 1}, "charge": {"total": 1.5e-9}, "air": {},
           "field": {"model": "uniform", "E0": 1e4}}
    form = closed_form(case_from_dict(raw).data)
    assert form["v_t"] == pytest.approx(1.154432, abs=5e-7)
    assert form["tau"] == pytest.approx(0.22, abs=0.005)
    # Free fall of two uncharged threads: m g = (6 pi mu r_s + n_t eta_par l_t) v.
    fall = closed_form(case_from_dict({"threads": {"count": 2}, "air": {}}).data)
    mu, r_t, l_t = 18.37e-6, 300e-9, 0.5
    eta = 2 * math.pi * mu / (math.log(l_t / r_t) - 0.5)
    mass = 1e-6 + 2 * 1200 * math.pi * r_t ** 2 * l_t
    assert fall["v_t"] == pytest.approx(-mass * 9.81 / (6 * math.pi * mu * 1e-3 + 2 * eta * l_t), rel=1e-12)


@pytest.mark.parametrize("change", [{"threads": {"count": 2}}, {"field": {"model": "morley"}},
                                    {"air": {"velocity": [0.1, 0, 0]}}, {"threads": {"direction": [1, 0, 1]}}])
def test_no_closed_form_where_forces_leave_the_vertical(change):
    raw = {**TINY, **{k: {**TINY.get(k, {}), **v} for k, v in change.items()}}
    if raw["field"]["model"] == "morley":
        raw["field"] = {"model": "morley"}
    assert closed_form(case_from_dict(raw).data) is None


@pytest.mark.slow
def test_backward_euler_is_first_order_in_dt(study):
    orders = study.orders()
    # Against the refined run (dt / 4 below the finest): z(t) and the shape fall as dt^1.
    assert 0.85 < orders["dt: fixed dt"]["z_error"]["order"] < 1.2, orders
    fixed = rows_of(study, "dt", "fixed dt")
    z = [r["z_error"] for r in fixed]
    assert all(a / b == pytest.approx(2.0, rel=0.2) for a, b in zip(z, z[1:])), z
    # The same order against the closed form of the rigid thread (independent of the reference run).
    form = study.form
    errors = []
    for dt in SETTINGS["fixed_dt"]:
        run = study.run(study.fixed(dt))
        z_exact, _ = rigid_trajectory(form, run.track[:, 0], run.track[0, 1])
        errors.append(np.max(np.abs(run.track[:, 1] - z_exact)))
    assert 0.9 < observed_order(SETTINGS["fixed_dt"], errors) < 1.1, errors
    # v_z(t_end) against the closed-form steady state: what is left of the transient, exp(-3) v_t
    # exactly, plus backward Euler's slower decay (1 + dt/tau)^(-t/dt), i.e. first order in dt too.
    ref = rows_of(study, "dt", "reference")[0]
    assert ref["vt_error"] == pytest.approx(math.exp(-0.3 / form["tau"]) * form["v_t"], rel=0.05)
    for r in fixed:
        discrete = form["v_t"] * (1 + r["value"] / form["tau"]) ** (-round(0.3 / r["value"]))
        assert r["vt_error"] == pytest.approx(discrete, rel=0.02)


@pytest.mark.slow
def test_every_study_has_its_rows_and_the_run_indicators(study):
    for name, setting in [("dt", "fixed dt"), ("dt", "dt_max (paper)"), ("controller", "newton"),
                          ("controller", "paper"), ("tangent", "lagged"), ("tangent", "exact"),
                          ("tolerance", "ftol (stol = 1e-4 ftol)"), ("nodes", "N_t")]:
        rows = rows_of(study, name, setting)
        assert rows, (name, setting)
        for r in rows:
            assert r["status"] == "finished", r["message"]
            assert r["wall_time"] > 0 and r["cpu_time"] > 0 and r["steps"] > 0
            assert r["z_error"] is not None and math.isfinite(r["z_error"])
            assert r["last_residual"] is not None and r["force_imbalance"] is not None
    # A setting two studies share runs once (the paper controller = the exact tangent = dt_max rows).
    paper = {r["value"]: r["wall_time"] for r in rows_of(study, "controller", "paper")}
    exact = {r["value"]: r["wall_time"] for r in rows_of(study, "tangent", "exact")}
    assert paper == exact
    # A thread that stays straight: N_t changes nothing but round-off.
    assert max(r["shape_error"] for r in rows_of(study, "nodes", "N_t")) < 1e-9


@pytest.mark.slow
def test_csv_json_and_work_precision_plot(study, tmp_path):
    meta = study.write(tmp_path)
    header = (tmp_path / "convergence.csv").read_text().splitlines()[0].split(",")
    assert header == COLUMNS
    rows = read_csv(tmp_path / "convergence.csv")
    assert len(rows) == len(study.rows)
    assert {"study", "setting", "value", "wall_time", "cpu_time", "z_error", "vt_error", "shape_error",
            "last_residual", "largest_rejected_dt", "force_imbalance"} <= set(header)
    assert rows[0]["study"] == "dt" and rows[0]["setting"] == "reference"
    png = (tmp_path / "work_precision.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert 0.85 < meta["orders"]["dt: fixed dt"]["z_error"]["order"] < 1.2
    assert meta["closed_form"]["v_t"] == pytest.approx(study.form["v_t"])


def test_shape_at_an_earlier_time_is_the_state_of_a_run_ending_there():
    settings = Settings(shape_time=0.1)
    raw = {**TINY, "time": {"t_end": 0.2, "dt_initial": 0.02, "dt_max": 0.02},
           "charge": {"total": 1.5e-10, "distribution": "uniform"}, "threads": {**TINY["threads"], "nodes": 4}}
    data = case_from_dict(raw).data
    long = run_variant(data, {}, "tiny", settings)
    short = run_variant(data, {"time.t_end": 0.1}, "tiny", Settings())
    assert long.shape.shape == (1, 11, 3)
    np.testing.assert_allclose(long.shape, short.shape, rtol=0, atol=1e-12)


def test_material_points_interpolate_along_the_thread():
    shape = np.zeros((1, 3, 3))
    shape[0, :, 2] = [0.0, 1.0, 4.0]            # spider, middle node, tip
    points = material_points(shape, 5)
    np.testing.assert_allclose(points[0, :, 2], [0.0, 0.5, 1.0, 2.5, 4.0])


def test_observed_order_fits_the_slope():
    h = [0.1, 0.05, 0.025]
    assert observed_order(h, [3 * x for x in h]) == pytest.approx(1.0)
    assert observed_order(h, [x ** 2 for x in h]) == pytest.approx(2.0)
    assert observed_order(h, [None, 0.0, 1.0]) is None


@pytest.mark.parametrize("settings, fragment", [
    (dict(fixed_dt=[0.01, -0.1]), "positive numbers"),
    (dict(nodes=[1, 5]), "at least 2"),
    (dict(reference_dt=0.5), "reference step must be the smallest"),
    (dict(shape_time=9.0), "shape time"),
])
def test_bad_study_settings_are_refused(settings, fragment):
    with pytest.raises(CaseError, match=fragment) as info:
        Study(case_from_dict(TINY), STUDIES, Settings(**settings), echo=False)
    assert "Fix:" in str(info.value)


def test_command_refuses_a_bad_case_or_study_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[threads]\nnode = 5\n")
    good = tmp_path / "good.toml"
    good.write_text("[threads]\ncount = 1\nnodes = 5\nlength = 0.05\n[air]\n")
    for args, fragment in [([str(bad)], "did you mean 'nodes'?"), ([str(good), "--study", "dtt"], "unknown study"),
                           ([str(good), "--set", "time.dt_max=-1"], "[time.dt_max]")]:
        out = tmp_path / "never"
        result = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "convergence", *args, "--out", str(out)],
                                capture_output=True, text=True, timeout=120)
        assert result.returncode == 2, result.stderr
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and fragment in lines[0] and "Fix:" in lines[0], result.stderr
        assert not out.exists()
