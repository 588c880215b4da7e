"""Every float key of the case schema, of each built-in force term's options and of each field model's
parameters: a non-number, NaN and inf are refused naming the key; each of a ladder of values is taken or
refused exactly as the key's own check and plausible range say."""

from __future__ import annotations

import math
import re

import pytest

from gossamer import CaseError, build_registry, case_from_dict
from gossamer.core.case import SCHEMA
from gossamer.core.force_term import resolve_keys
from gossamer.drivers.simulation import build_field

REGISTRY = build_registry()
LADDER = (-1e30, -1.0, -1e-30, 0.0, 1e-30, 1e-6, 0.5, 1.0, 1e30)


def float_keys():
    for section, keys in SCHEMA.items():
        for name, spec in keys.items():
            if spec.kind == "float":
                yield pytest.param("case", section, name, spec, id=f"{section}.{name}")
    for term, cls in sorted(REGISTRY.forces.items()):
        for name, spec in cls.options.items():
            if spec.kind == "float":
                yield pytest.param("plugin", term, name, spec, id=f"plugins.{term}.{name}")
    for model, cls in sorted(REGISTRY.fields.items()):
        for name, spec in cls.parameters.items():
            if spec.kind == "float":
                yield pytest.param("field", model, name, spec, id=f"field.{model}.{name}")


def build(kind, owner, name, value):
    """Validate (and for plugin options and field parameters, build) a case giving the key ``value``."""
    if kind == "case":
        return case_from_dict({owner: {name: value}})
    if kind == "field":
        case = case_from_dict({"field": {"model": owner, name: value}})
        return build_field(case, REGISTRY)
    cls = REGISTRY.forces[owner]
    return resolve_keys(cls.options, {name: value}, "<dict>", f"plugins.{owner}", f"force term '{owner}'", "")


def where(kind, owner, name):
    return {"case": f"{owner}.{name}", "plugin": f"plugins.{owner}.{name}", "field": f"field.{name}"}[kind]


@pytest.mark.parametrize("kind, owner, name, spec", list(float_keys()))
def test_a_float_key_takes_what_its_check_allows_and_refuses_the_rest_by_name(kind, owner, name, spec):
    key = where(kind, owner, name)
    for bad in ("fast", True, math.nan, math.inf, [1.0]):
        with pytest.raises(CaseError, match=rf"\[{re.escape(key)}\] expected (a number|a finite number)"):
            build(kind, owner, name, bad)
    for value in LADDER:
        problem = spec.check(value) if spec.check else None
        implausible = (spec.plausible is not None and value != 0.0
                       and not spec.plausible[0] <= abs(value) <= spec.plausible[1])
        if problem or implausible:
            with pytest.raises(CaseError, match=rf"\[{re.escape(key)}\] {re.escape(repr(value))} "):
                build(kind, owner, name, value)
        else:
            try:
                build(kind, owner, name, value)
            except CaseError as error:   # a value the key allows may still break a rule between keys
                assert f"[{key}]" not in str(error), str(error)
    if spec.auto:
        build(kind, owner, name, "auto")    # the run chooses (gossamer.drivers.settings)
