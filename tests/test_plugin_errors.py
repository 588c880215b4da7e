"""Errors teach: a plugin that breaks its contract is refused with a message naming it and the fix.

Each broken term below differs from a working one in one way, and each test
checks the message a user would read: from the run (``Simulation`` /
``summary.json``) and from ``gossamer.testing.check_term``, which applies the
assembler's own checks before comparing derivatives. Messages are matched on
their fixed parts, so rewording them is a conscious change of this file.
"""

from __future__ import annotations

import re
import types
from importlib.metadata import EntryPoint

import numpy as np
import pytest

import gossamer.core.registry
from gossamer import (CaseError, ForceTerm, Key, PluginError, RunFailure, Simulation, build_registry, build_scene,
                      case_from_dict, hookimpl, plugin_manager)
from gossamer.testing import check_term

CASE = {"threads": {"count": 1, "nodes": 4, "length": 0.05}, "time": {"t_end": 0.01}}
NDOF = 3 * 5 + 4       # 5 nodes (spider + 4), 4 twist angles


class NodeTerm(ForceTerm):
    """A valid term: zero force on every node position, zero Jacobian; broken variants below."""

    name = "node_term"
    description = "test term"
    automatic = False
    options = {"scale": Key("float", 1.0, "-", "a test option")}

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        self.dofs = scene.node_dofs(np.arange(scene.n_nodes))     # (5, 3)

    def stencils(self):
        return [self.dofs]

    def evaluate(self, q, step, jacobian=True):
        n = len(self.dofs)
        return [(np.zeros((n, 3)), np.zeros((n, 3, 3)) if jacobian else None)]


class OutsideStencil(NodeTerm):
    name = "outside_stencil"

    def stencils(self):
        nodes = np.arange(self.scene.n_nodes) + 2                        # node 6 of 5: DOFs 18..20
        return [3 * nodes[:, None] + np.arange(3)]                        # by hand: node_dofs would refuse


class NegativeStencil(NodeTerm):
    name = "negative_stencil"

    def stencils(self):
        dofs = self.dofs.copy()
        dofs[0, 0] = -1                  # "fixed" marker of the COO pattern: not the plugin's to use
        return [dofs]


class FlatStencil(NodeTerm):
    name = "flat_stencil"

    def stencils(self):
        return [self.dofs.ravel()]       # 1-D: no stencil width


class WrongJacobian(NodeTerm):
    name = "wrong_jacobian"

    def evaluate(self, q, step, jacobian=True):
        n = len(self.dofs)
        return [(np.zeros((n, 3)), np.zeros((n, 3, 2)) if jacobian else None)]


class WrongForce(NodeTerm):
    name = "wrong_force"

    def evaluate(self, q, step, jacobian=True):
        n = len(self.dofs)
        return [(np.zeros(3 * n), np.zeros((n, 3, 3)) if jacobian else None)]


class MissingBlock(NodeTerm):
    name = "missing_block"

    def stencils(self):
        return [self.dofs, self.dofs[:1]]


class NaNForce(NodeTerm):
    name = "nan_force"

    def evaluate(self, q, step, jacobian=True):
        (F, J), = super().evaluate(q, step, jacobian)
        F[3, 1] = np.nan                 # node 3, y
        return [(F, J)]


class InfJacobian(NodeTerm):
    name = "inf_jacobian"

    def evaluate(self, q, step, jacobian=True):
        (F, J), = super().evaluate(q, step, jacobian)
        if J is not None:
            J[2, 0, 0] = np.inf
        return [(F, J)]


class NeedsAir(NodeTerm):
    """A term whose left_out refuses a scene without [air]."""

    name = "needs_air"

    @classmethod
    def left_out(cls, scene):
        return None if "air" in scene.case else "no [air] section"


BROKEN = [OutsideStencil, NegativeStencil, FlatStencil, WrongJacobian, WrongForce, MissingBlock,
          NaNForce, InfJacobian, NeedsAir]


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(NodeTerm)
    for cls in BROKEN:
        registry.add_force(cls)


PLUGIN = types.SimpleNamespace(gossamer_register_forces=gossamer_register_forces)


def simulation(name):
    case = case_from_dict({**CASE, "plugins": {"extra": [name]}})
    return Simulation(case, None, manager=plugin_manager(extra_plugins=[PLUGIN]), echo=False)


def failed_run(name):
    """The message a failing run gives: summary.json's, or the PluginError's that ends the run.

    Today a term's error inside the Newton solve rejects the step (retried down to dt_min, the
    term's message ending up as the "cause" in summary.json); a wrong F shape also breaks the
    force balance written after the failure, so that PluginError leaves run() (the command
    line prints it and exits with 2). Both carry the term's own message, which is what counts.
    """
    try:
        summary = simulation(name).run()
    except PluginError as error:
        return str(error)
    assert summary["status"] == "failed"
    return summary["message"]


