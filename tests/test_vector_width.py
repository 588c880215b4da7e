"""gossamer.core.vector_width: numba's CPU features for 512-bit vectors, where asked or where the case gains, unless
the user chose them."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gossamer import GossamerError
from gossamer.core import vector_width
from gossamer.core.vector_width import WIDE_FROM, prefer_wide_vectors, settle_vector_width

ROOT = Path(__file__).resolve().parents[1]


ASKED = {"GOSSAMER_VECTOR_WIDTH": "512"}


def test_nothing_changes_unless_asked():
    for environ in ({}, {"GOSSAMER_VECTOR_WIDTH": "256"}):
        before = dict(environ)
        assert prefer_wide_vectors(environ) is False
        assert environ == before


def test_a_users_own_numba_cpu_settings_win():
    for key in ("NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES"):
        environ = {**ASKED, key: "generic"}
        assert prefer_wide_vectors(environ) is False
        assert environ == {**ASKED, key: "generic"}


def test_wide_vectors_only_where_the_host_has_avx512():
    binding = pytest.importorskip("llvmlite.binding")
    host = binding.get_host_cpu_features()
    environ = dict(ASKED)
    changed = prefer_wide_vectors(environ)
    assert changed == bool(host.get("avx512f", False))
    if changed:
        assert environ["NUMBA_CPU_FEATURES"] == host.flatten() + ",-prefer-256-bit"
        assert environ["GOSSAMER_NUMBA_CPU_FEATURES"] == environ["NUMBA_CPU_FEATURES"]
    else:
        assert environ == ASKED


def test_features_set_for_another_host_are_computed_anew():
    pytest.importorskip("llvmlite.binding")
    other = "+sse2,-avx,-prefer-256-bit"                 # as an MPI rank on another host may inherit them
    environ = {**ASKED, "NUMBA_CPU_FEATURES": other, "GOSSAMER_NUMBA_CPU_FEATURES": other}
    fresh = dict(ASKED)
    assert prefer_wide_vectors(environ) == prefer_wide_vectors(fresh)
    assert environ == fresh


def test_importing_gossamer_set_the_features_numba_compiles_with():
    import numba

    import gossamer  # noqa: F401

    if "-prefer-256-bit" in os.environ.get("NUMBA_CPU_FEATURES", ""):
        assert numba.config.CPU_FEATURES == os.environ["NUMBA_CPU_FEATURES"]
    else:
        assert numba.config.CPU_FEATURES == (os.environ.get("NUMBA_CPU_FEATURES") or None)


def host_has_avx512() -> bool:
    binding = pytest.importorskip("llvmlite.binding")
    return bool(binding.get_host_cpu_features().get("avx512f", False))


@pytest.fixture
def nothing_compiled(monkeypatch):
    """As in a process that has not built numba's CPU target yet (this one has)."""
    monkeypatch.setattr(vector_width, "numba_target_built", lambda: False)


def test_auto_takes_wide_vectors_from_wide_from_charged_nodes(nothing_compiled):
    wide = host_has_avx512()
    for asked in ({}, {"GOSSAMER_VECTOR_WIDTH": "auto"}):
        small, large = dict(asked), dict(asked)
        assert settle_vector_width(WIDE_FROM - 1, small) is False
        assert small == asked
        assert settle_vector_width(WIDE_FROM, large) is wide
        assert ("-prefer-256-bit" in large.get("NUMBA_CPU_FEATURES", "")) is wide


def test_an_explicit_width_is_not_overruled_by_the_case(nothing_compiled):
    environ = {"GOSSAMER_VECTOR_WIDTH": "256"}
    assert settle_vector_width(10 * WIDE_FROM, environ) is False
    assert environ == {"GOSSAMER_VECTOR_WIDTH": "256"}
    environ = dict(ASKED)
    prefer_wide_vectors(environ)                     # what importing gossamer does with 512
    before = dict(environ)
    assert settle_vector_width(1, environ) is host_has_avx512()
    assert environ == before


def test_a_users_own_numba_cpu_settings_win_over_auto(nothing_compiled):
    environ = {"NUMBA_CPU_FEATURES": "+avx2"}
    assert settle_vector_width(10 * WIDE_FROM, environ) is False
    assert environ == {"NUMBA_CPU_FEATURES": "+avx2"}


def test_an_unknown_width_is_refused_by_name():
    with pytest.raises(GossamerError, match="GOSSAMER_VECTOR_WIDTH is 'wide'.*auto, 256, 512"):
        settle_vector_width(10, {"GOSSAMER_VECTOR_WIDTH": "wide"})


def test_once_numba_has_compiled_the_width_stays():
    import gossamer_plugins.coulomb.direct  # noqa: F401  (njit functions: numba's CPU target is built)

    assert vector_width.numba_target_built()
    environ = {}
    assert settle_vector_width(10 * WIDE_FROM, environ) is False
    assert environ == {}


def test_numba_builds_its_target_with_the_first_compiled_function_not_before():
    """The internal state settle_vector_width reads: absent after importing gossamer and loading the plugins,
    present after an njit."""
    script = ("import gossamer, gossamer.core.case, gossamer.core.scene, gossamer.apps.sweep, gossamer.apps.api\n"
              "import gossamer.drivers.simulation, gossamer.drivers.terminal, gossamer.solve.newton\n"
              "from gossamer.core.registry import build_registry\n"
              "from gossamer.core.vector_width import numba_target_built\n"
              "build_registry()  # the built-in plugins, their kernels not yet imported\n"
              "before = numba_target_built()\n"
              "import gossamer_plugins.coulomb.direct\n"
              "print(before, numba_target_built())\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                          env={k: v for k, v in os.environ.items() if k != "GOSSAMER_VECTOR_WIDTH"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "True"]


@pytest.mark.parametrize("threads, wide", [(2, False), (10, True)])
def test_gossamer_run_settles_the_width_by_the_case(tmp_path, threads, wide):
    """10 uniform threads of 100 nodes: 1,001 charged nodes, from WIDE_FROM; 2 threads: 201."""
    assert 2 * 100 + 1 < WIDE_FROM <= 10 * 100 + 1
    env = clean_environment()
    case = ROOT / "cases" / "paper" / "multi_thread_uniform.toml"
    done = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "--out", str(tmp_path / "run"),
                           "--set", f"threads.count={threads}", "--set", "time.t_end=1e-6",
                           "--set", "output.vtk=false"], capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 0, done.stderr
    expected = "512-bit (GOSSAMER_VECTOR_WIDTH=auto)" if wide and host_has_avx512() else "numba's default"
    assert f"compiled kernels' vectors: {expected}" in done.stderr


