"""Test-only force terms: a constant point load or moment, and terms that make Newton fail."""

import numpy as np

from gossamer import ForceTerm, Key, hookimpl


class PointLoad(ForceTerm):
    """Constant force (N) on one node's position, or moment (N m) on one edge's twist angle."""

    name = "point_load"
    description = "constant point force on a node or moment on an edge (tests)"
    automatic = False
    has_jacobian = False
    options = {
        "node": Key("int", -1, "-", "node index (-1: none)"),
        "force": Key("vector", [0.0, 0.0, 0.0], "N", "force on the node"),
        "edge": Key("int", -1, "-", "edge index for a twisting moment (-1: none)"),
        "moment": Key("float", 0.0, "N m", "moment on the edge's twist angle"),
    }

    def __init__(self, scene, config=None):
        super().__init__(scene, config)
        dofs, values = [], []
        if self.config["node"] >= 0:
            dofs += list(scene.node_dofs([self.config["node"]])[0])
            values += self.config["force"]
        if self.config["edge"] >= 0:
            dofs.append(int(scene.twist_dofs([self.config["edge"]])[0]))
            values.append(self.config["moment"])
        self.dofs = np.array(dofs, dtype=np.int64)[:, None]
        self.values = np.array(values, dtype=float)[:, None]

    def stencils(self):
        return [self.dofs]

    def evaluate(self, q, step, jacobian=True):
        return [(self.values, None)]


class FailingForce(ForceTerm):
    """Returns NaN whenever a step with dt > dt_limit ends inside [t_start, t_stop]."""

    name = "failing_force"
    description = "makes Newton fail for large steps inside a time window (tests)"
    automatic = False
    options = {
        "t_start": Key("float", 0.0, "s", "window start"),
        "t_stop": Key("float", 1.0, "s", "window end"),
        "dt_limit": Key("float", 0.0, "s", "largest dt that converges in the window"),
    }

    def stencils(self):
        return [self.scene.node_dofs([0])]

    def evaluate(self, q, step, jacobian=True):
        c = self.config
        bad = c["t_start"] <= step.t_new <= c["t_stop"] and step.dt > c["dt_limit"]
        value = np.full((1, 3), np.nan if bad else 0.0)
        return [(value, np.zeros((1, 3, 3)) if jacobian else None)]


class UnderstatedSpring(ForceTerm):
    """A stiff spring (N/m) on the spider's z that reports 1/``understate`` of its stiffness.

    Newton's update then overshoots by that factor: the error, and the
    residual, grow about (understate - 1) times per iteration.
    """

    name = "understated_spring"
    description = "a spring whose Jacobian understates it, so Newton's residual grows (tests)"
    automatic = False
    options = {
        "stiffness": Key("float", 1e6, "N/m", "spring stiffness"),
        "offset": Key("float", 1e-6, "m", "rest height above the spider's start"),
        "understate": Key("float", 20.0, "-", "true stiffness / reported stiffness"),
    }

    def stencils(self):
        return [self.scene.node_dofs([0])[:, 2:]]

    def evaluate(self, q, step, jacobian=True):
        c = self.config
        rest = self.scene.positions(self.scene.q0)[0, 2] + c["offset"]
        force = np.array([[-c["stiffness"] * (self.scene.positions(q)[0, 2] - rest)]])
        stiffness = np.full((1, 1, 1), -c["stiffness"] / c["understate"])
        return [(force, stiffness if jacobian else None)]


@hookimpl
def gossamer_register_forces(registry):
    registry.add_force(PointLoad)
    registry.add_force(FailingForce)
    registry.add_force(UnderstatedSpring)