def test_the_unbroken_term_runs_and_passes_the_check():
    # The baseline the broken variants differ from: without it the tests below could pass for
    # a reason that has nothing to do with the one defect each of them has.
    summary = simulation("node_term").run()
    assert summary["status"] == "finished" and "node_term" in summary["plugins"]
    assert check_term(NodeTerm, CASE)


# ---------------------------------------------------------------- stencils: refused before the run
@pytest.mark.parametrize("cls, shape", [(OutsideStencil, "(5, 3)"), (NegativeStencil, "(5, 3)"),
                                        (FlatStencil, "(15,)")])
def test_stencil_outside_the_dofs_is_refused_before_anything_runs(cls, shape):
    expected = (f"force term '{cls.name}': stencil block 0 must be a 2-D integer array of DOF indices "
                f"in [0, {NDOF}); got shape {shape}. Fix: build stencils with scene.node_dofs() / "
                f"scene.twist_dofs()")
    with pytest.raises(PluginError) as error:
        simulation(cls.name)
    assert str(error.value) == expected
    with pytest.raises(PluginError) as error:       # the check a plugin's own tests run says the same
        check_term(cls, CASE, states=("bent",))
    assert str(error.value) == expected


def test_node_and_edge_dof_helpers_refuse_indices_past_the_network():
    scene = build_scene(case_from_dict(CASE))
    with pytest.raises(IndexError, match=rf"node indices must lie in \[0, {scene.n_nodes}\)"):
        scene.node_dofs([scene.n_nodes])
    with pytest.raises(IndexError, match=rf"edge indices must lie in \[0, {scene.n_edges}\)"):
        scene.twist_dofs([-1])


# ---------------------------------------------------------------- shapes: the run stops, naming the term
@pytest.mark.parametrize("cls, fragment", [
    (WrongJacobian, "force term 'wrong_jacobian': block 0 returned a Jacobian of shape (5, 3, 2), "
                    "expected (5, 3, 3). Fix: one (width x width) matrix per stencil, or has_jacobian = False"),
    (WrongForce, "force term 'wrong_force': block 0 returned forces of shape (15,), expected (5, 3). "
                 "Fix: one row per stencil"),
    (MissingBlock, "force term 'missing_block': evaluate returned 1 blocks for 2 stencil blocks. "
                   "Fix: one (F, dFdq) pair per block"),
])
def test_wrong_shapes_stop_the_run_with_the_terms_message(cls, fragment):
    assert fragment in failed_run(cls.name)
    with pytest.raises(PluginError) as error:
        check_term(cls, CASE, states=("bent",))
    assert str(error.value) == fragment


# ---------------------------------------------------------------- NaN / Inf: the run stops, naming term and stencil
@pytest.mark.parametrize("cls, what, stencil", [(NaNForce, "force", "stencil 3: DOFs [9, 10, 11]"),
                                                (InfJacobian, "Jacobian", "stencil 2: DOFs [6, 7, 8]")])
def test_non_finite_values_stop_the_run_naming_the_term_and_the_stencil(cls, what, stencil):
    pattern = (rf"force term '{cls.name}' returned a non-finite {what} at t=[-+.e0-9]+ s "
               rf"\({re.escape(stencil)}\)\. Fix: check the term near coincident nodes or reduce dt_max")
    message = failed_run(cls.name)
    assert re.search(pattern, message), message
    with pytest.raises(RunFailure) as error:
        check_term(cls, CASE, states=("bent",))
    assert re.fullmatch(pattern, str(error.value)), str(error.value)


# ---------------------------------------------------------------- registration and configuration
def test_a_plugin_that_fails_to_import_is_named_with_the_fix(monkeypatch):
    broken = EntryPoint(name="broken_plugin", value="gossamer_no_such_module_xyz", group="gossamer")
    monkeypatch.setattr(gossamer.core.registry, "entry_points", lambda group: [broken])
    with pytest.raises(PluginError, match=r"plugin 'broken_plugin' \(gossamer_no_such_module_xyz\) failed to "
                                          r"import: ModuleNotFoundError: .*Fix: reinstall or uninstall"):
        plugin_manager()


def test_a_term_name_taken_by_another_plugin_is_refused():
    class Impostor(NodeTerm):
        name = "gravity"

    impostor = types.SimpleNamespace(gossamer_register_forces=hookimpl(
        lambda registry: registry.add_force(Impostor)))
    with pytest.raises(PluginError, match=r"force 'gravity' is already registered by gravity; "
                                          r"choose another name"):
        build_registry(plugin_manager(extra_plugins=[impostor]))


