"""The contract every registered force term keeps: its Jacobian is exact.

One parametrised test over every term found through the entry points, on
straight, bent and twisted states of a scene in which every term is active,
for tip and uniform charge. Central differences with h = 1e-6 (relative to
the edge length) have truncation error ~h^2 f''' and round-off ~eps f / h,
both well below the 1e-5 relative tolerance; the Taylor remainder must fall
with slope >= 1.8 (2 for an exact Jacobian, 1 for a wrong one).
"""

import numpy as np
import pytest

from gossamer import ForceTerm
from gossamer.core.registry import build_registry
from gossamer.testing import check_term

REGISTRY = build_registry()

SCENES = {
    "uniform": {"threads": {"count": 2, "nodes": 6, "length": 0.05},
                "air": {"velocity": [0.01, -0.02, 0.03]},
                "charge": {"total": 2e-9, "distribution": "uniform"},
                "field": {"model": "morley"}},
    "tip": {"threads": {"count": 3, "nodes": 5, "length": 0.05},
            "air": {}, "charge": {"total": 2e-9, "distribution": "tip", "spider_in_coulomb": True},
            "field": {"model": "gorham"}},
}


@pytest.mark.parametrize("scene_name", sorted(SCENES))
@pytest.mark.parametrize("term_name", sorted(REGISTRY.forces))
def test_jacobian_matches_finite_differences(term_name, scene_name):
    cls = REGISTRY.forces[term_name]
    reports = check_term(cls, SCENES[scene_name])
    assert reports, "the check ran on no stencil block"
    assert any(r.scale > 0 for _, r in reports) or not cls.has_jacobian


def test_the_check_catches_a_wrong_jacobian():
    elastic = REGISTRY.forces["elastic_rod"]

    class Wrong(elastic):
        def evaluate(self, q, step, jacobian=True):
            blocks = super().evaluate(q, step, jacobian)
            return [(f, None if j is None else 1.01 * j) for f, j in blocks]

    with pytest.raises(AssertionError, match="fails the Jacobian check"):
        check_term(Wrong, SCENES["uniform"], states=("bent",))


def test_terms_are_vectorised_classes_with_names_and_docs():
    for name, cls in REGISTRY.forces.items():
        assert issubclass(cls, ForceTerm) and cls.name == name
        assert cls.description and cls.__doc__
    for name, cls in REGISTRY.fields.items():
        assert cls.name == name and cls.description
        z = np.linspace(0, 0.1, 7)
        E, dE = cls().value(z)
        assert E.shape == z.shape == dE.shape