def clean_environment():
    return {k: v for k, v in os.environ.items() if k not in ("GOSSAMER_VECTOR_WIDTH", "NUMBA_CPU_FEATURES",
                                                            "GOSSAMER_NUMBA_CPU_FEATURES", "NUMBA_CPU_NAME")}


@pytest.mark.parametrize("counts, wide", [([1, 2], False), ([2, 10], True)])
def test_a_campaign_takes_the_width_of_its_largest_case(tmp_path, counts, wide):
    """Every case of a sweep runs with the width its most charged case asks for (summary.json: wide_vectors)."""
    sweep = tmp_path / "width.sweep.toml"
    sweep.write_text(f'''[sweep]
base = "{(ROOT / "cases" / "paper" / "multi_thread_uniform.toml").as_posix()}"
mode = "product"

[sweep.parameters]
"threads.count" = {counts}

[sweep.set]
"time.t_end" = 1e-6
"output.vtk" = false
''')
    out = tmp_path / "campaign"
    done = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "sweep", str(sweep), "--out", str(out), "--quiet"],
                          capture_output=True, text=True, timeout=600, env=clean_environment())
    assert done.returncode == 0, done.stdout + done.stderr
    summaries = [json.loads(path.read_text()) for path in sorted(out.glob("cases/*/summary.json"))]
    assert len(summaries) == 2
    assert [summary["status"] for summary in summaries] == ["finished", "finished"]
    assert {summary["wide_vectors"] for summary in summaries} == {wide and host_has_avx512()}


@pytest.mark.parametrize("compile_first, wide", [(False, True), (True, False)])
def test_a_script_s_first_simulation_settles_the_width(tmp_path, compile_first, wide):
    """Simulation settles the width by its scene unless something was compiled before it."""
    script = ("import sys\n"
              "from gossamer.core.case import load_case\n"
              "from gossamer.drivers.simulation import Simulation\n"
              "from gossamer.core.vector_width import wide_vectors\n"
              + ("import numba\nnumba.njit(lambda x: x)\n" if compile_first else "") +
              f"case = load_case({str(ROOT / 'cases' / 'paper' / 'multi_thread_uniform.toml')!r}, "
              "['threads.count=10', 'output.vtk=false'])\n"
              "Simulation(case, None, echo=False)\n"
              "print('wide vectors:', wide_vectors())\n")
    path = tmp_path / "script.py"
    path.write_text(script)
    done = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=600,
                          env=clean_environment())
    assert done.returncode == 0, done.stderr
    assert f"wide vectors: {wide and host_has_avx512()}" in done.stdout


@pytest.mark.slow
@pytest.mark.skipif(not host_has_avx512(), reason="the processor has no AVX-512")
def test_a_whole_run_on_512_bit_vectors_reaches_the_256_bit_states(tmp_path):
    """Every compiled kernel on 512-bit vectors in one run: the same steps, and states equal to rounding
    (the reductions sum in another order), against the 256-bit run."""
    case = tmp_path / "case.toml"
    case.write_text('[threads]\ncount = 3\nnodes = 40\nlength = 0.05\n[charge]\ntotal = 3e-9\n'
                    'distribution = "uniform"\n[air]\n[field]\nmodel = "morley"\n[time]\nt_end = 0.05\n'
                    '[solver]\nftol = 1e-10\n[output]\nvtk = false\n')
    summaries = {}
    for width in ("256", "512"):
        out = tmp_path / width
        env = {k: v for k, v in os.environ.items() if k != "GOSSAMER_VECTOR_WIDTH"} | {"GOSSAMER_VECTOR_WIDTH": width}
        done = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "--out", str(out),
                               "--quiet"], capture_output=True, text=True, timeout=600, env=env)
        assert done.returncode == 0, done.stderr
        summaries[width] = json.loads((out / "summary.json").read_text())
    narrow, wide = summaries["256"], summaries["512"]
    assert wide["wide_vectors"] is True and narrow["wide_vectors"] is False
    assert wide["steps"] == narrow["steps"] and wide["rejected_steps"] == narrow["rejected_steps"]
    # ftol 1e-10 of the spider's weight: states agree to far below a micrometre.
    np.testing.assert_allclose(wide["final_position"], narrow["final_position"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("cpu_name, refined", [("sapphirerapids", True), ("skylake-avx512", True),
                                                 ("znver4", False), ("znver5", False)])
def test_the_forces_refine_the_inverse_distance_with_512_bit_vectors_except_where_square_roots_are_fast(
        cpu_name, refined):
    wide = {"NUMBA_CPU_FEATURES": "+avx512f,-prefer-256-bit", "GOSSAMER_NUMBA_CPU_FEATURES": "+avx512f,-prefer-256-bit"}
    assert vector_width.refined_inverse_distance(wide, cpu_name) is refined
    assert vector_width.refined_inverse_distance({}, cpu_name) is False       # 256-bit vectors: never
