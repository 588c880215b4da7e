"""Electric-field models E(z) along z (V/m) for the electrostatic lift (paper, Sec. II C).

uniform: E = E0. gorham: E = E0 exp(-alpha z) (paper, Eq. potentialGorham).
morley: E = E1 exp(-z/z1) + E2 exp(-z/z2) + E0 (paper, Eq. elecMorley, the fit
of the Morley & Gorham 2020 chamber field). Each returns E and dE/dz (V/m^2)
vectorised over z (m) and the far field E0 used by the normalised quantities.
"""

import numpy as np

from gossamer import FieldModel, Key, hookimpl
from gossamer.core.case import positive


class UniformField(FieldModel):
    """E = E0 at every height."""

    name = "uniform"
    description = "uniform field E = E0"
    parameters = {
        "E0": Key("float", -120.0, "V/m", "field E0 (fair-weather atmosphere: about -120 V/m)"),
    }

    def value(self, z):
        z = np.asarray(z, dtype=float)
        return np.full(z.shape, self.config["E0"]), np.zeros(z.shape)

    def far_field(self):
        return self.config["E0"]


class GorhamField(FieldModel):
    """E = E0 exp(-alpha z) (Gorham 2013; paper, Eq. potentialGorham)."""

    name = "gorham"
    description = "atmospheric field over flat ground, E = E0 exp(-alpha z)"
    parameters = {
        "E0": Key("float", -120.0, "V/m", "field E0 at zero altitude"),
        "alpha": Key("float", 3.0e-4, "1/m", "decay rate alpha of the field with altitude"),
    }

    def value(self, z):
        z = np.asarray(z, dtype=float)
        E0, alpha = self.config["E0"], self.config["alpha"]
        E = E0 * np.exp(-alpha * z)
        return E, -alpha * E

    def far_field(self):
        # The paper's Gorham validation normalises by the ground-level field E0.
        return self.config["E0"]


class MorleyField(FieldModel):
    """E = E1 exp(-z/z1) + E2 exp(-z/z2) + E0 (paper, Eq. elecMorley)."""

    name = "morley"
    description = "field above a charged prominence (fit of Morley & Gorham 2020)"
    parameters = {
        "E0": Key("float", 7.41e3, "V/m", "far field E0 above the prominence"),
        "E1": Key("float", 2.52e5, "V/m", "amplitude E1 of the fast-decaying part"),
        "z1": Key("float", 1.51e-3, "m", "decay length z1 of the fast part", positive),
        "E2": Key("float", 5.07e4, "V/m", "amplitude E2 of the slow-decaying part"),
        "z2": Key("float", 7.93e-3, "m", "decay length z2 of the slow part", positive),
    }

    def value(self, z):
        z = np.asarray(z, dtype=float)
        c = self.config
        # A Newton iterate a metre below the ground overflows to inf: the assembler refuses the
        # non-finite force and the step is retried smaller, so no warning is due.
        with np.errstate(over="ignore"):
            a = c["E1"] * np.exp(-z / c["z1"])
            b = c["E2"] * np.exp(-z / c["z2"])
            return a + b + c["E0"], -a / c["z1"] - b / c["z2"]       # a near the largest double: a/z1 too

    def far_field(self):
        return self.config["E0"]


@hookimpl
def gossamer_register_fields(registry):
    registry.add_field(UniformField)
    registry.add_field(GorhamField)
    registry.add_field(MorleyField)
