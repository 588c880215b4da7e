"""Expressions of ``[sweep.derived]``: arithmetic of case keys, normalised quantities and constants.

A small evaluator over Python's own parser (``ast``) rather than ``eval`` or a
package: the standard library has no safe evaluator of names and calls
(``ast.literal_eval`` takes literals only), and checking every case key
against the schema when the sweep file is read, before any case runs, needs
the tree anyway.
"""

from __future__ import annotations

import ast
import math
from typing import Any

from gossamer.core.case import SCHEMA
from gossamer.core.constants import COULOMB_CONSTANT, QUANTITIES
from gossamer.core.errors import CaseError

FUNCTIONS = {"min": min, "max": max, "abs": abs, "sqrt": math.sqrt, "exp": math.exp,
             "log": math.log, "log10": math.log10}
CONSTANTS = {"pi": math.pi, "k_e": COULOMB_CONSTANT}
_OPERATORS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
              ast.Div: lambda a, b: a / b, ast.Pow: lambda a, b: a ** b, ast.Mod: lambda a, b: a % b,
              ast.USub: lambda a: -a, ast.UAdd: lambda a: a}


def _dotted(node) -> str | None:
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if isinstance(node, ast.Name):
        parts.append(node.id)
        return ".".join(reversed(parts))
    return None


class Expression:
    """An arithmetic expression of case keys (``air.viscosity``), quantities and constants."""

    def __init__(self, text: Any, source: str, where: str):
        self.text, self.source, self.where = text, source, where
        if not isinstance(text, str):
            raise CaseError(source, where, f"a derived value must be an expression in a string, got {text!r}",
                            'write for example "time.t_end" = "max(1.5, 8 * tau)"')
        try:
            self.tree = ast.parse(text, mode="eval")
        except SyntaxError as error:
            raise CaseError(source, where, f"'{text}' is not an expression ({error.msg})",
                            "use + - * / **, numbers, case keys like air.viscosity and min/max/sqrt/exp/log")
        for node in ast.walk(self.tree):
            self._check(node)

    def _refuse(self, what):
        raise CaseError(self.source, self.where, f"'{self.text}': {what}",
                        "use case keys (air.viscosity), quantities (" + ", ".join(QUANTITIES)
                        + "), constants pi and k_e and the functions " + ", ".join(FUNCTIONS))

    def _check(self, node):
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name) or node.func.id not in FUNCTIONS or node.keywords:
                self._refuse(f"unknown function {ast.unparse(node.func)}")
        elif isinstance(node, ast.Attribute):
            name = _dotted(node)
            if name is None or name.count(".") != 1:
                self._refuse(f"'{ast.unparse(node)}' is not a case key section.key")
            section, key = name.split(".")
            if section not in SCHEMA or key not in SCHEMA[section]:
                self._refuse(f"unknown case key '{name}'")
        elif isinstance(node, ast.Name):
            pass  # checked when evaluated: a Name is a section (of an Attribute) or a quantity
        elif not isinstance(node, (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Constant, ast.Load,
                                   *_OPERATORS)):
            self._refuse(f"'{type(node).__name__}' is not allowed")
        if isinstance(node, ast.Constant) and (isinstance(node.value, bool)
                                               or not isinstance(node.value, (int, float))):
            self._refuse(f"{node.value!r} is not a number")

    def names(self) -> set[str]:
        """Plain names used (quantities, constants, functions), for the check before any case."""
        used = set()
        attribute_roots = {id(n.value) for n in ast.walk(self.tree) if isinstance(n, ast.Attribute)}
        called = {id(n.func) for n in ast.walk(self.tree) if isinstance(n, ast.Call)}
        for node in ast.walk(self.tree):
            if isinstance(node, ast.Name) and id(node) not in attribute_roots and id(node) not in called:
                used.add(node.id)
        return used

    def evaluate(self, data: dict, quantities: dict) -> float:
        def ev(node):
            if isinstance(node, ast.Expression):
                return ev(node.body)
            if isinstance(node, ast.Constant):
                return node.value
            if isinstance(node, ast.BinOp):
                return _OPERATORS[type(node.op)](ev(node.left), ev(node.right))
            if isinstance(node, ast.UnaryOp):
                return _OPERATORS[type(node.op)](ev(node.operand))
            if isinstance(node, ast.Call):
                return FUNCTIONS[node.func.id](*(ev(a) for a in node.args))
            if isinstance(node, ast.Attribute):
                section, key = _dotted(node).split(".")
                if section not in data:
                    raise ArithmeticError(f"{self.where}: the case has no [{section}] section")
                return data[section][key]
            if isinstance(node, ast.Name):
                if node.id in CONSTANTS:
                    return CONSTANTS[node.id]
                value = quantities.get(node.id)
                if value is None:
                    raise ArithmeticError(f"{self.where}: {node.id} is not defined for this case")
                return value
            raise ArithmeticError(f"cannot evaluate {ast.dump(node)}")

        value = ev(self.tree)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ArithmeticError(f"{self.where} = {self.text} gives {value!r}, not a finite number")
        return value


