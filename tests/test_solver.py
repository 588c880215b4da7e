"""PETSc options: from the case, from the command line, and never leaking between cases."""

import subprocess
import sys

from gossamer import case_from_dict
from gossamer.drivers.simulation import Simulation
from gossamer.solve.newton import PREFIX, flatten_options, init_petsc

SMALL = {"threads": {"count": 1, "nodes": 4, "length": 0.02}, "air": {},
         "time": {"t_end": 0.01}, "output": {"progress": 0.0}}


def test_nested_tables_flatten_to_petsc_option_names():
    flat = flatten_options({"ksp": {"type": "gmres", "rtol": 1e-9}, "pc_type": "ilu",
                            "snes": {"monitor": ""}, "-snes_view": True, "ksp_monitor": False})
    assert flat == {"ksp_type": "gmres", "ksp_rtol": "1e-09", "pc_type": "ilu",
                    "snes_monitor": "", "snes_view": ""}


def test_options_petsc_refuses_are_a_case_error_naming_the_section():
    import pytest

    from gossamer.core.errors import CaseError

    raw = {**SMALL, "solver": {"petsc": {"snes_monitor": "true"}}}
    with pytest.raises(CaseError, match=r"\[solver.petsc\] PETSc refused the solver options"):
        Simulation(case_from_dict(raw), echo=False)


def test_case_options_reach_petsc_and_do_not_leak_into_the_next_case():
    PETSc = init_petsc()
    raw = {**SMALL, "solver": {"petsc": {"snes_linesearch_type": "bt", "ksp": {"type": "gmres"}, "pc_type": "ilu"}}}
    first = Simulation(case_from_dict(raw), echo=False)
    ksp = first.solver.snes.getKSP()
    assert ksp.getType() == "gmres" and ksp.getPC().getType() == "ilu"
    assert first.solver.snes.getLineSearch().getType() == "bt"
    assert first.run()["status"] == "finished"
    database = PETSc.Options()
    assert not database.hasName(PREFIX + "ksp_type") and not database.hasName(PREFIX + "pc_type")
    second = Simulation(case_from_dict(SMALL), echo=False)
    ksp = second.solver.snes.getKSP()
    assert ksp.getType() == "preonly" and ksp.getPC().getType() == "lu"
    assert second.solver.snes.getLineSearch().getType() == "basic"


def test_command_line_options_take_the_prefix_and_win(tmp_path):
    case = tmp_path / "c.toml"
    case.write_text('[threads]\ncount = 1\nnodes = 4\nlength = 0.02\n[air]\n[time]\nt_end = 0.002\n'
                    '[solver.petsc]\nsnes_converged_reason = false\n')
    result = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "--out",
                             str(tmp_path / "run"), "-gossamer_snes_converged_reason"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "solve converged due to" in result.stdout
    bad = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "-snes_monitor"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "-gossamer_" in bad.stderr


def test_backtracking_takes_each_jacobian_from_the_residual_evaluation_at_the_same_point():
    # bt's last trial point is the one taken, so the residual and Jacobian there come from one assembly.
    import numpy as np

    raw = {**SMALL, "charge": {"total": 1e-9, "distribution": "tip"}, "field": {"model": "morley"}}
    states = {}
    for line_search in ("basic", "bt"):
        sim = Simulation(case_from_dict({**raw, "solver": {"petsc": {"snes_linesearch_type": line_search}}}),
                         echo=False)
        calls = {"residual": 0, "residual_and_jacobian": 0}
        for name in calls:
            method = getattr(sim.assembler, name)

            def counted(*args, _method=method, _name=name, **kwargs):
                calls[_name] += 1
                return _method(*args, **kwargs)
            setattr(sim.assembler, name, counted)
        record, _ = sim.integrator.advance(1e-3)
        assert record.accepted
        assert calls["residual"] == 0
        assert calls["residual_and_jacobian"] == sim.solver.snes.getFunctionEvaluations()
        states[line_search] = sim.integrator.q.copy()
    np.testing.assert_allclose(states["bt"], states["basic"], rtol=0, atol=1e-12)