def test_a_misspelt_option_of_a_plugin_term_is_refused_with_a_suggestion():
    case = case_from_dict({**CASE, "plugins": {"extra": ["node_term"], "node_term": {"scael": 2.0}}})
    with pytest.raises(CaseError) as error:
        Simulation(case, None, manager=plugin_manager(extra_plugins=[PLUGIN]), echo=False)
    assert str(error.value) == ("<dict>: [plugins.node_term.scael] force term 'node_term' has no option "
                                "'scael'. Fix: did you mean 'scale'?")


def test_a_requested_term_that_cannot_run_in_the_scene_is_an_error():
    with pytest.raises(CaseError) as error:
        simulation("needs_air")
    assert str(error.value) == ("<dict>: [plugins.extra] force term 'needs_air' is requested but cannot run in "
                                "this scene: no [air] section. Fix: give the scene what the term needs, or remove "
                                "'needs_air' from [plugins] extra")
    with_air = case_from_dict({**CASE, "air": {}, "plugins": {"extra": ["needs_air"]}})
    sim = Simulation(with_air, None, manager=plugin_manager(extra_plugins=[PLUGIN]), echo=False)
    assert "needs_air" in [term.name for term in sim.terms]


def test_an_unknown_term_names_the_registered_ones_and_how_to_list_the_installed():
    case = case_from_dict({**CASE, "plugins": {"extra": ["thermal_updraft"]}})
    with pytest.raises(CaseError) as error:
        Simulation(case, None, manager=plugin_manager(extra_plugins=[PLUGIN]), echo=False)
    message = str(error.value)
    assert message.startswith("<dict>: [plugins.extra] unknown force term 'thermal_updraft'. Fix: registered "
                              "terms: coulomb, elastic_rod, electrostatic_lift, flat_stencil")
    assert "`gossamer plugins` lists what is installed in this environment" in message
    close = case_from_dict({**CASE, "plugins": {"extra": ["node_trem"]}})
    with pytest.raises(CaseError, match="Fix: did you mean 'node_term'\\?$"):
        Simulation(close, None, manager=plugin_manager(extra_plugins=[PLUGIN]), echo=False)


# ---------------------------------------------------------------- a wrong Jacobian: the checks say where
class Cubic(NodeTerm):
    """F_z = -k z^3 on node 2 (k = 1 N/m^3), J = -3 k z^2; ``wrong`` uses -2 k z^2."""

    name = "cubic"
    wrong = False

    def stencils(self):
        return [self.scene.node_dofs([2])]

    def evaluate(self, q, step, jacobian=True):
        z = q[self.scene.node_dofs([2])[:, 2]]
        F = np.zeros((1, 3))
        F[:, 2] = -z ** 3
        J = None
        if jacobian:
            J = np.zeros((1, 3, 3))
            J[:, 2, 2] = -(2.0 if self.wrong else 3.0) * z ** 2
        return [(F, J)]


class WrongCubic(Cubic):
    name = "wrong_cubic"
    wrong = True


def test_fd_and_taylor_checks_and_the_report_name_the_wrong_derivative():
    from gossamer.testing import fd_check, jacobian_report, random_state, scene_for, step_context, taylor_check

    scene = scene_for(CASE)
    q = random_state(scene, "bent", seed=1)
    step = step_context(scene, q)
    good, bad = Cubic(scene), WrongCubic(scene)
    # The exact one passes both halves, and its dense comparison is at round-off (h = 1e-6 edge
    # lengths: truncation ~h^2, round-off ~eps |F| / h ~ 1e-10 of the entry).
    fd_check(good, q, step)
    taylor_check(good, q, step)
    assert float(jacobian_report(good, q, step).split("(")[1].split()[0]) < 1e-8
    # The wrong one is a third off in one entry: an FD error of 1/3 and a Taylor slope of 1.
    with pytest.raises(AssertionError, match=r"force term 'wrong_cubic' fails the finite-difference check:"
                                             r"\n  block 0: FD error 3\.3\de-01 \(limit 1e-05\)"):
        fd_check(bad, q, step)
    with pytest.raises(AssertionError, match=r"force term 'wrong_cubic' fails the Taylor check:"
                                             r"\n  block 0: Taylor rate 1\.0\d \(limit 1\.8\)"):
        taylor_check(bad, q, step)
    report = jacobian_report(bad, q, step).splitlines()
    z = scene.positions(q)[2, 2]
    assert report[1].startswith(f"  dF[x2.z]/d[x2.z]: analytic {-2 * z ** 2:.6e}, "
                                f"finite difference {-3 * z ** 2:.6e}"), report
