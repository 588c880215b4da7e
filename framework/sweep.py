"""Campaigns: parameter sweeps of one base case, serially or over MPI ranks.

``gossamer sweep SWEEP.toml --out DIR`` runs every case of a sweep file;
``mpirun -n K gossamer sweep SWEEP.toml --out DIR`` runs the same campaign on
K ranks. A sweep file (paths relative to it)::

    [sweep]
    base = "morley_chamber.toml"    # the case every combination starts from
    mode = "product"                # or "zip": the i-th values of every list together
    figure = "lift"                 # optional: what `gossamer plot DIR` draws
    [sweep.parameters]              # dotted case keys or normalised targets -> values
    "charge.total" = [0.5e-9, 1.0e-9, 2.0e-9]
    "threads.count" = [1, 2]
    "air.viscosity" = { logspace = [-7, -3, 9] }   # 1e-7 ... 1e-3, 9 values
    "F_l_bar" = { linspace = [0.5, 3.5, 7] }      # -> charge.total = F_l_bar W_s / E0
    [sweep.set]                     # fixed overrides of every case
    "time.t_end" = 1.5
    [sweep.derived]                 # expressions of the case after the overrides
    "time.t_end" = "max(1.5, 8 * tau)"

Value forms: a list, or a table with one of ``values``, ``linspace = [a, b,
n]``, ``logspace = [a, b, n]`` (10^a ... 10^b) or ``geomspace = [a, b, n]``.
Normalised targets (paper, Sec. III A) are turned into the physical key of
each combination after its other overrides: ``F_l_bar`` -> ``charge.total``,
``F_v_bar`` -> ``air.viscosity``, ``YI_bar`` -> ``threads.youngs_modulus``.

Each case runs in ``DIR/cases/<case id>/`` (the run directory of ``gossamer
run``: case.toml, summary.json, history.csv, VTK) plus ``record.json`` (status,
reason, wall time, rank). ``DIR/results.csv`` gets one row per case as it
finishes; ``DIR/campaign.log`` lists every start and end; ``DIR/sweep.json``
describes the campaign and its sessions. Running the same command again
resumes: finished (and failed, unless ``--retry-failed``) cases are skipped,
interrupted ones rerun from the start.

MPI: rank 0 owns the table and hands out cases one at a time to whichever rank
asks (dynamic load balancing, most expensive first). Rank 0 computes cases
too and answers the other ranks between the time steps of its own case (a
``gossamer_step_done`` observer), so ``mpirun -n 2`` keeps both cores busy;
``--dedicated-master`` keeps rank 0 free for large rank counts. Every case
builds its PETSc objects on COMM_SELF of the rank running it.
"""

from __future__ import annotations

import ast
import copy
import fcntl
import itertools
import math
import os
import shutil
import signal
import socket
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from .case import OPEN_TABLES, SCHEMA, Case, case_id, parse_value, read_toml, suggest, validate
from .errors import CaseError, GossamerError
from .hookspecs import hookimpl
from .io.files import to_jsonable, write_json
from .io.results import ResultsTable, flatten_summary
from .vector_width import charged_nodes_of, settle_vector_width

K_E = 8.9875517923e9  # Coulomb constant (N m^2 / C^2)

SWEEP_KEYS = ("base", "mode", "parameters", "set", "derived", "figure", "name", "description")
MODES = ("product", "zip")
RANGE_FORMS = ("values", "linspace", "logspace", "geomspace")
FIGURES = ("lift", "viscous", "stiffness", "gorham", "trajectory", "xy")

# Columns that lead every row of results.csv, then the parameters, then the
# case's input quantities, then every scalar of summary.json.
LEADING = ["case_id", "status", "message", "wall_time", "rank", "host", "finished_at"]
INPUT_COLUMNS = ("n_t", "distribution", "m_s", "Q_t", "mu", "Y", "E0", "W_s", "F_l_bar", "F_v_bar", "YI_bar",
                 "v_charac")


# --------------------------------------------------------------------------
# The paper's normalised quantities (Sec. III A)


def far_field(data: dict, registry=None) -> float | None:
    """E0 of the case's field model (V/m), or None without a [field] section."""
    if "field" not in data:
        return None
    if registry is None:
        from .plugins import build_registry

        registry = build_registry()
    cls = registry.fields.get(data["field"]["model"])
    if cls is None:
        return None
    return float(cls(data["field"]).far_field())


def normalised(data: dict, registry=None, E0: float | None = None) -> dict[str, float | None]:
    """Characteristic and normalised quantities of a resolved case (None where undefined).

    F_l_bar = Q_t E0 / W_s, F_v_bar = mu n_t^2 sqrt(g) l_t^(7/2) / (k_e Q_t^2),
    YI_bar = n_t^2 Y I / (k_e Q_t^2) with I = pi r_t^4 / 4, and the velocity
    scale v_charac = (Q_t E0 - W_s) / (mu l_t n_t) of v_bar = v_t / v_charac.
    """
    spider, threads = data["spider"], data["threads"]
    g = data["gravity"]["g"]
    n, l_t = threads["count"], threads["length"]
    inertia = math.pi * threads["radius"] ** 4 / 4.0
    W_s = spider["mass"] * g
    Q = data["charge"]["total"] if "charge" in data else None
    mu = data["air"]["viscosity"] if "air" in data else None
    if E0 is None:
        E0 = far_field(data, registry)
    out: dict[str, float | None] = dict(
        n_t=n, l_t=l_t, m_s=spider["mass"], g=g, W_s=W_s, I_t=inertia, Y=threads["youngs_modulus"],
        Q_t=Q, mu=mu, E0=E0, F_l_bar=None, F_v_bar=None, YI_bar=None, v_charac=None, tau=None)
    if Q is not None and E0 is not None and W_s > 0:
        out["F_l_bar"] = Q * E0 / W_s
    if Q:
        out["YI_bar"] = n ** 2 * threads["youngs_modulus"] * inertia / (K_E * Q ** 2)
        if mu is not None:
            out["F_v_bar"] = mu * n ** 2 * math.sqrt(g) * l_t ** 3.5 / (K_E * Q ** 2)
    if mu:
        # Relaxation time of the spider's speed: m_s over the drag coefficient mu n_t l_t.
        out["tau"] = spider["mass"] / (mu * n * l_t)
        if Q is not None and E0 is not None:
            out["v_charac"] = (Q * E0 - W_s) / (mu * l_t * n)
    return out


@dataclass(frozen=True)
class Target:
    """A normalised quantity a sweep may prescribe, and the case key that realises it."""

    key: str
    needs: tuple[str, ...]
    doc: str


TARGETS = {
    "F_l_bar": Target("charge.total", ("charge", "field"), "normalised lift Q_t E0 / W_s"),
    "F_v_bar": Target("air.viscosity", ("charge", "air"), "normalised viscous force"),
    "YI_bar": Target("threads.youngs_modulus", ("charge",), "normalised bending stiffness"),
}


def solve_target(name: str, value: float, data: dict, registry) -> float:
    """The value of ``TARGETS[name].key`` that gives the normalised quantity ``value``."""
    q = normalised(data, registry)
    threads = data["threads"]
    n, l_t, g = threads["count"], threads["length"], data["gravity"]["g"]
    if name == "F_l_bar":
        if not q["E0"]:
            raise ArithmeticError("the far field E0 is zero, no charge gives a lift")
        return value * q["W_s"] / q["E0"]
    Q = q["Q_t"]
    if not Q:
        raise ArithmeticError(f"{name} needs a non-zero charge.total")
    if name == "F_v_bar":
        if g <= 0:
            raise ArithmeticError("F_v_bar needs gravity.g > 0")
        return value * K_E * Q ** 2 / (n ** 2 * math.sqrt(g) * l_t ** 3.5)
    return value * K_E * Q ** 2 / (n ** 2 * q["I_t"])


# --------------------------------------------------------------------------
# Expressions of [sweep.derived]

FUNCTIONS = {"min": min, "max": max, "abs": abs, "sqrt": math.sqrt, "exp": math.exp,
             "log": math.log, "log10": math.log10}
CONSTANTS = {"pi": math.pi, "k_e": K_E}
QUANTITIES = ("n_t", "l_t", "m_s", "g", "W_s", "I_t", "Y", "Q_t", "mu", "E0",
              "F_l_bar", "F_v_bar", "YI_bar", "v_charac", "tau")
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


# --------------------------------------------------------------------------
# Sweep files


def check_case_key(dotted: str, source: str, where: str, registry) -> None:
    """Refuse a dotted key that is not a key of the case schema (or of a plugin's table)."""
    parts = dotted.split(".")
    if len(parts) < 2 or not all(parts):
        hint = suggest(dotted, TARGETS)
        fix = hint if hint.startswith("did") else ("write a dotted case key such as \"charge.total\" "
                                                   "or one of the targets " + ", ".join(TARGETS))
        raise CaseError(source, where, f"'{dotted}' is neither a dotted case key section.key nor a "
                        f"normalised target", fix)
    section, key = parts[0], parts[1]
    if section not in SCHEMA:
        raise CaseError(source, where, f"unknown case section [{section}]", suggest(section, SCHEMA))
    if section == "field":
        names = {"model"} | {k for cls in registry.fields.values() for k in cls.parameters}
        if len(parts) != 2 or key not in names:
            raise CaseError(source, where, f"no field model has a parameter '{'.'.join(parts[1:])}'",
                            suggest(key, names))
        return
    if section == "plugins":
        if len(parts) == 2 and key in ("extra", "disable"):
            return
        if key not in registry.forces:
            raise CaseError(source, where, f"no force term '{key}'", suggest(key, registry.forces))
        options = registry.forces[key].options
        if len(parts) != 3 or parts[2] not in options:
            raise CaseError(source, where, f"force term '{key}' has no option '{'.'.join(parts[2:])}'",
                            suggest(parts[-1], options) if options else "this term has no options")
        return
    if (section, key) in OPEN_TABLES:
        return
    if len(parts) != 2 or key not in SCHEMA[section]:
        raise CaseError(source, where, f"unknown key '{'.'.join(parts[1:])}' in [{section}]",
                        suggest(key, SCHEMA[section]))


def set_key(raw: dict, dotted: str, value: Any) -> None:
    parts = dotted.split(".")
    table = raw
    for part in parts[:-1]:
        table = table.setdefault(part, {})
    spec = SCHEMA.get(parts[0], {}).get(parts[1]) if len(parts) == 2 else None
    if spec is not None and spec.kind == "int" and isinstance(value, float) and value.is_integer():
        value = int(value)
    table[parts[-1]] = copy.deepcopy(value)


def expand_values(name: str, spec: Any, source: str) -> list:
    where = f'sweep.parameters."{name}"'
    if isinstance(spec, list):
        values = spec
    elif isinstance(spec, dict):
        forms = [k for k in spec if k in RANGE_FORMS]
        unknown = [k for k in spec if k not in RANGE_FORMS]
        if unknown or len(forms) != 1:
            bad = unknown[0] if unknown else ", ".join(forms) or "(none)"
            raise CaseError(source, where, f"a value table needs exactly one of {', '.join(RANGE_FORMS)}"
                            f" (got {bad})", "write for example { linspace = [0.5e-9, 5e-9, 10] }")
        form = forms[0]
        args = spec[form]
        if form == "values":
            if not isinstance(args, list):
                raise CaseError(source, where, "values must be a list", "write values = [1, 2, 4]")
            values = args
        else:
            if (not isinstance(args, list) or len(args) != 3
                    or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args)
                    or not isinstance(args[2], int) or args[2] < 1):
                raise CaseError(source, where, f"{form} takes [start, stop, count] with an integer count >= 1",
                                f"write for example {form} = [1, 10, 5]")
            a, b, n = float(args[0]), float(args[1]), args[2]
            steps = [i / (n - 1) if n > 1 else 0.0 for i in range(n)]
            if form == "linspace":
                values = [a + (b - a) * s for s in steps]
            elif form == "logspace":
                values = [10.0 ** (a + (b - a) * s) for s in steps]
            else:
                if a == 0 or b == 0 or (a > 0) != (b > 0):
                    raise CaseError(source, where, "geomspace needs two non-zero ends of the same sign",
                                    "use ends such as [1e-7, 1e-3] or [-10e-9, -200e-9]")
                values = [math.copysign(abs(a) * (abs(b) / abs(a)) ** s, a) for s in steps]
            if n > 1:
                values[-1] = b if form != "logspace" else 10.0 ** b  # exact ends
            values[0] = a if form != "logspace" else 10.0 ** a
    else:
        raise CaseError(source, where, f"expected a list of values or a range table, got {spec!r}",
                        'write for example "charge.total" = [1e-9, 2e-9] or { linspace = [1e-9, 5e-9, 5] }')
    if not values:
        raise CaseError(source, where, "the list of values is empty", "give at least one value")
    return list(values)


@dataclass
class Task:
    """One case of a campaign, as sent to the rank that runs it."""

    index: int
    case_id: str
    params: dict[str, Any]
    data: dict[str, Any] | None
    error: str | None
    source: str
    base_dir: str
    cost: float = 1.0
    inputs: dict[str, Any] = field(default_factory=dict)


@dataclass
class Plan:
    """An expanded sweep file: the tasks in file order and what describes them."""

    sweep_file: Path
    base_file: Path
    mode: str
    figure: str | None
    columns: list[str]
    tasks: list[Task]
    duplicates: int = 0
    description: str = ""


def estimate_cost(data: dict) -> float:
    """Relative cost of a case (steps x unknowns, charged pairs), to start expensive ones first."""
    t, time_ = data["threads"], data["time"]
    n_nodes = t["count"] * t["nodes"]
    charged = n_nodes if data.get("charge", {}).get("distribution", "tip") != "tip" else t["count"]
    steps = 40 + time_["t_end"] / min(time_["dt_max"], time_["t_end"])
    return steps * (n_nodes + charged ** 2 / 40.0)


def load_sweep(path: str | Path, overrides: list[str] = (), registry=None) -> Plan:
    """Read and expand a sweep file; every structural mistake raises one CaseError, nothing is written."""
    path = Path(path)
    source = str(path)
    raw = read_toml(path)
    if registry is None:
        from .plugins import build_registry

        registry = build_registry()
    for top in raw:
        if top != "sweep":
            raise CaseError(source, top, f"unknown table [{top}] in a sweep file",
                            "put everything under [sweep] ([sweep.parameters], [sweep.set], [sweep.derived])")
    sweep = raw.get("sweep")
    if not isinstance(sweep, dict):
        raise CaseError(source, "sweep", "a sweep file needs a [sweep] table",
                        'start it with [sweep] and base = "case.toml"')
    for key in sweep:
        if key not in SWEEP_KEYS:
            raise CaseError(source, f"sweep.{key}", f"unknown key '{key}' in [sweep]", suggest(key, SWEEP_KEYS))
    if not isinstance(sweep.get("base"), str):
        raise CaseError(source, "sweep.base", "the sweep names no base case",
                        'add base = "morley_chamber.toml" (relative to the sweep file)')
    base_file = (path.parent / sweep["base"]).resolve()
    if not base_file.exists():
        raise CaseError(source, "sweep.base", f"the base case {base_file} does not exist",
                        "give the path of a case file relative to the sweep file")
    mode = sweep.get("mode", "product")
    if mode not in MODES:
        raise CaseError(source, "sweep.mode", f"unknown mode '{mode}'",
                        suggest(str(mode), MODES).replace("valid keys", "choose one of"))
    figure = sweep.get("figure")
    if figure is not None and figure not in FIGURES:
        raise CaseError(source, "sweep.figure", f"unknown figure '{figure}'",
                        suggest(str(figure), FIGURES).replace("valid keys", "choose one of"))
    tables = {}
    for name in ("parameters", "set", "derived"):
        table = sweep.get(name, {})
        if not isinstance(table, dict):
            raise CaseError(source, f"sweep.{name}", f"[sweep.{name}] must be a table",
                            f'write [sweep.{name}] followed by "section.key" = ... lines')
        tables[name] = dict(table)
    parameters, fixed, derived_text = tables["parameters"], tables["set"], tables["derived"]
    for assignment in overrides:
        if "=" not in assignment:
            raise CaseError("--set", assignment, "an override needs the form section.key=value",
                            "write for example --set time.t_end=0.5")
        key, text = assignment.split("=", 1)
        fixed[key.strip()] = parse_value(text.strip())
        derived_text.pop(key.strip(), None)  # the command line beats [sweep.derived] too

    def check(key, where):
        if key not in TARGETS:
            check_case_key(key, source, where, registry)

    for key in parameters:
        check(key, f'sweep.parameters."{key}"')
    for key in fixed:
        check(key, f'sweep.set."{key}"')
    derived = {}
    for key, text in derived_text.items():
        where = f'sweep.derived."{key}"'
        if key in TARGETS:
            raise CaseError(source, where, "a derived value must be a case key",
                            f"derive {TARGETS[key].key} instead of {key}")
        check_case_key(key, source, where, registry)
        if key in parameters:
            raise CaseError(source, where, f"'{key}' is both a parameter and derived",
                            "keep it in one of [sweep.parameters] and [sweep.derived]")
        expression = Expression(text, source, where)
        unknown = expression.names() - set(QUANTITIES) - set(CONSTANTS)
        if unknown:
            expression._refuse(f"unknown name '{sorted(unknown)[0]}'")
        derived[key] = expression
    assigned = {**fixed, **parameters}
    for name, target in TARGETS.items():
        if name in assigned:
            where = f'sweep.parameters."{name}"' if name in parameters else f'sweep.set."{name}"'
            if target.key in assigned or target.key in derived:
                raise CaseError(source, where, f"{name} and {target.key} are both given",
                                f"give either {name} (it sets {target.key}) or {target.key}")
    values = {name: expand_values(name, spec, source) for name, spec in parameters.items()}
    for name, vals in values.items():
        if name in TARGETS and not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            raise CaseError(source, f'sweep.parameters."{name}"', f"{name} takes numbers",
                            "give numbers (or a linspace/logspace table)")
    names = list(values)
    if mode == "zip" and names:
        lengths = {name: len(v) for name, v in values.items()}
        if len(set(lengths.values())) > 1:
            listing = ", ".join(f"{k}: {n}" for k, n in lengths.items())
            raise CaseError(source, "sweep.mode", f"zip needs lists of one length, got {listing}",
                            'give every parameter the same number of values, or use mode = "product"')
        combos = list(zip(*(values[n] for n in names)))
    else:
        combos = list(itertools.product(*(values[n] for n in names)))

    base_raw = read_toml(base_file)
    start = copy.deepcopy(base_raw)
    for key, value in fixed.items():
        if key not in TARGETS:
            set_key(start, key, value)
    validate(copy.deepcopy(start), str(base_file))  # a broken base refuses the whole sweep
    for name, target in TARGETS.items():
        if name in assigned:
            missing = [s for s in target.needs if s not in start]
            if missing:
                raise CaseError(source, f"sweep.parameters.\"{name}\"",
                                f"{name} ({target.doc}) needs a [{missing[0]}] section in the base case "
                                f"{base_file.name}", f"add [{missing[0]}] to the base case or drop {name}")

    columns = list(names)
    for name in TARGETS:
        if name in assigned and TARGETS[name].key not in columns:
            columns.append(TARGETS[name].key)
    columns.extend(k for k in derived if k not in columns)

    tasks, seen, duplicates = [], set(), 0
    for index, combo in enumerate(combos):
        assignment = {**fixed, **dict(zip(names, combo))}
        params = dict(zip(names, combo))
        label = ", ".join(f"{k}={v!r}" for k, v in params.items()) or "base"
        case_source = f"{source} (case {index + 1}: {label})"
        raw_case = copy.deepcopy(base_raw)
        for key, value in assignment.items():
            if key not in TARGETS:
                set_key(raw_case, key, value)
        error, data, inputs = None, None, {}
        try:
            data = validate(copy.deepcopy(raw_case), case_source)
            for name in TARGETS:
                if name in assignment:
                    value = solve_target(name, float(assignment[name]), data, registry)
                    set_key(raw_case, TARGETS[name].key, value)
                    params[TARGETS[name].key] = value
                    data = validate(copy.deepcopy(raw_case), case_source)
            for key, expression in derived.items():
                value = expression.evaluate(data, normalised(data, registry))
                set_key(raw_case, key, value)
                params[key] = value
                data = validate(copy.deepcopy(raw_case), case_source)
            q = normalised(data, registry)
            q["distribution"] = data["charge"]["distribution"] if "charge" in data else None
            inputs = {k: q[k] for k in INPUT_COLUMNS if q.get(k) is not None}
        except CaseError as problem:
            error, data = str(problem), None
        except (ArithmeticError, ValueError, TypeError, OverflowError) as problem:
            error, data = f"{case_source}: {problem}", None
        ident = case_id(data) if data is not None else case_id(raw_case)
        if ident in seen:
            duplicates += 1
            continue
        seen.add(ident)
        cost = estimate_cost(data) if data is not None else 0.0
        tasks.append(Task(index, ident, params, data, error, case_source, str(base_file.parent), cost, inputs))
    return Plan(path.resolve(), base_file, mode, figure, columns, tasks, duplicates,
                str(sweep.get("description", sweep.get("name", ""))))


def parse_where(items: list[str]) -> list[tuple[str, list[Any]]]:
    filters = []
    for item in items or []:
        if "=" not in item:
            raise CaseError("--where", item, "a filter needs the form key=value[,value...]",
                            "write for example --where threads.count=1,2")
        key, text = item.split("=", 1)
        filters.append((key.strip(), [parse_value(v.strip()) for v in text.split(",")]))
    return filters


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=0.0) or a == b
    return a == b


def select(plan: Plan, filters) -> list[Task]:
    chosen = []
    for key, allowed in filters:
        if key not in plan.columns:
            raise CaseError("--where", key, f"'{key}' is not a parameter of this sweep",
                            "filter on one of " + ", ".join(plan.columns))
    for task in plan.tasks:
        if all(any(_same(task.params.get(k), v) for v in allowed) for k, allowed in filters):
            chosen.append(task)
    return chosen


# --------------------------------------------------------------------------
# Running one case


def read_json(path: Path) -> dict | None:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


class CampaignAbort(BaseException):
    """The campaign itself broke (not the case rank 0 was running): not to be caught as a case failure."""


class _Service:
    """Observer that lets rank 0 answer the other ranks between the steps of its own case."""

    def __init__(self, callback):
        self.callback = callback

    @hookimpl
    def gossamer_step_done(self, event):
        try:
            self.callback()
        except Exception as error:
            raise CampaignAbort(f"rank 0 could not serve the other ranks: {type(error).__name__}: {error}") \
                from error


def now_iso() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def run_task(task: Task, out: Path, rank: int = 0, service=None) -> dict:
    """Run one case in out/cases/<id>/ and return its record and summary (never raises for the case)."""
    from .simulation import Simulation

    case_dir = out / "cases" / task.case_id
    previous = read_json(case_dir / "record.json") or {}
    if case_dir.exists():
        shutil.rmtree(case_dir)  # an interrupted or retried case starts from scratch
    case_dir.mkdir(parents=True)
    record = {"case_id": task.case_id, "status": "running", "message": "", "params": task.params,
              "rank": rank, "host": socket.gethostname(), "pid": os.getpid(),
              "attempt": int(previous.get("attempt", 0)) + 1, "started": time.time(),
              "started_at": now_iso()}
    write_json(case_dir / "record.json", record)
    wall0 = time.perf_counter()
    summary: dict = {}
    status, message = "failed", ""
    try:
        if task.error is not None:
            message = task.error
        else:
            manager = None
            if service is not None:
                from .plugins import plugin_manager

                manager = plugin_manager(extra_plugins=[_Service(service)])
            case = Case(copy.deepcopy(task.data), task.source, Path(task.base_dir))
            summary = Simulation(case, case_dir, manager=manager, echo=False).run()
            status, message = summary.get("status", "failed"), summary.get("message", "")
    except GossamerError as error:
        message = str(error)
    except Exception as error:  # a broken case must not stop the campaign
        message = f"{type(error).__name__}: {error}"
        (case_dir / "error.txt").write_text(traceback.format_exc())
    record.update(status=status, message=" ".join(str(message).split()),
                  wall_time=time.perf_counter() - wall0, finished=time.time(), finished_at=now_iso())
    write_json(case_dir / "record.json", record)
    return {"case_id": task.case_id, "record": record, "summary": to_jsonable(summary)}


def make_row(task: Task, record: dict, summary: dict) -> dict:
    """One row of results.csv: leading columns, parameters, inputs, every scalar of the summary."""
    row = {"case_id": task.case_id, "status": record.get("status", "failed"),
           "message": record.get("message", ""), "wall_time": record.get("wall_time"),
           "rank": record.get("rank"), "host": record.get("host"), "finished_at": record.get("finished_at")}
    row.update(task.params)
    row.update(task.inputs)
    for key, value in flatten_summary(summary or {}).items():
        if key in ("status", "message", "case_id"):
            continue
        name = "sim_wall_time" if key == "wall_time" else key
        if name in row:
            if _same(row[name], value) or (row[name] is None and value is None):
                continue  # the summary repeats an input quantity (E0, F_l_bar, ...)
            name = "summary." + key
        row[name] = value
    return row


# --------------------------------------------------------------------------
# The campaign

TAG_READY, TAG_DONE, TAG_TASK, TAG_STOP = 11, 12, 13, 14


def _hms(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class Campaign:
    """Rank 0 of a sweep: resume, hand out cases, collect rows, report progress."""

    def __init__(self, plan: Plan, tasks: list[Task], out: Path, comm=None, retry_failed=False,
                 dedicated_master=False, echo=True, stop_after: float | None = None):
        self.plan, self.tasks, self.out = plan, tasks, Path(out)
        self.stop_after = stop_after
        self.comm = comm
        self.size = comm.Get_size() if comm is not None else 1
        self.master_works = self.size == 1 or not dedicated_master
        self.retry_failed, self.echo = retry_failed, echo
        self.by_id = {t.case_id: t for t in tasks}
        self.pending: deque[Task] = deque()
        self.running: dict[int, Task] = {}
        self.done = self.failed = self.skipped = self.ran = 0
        self.walls: list[tuple[float, float]] = []  # (cost, wall) of the cases run now
        self.workers = set(range(1, self.size))
        self.ready: set[int] = set()
        self.last_service = 0.0
        self.last_print = 0.0
        self.where: list[str] = []

    # -- output ----------------------------------------------------------
    def say(self, text: str) -> None:
        if self.echo:
            print(f"sweep: {text}", file=sys.stderr, flush=True)

    def log(self, text: str) -> None:
        with open(self.out / "campaign.log", "a") as handle:
            handle.write(f"{now_iso()} {text}\n")

    def progress(self, last: str = "") -> None:
        total = len(self.tasks)
        elapsed = time.perf_counter() - self.wall0
        left = "?"
        if self.walls:
            rate = sum(w for _, w in self.walls) / max(sum(c for c, _ in self.walls), 1e-300)
            remaining = sum(t.cost for t in self.pending) + 0.5 * sum(t.cost for t in self.running.values())
            ranks = self.size if self.master_works else max(self.size - 1, 1)
            left = "~" + _hms(rate * remaining / ranks)
        elif not self.pending and not self.running:
            left = "0s"
        self.last_print = time.perf_counter()
        self.say(f"{last}[{self.done + self.failed}/{total}] done {self.done}, failed {self.failed}, "
                 f"running {len(self.running)}, waiting {len(self.pending)}; "
                 f"elapsed {_hms(elapsed)}, left {left}")

    # -- resume ------------------------------------------------------------
    def classify(self) -> None:
        """Skip finished (and failed) cases, give them a row if they lack one; queue the rest."""
        todo = []
        for task in self.tasks:
            case_dir = self.out / "cases" / task.case_id
            summary = read_json(case_dir / "summary.json")
            record = read_json(case_dir / "record.json") or {}
            finished = summary is not None and summary.get("status") == "finished"
            failed = (not finished) and ((summary is not None and summary.get("status") == "failed")
                                         or record.get("status") == "failed")
            if finished or (failed and not self.retry_failed):
                if not record or record.get("status") == "running":
                    record = {**record, "status": summary.get("status"), "message": summary.get("message", ""),
                              "wall_time": summary.get("wall_time")}
                row = self.table.get(task.case_id)
                if row is None or row.get("status") != record.get("status"):
                    self.table.add(make_row(task, record, summary or {}))
                self.skipped += 1
                if finished:
                    self.done += 1
                else:
                    self.failed += 1
                continue
            if task.case_id in self.table:
                self.table.drop(task.case_id)  # a row without its run directory: run it again
            if case_dir.exists():
                self.log(f"rerun {task.case_id} (interrupted or retried)")
            todo.append(task)
        todo.sort(key=lambda t: -t.cost)  # expensive first: the tail of the campaign stays short
        self.pending.extend(todo)

    # -- bookkeeping -----------------------------------------------------
    def started(self, task: Task, rank: int) -> None:
        self.running[rank] = task
        self.log(f"start {task.case_id} rank {rank}")

    def finished(self, result: dict, rank: int) -> None:
        task = self.running.pop(rank)
        record, summary = result["record"], result["summary"]
        self.table.add(make_row(task, record, summary))
        status = record["status"]
        self.log(f"end {task.case_id} {status} rank {rank} wall {record['wall_time']:.3f}")
        self.ran += 1
        if status == "finished":
            self.done += 1
        else:
            self.failed += 1
        self.walls.append((task.cost, record["wall_time"]))
        label = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                          for k, v in task.params.items())
        why = f" ({record['message'][:120]})" if status != "finished" else ""
        self.progress(f"{task.case_id} {status} in {record['wall_time']:.1f} s on rank {rank} "
                      f"[{label}]{why}\n       ")

    def accepting(self) -> bool:
        """False once --stop-after has passed: running cases end, no new one starts."""
        return self.stop_after is None or time.perf_counter() - self.wall0 < self.stop_after

    # -- MPI ---------------------------------------------------------------
    def give(self, rank: int) -> None:
        if self.pending and self.accepting():
            task = self.pending.popleft()
            self.started(task, rank)
            self.comm.send(task, dest=rank, tag=TAG_TASK)
        else:
            self.comm.send(None, dest=rank, tag=TAG_STOP)
            self.workers.discard(rank)

    def service(self, force: bool = False) -> None:
        """Answer every waiting message of the other ranks (rank 0 only, never blocks)."""
        if self.comm is None or self.size == 1:
            return
        now = time.perf_counter()
        if not force and now - self.last_service < 0.01:
            return
        self.last_service = now
        from mpi4py import MPI

        status = MPI.Status()
        while self.comm.Iprobe(source=MPI.ANY_SOURCE, tag=MPI.ANY_TAG, status=status):
            source, tag = status.Get_source(), status.Get_tag()
            message = self.comm.recv(source=source, tag=tag)
            if tag == TAG_DONE:
                self.finished(message, source)
            self.ready.add(source)
            if tag in (TAG_READY, TAG_DONE):
                self.give(source)
        if now - self.last_print > 60.0:
            self.progress()

    # -- the whole campaign ------------------------------------------------
    def run(self) -> dict:
        out = self.out
        out.mkdir(parents=True, exist_ok=True)
        lock = open(out / ".sweep.lock", "w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            raise CaseError(str(out), "", "another sweep is running in this directory",
                            "wait for it to end, or give another --out") from None
        self.wall0 = self.last_print = time.perf_counter()
        started_at = now_iso()
        interrupted = True

        def terminate(signum, frame):  # a job's time limit: leave through the finally below
            raise SystemExit(128 + signum)

        previous = signal.signal(signal.SIGTERM, terminate)
        try:
            self.table = ResultsTable(out / "results.csv", LEADING)
            if not self.table.path.exists():
                self.table.rewrite()  # the header, so that the table exists from the start
            self.write_manifest(None)
            self.classify()
            total = len(self.tasks)
            how = (f"{self.size} ranks" + ("" if self.master_works else " (rank 0 only coordinates)")
                   if self.size > 1 else "1 process (serial)")
            self.say(f"{self.plan.sweep_file.name}: {total} cases -> {out}; {self.skipped} done earlier "
                     f"({self.failed} failed), {len(self.pending)} to run on {how}"
                     + (f"; {self.plan.duplicates} duplicate combinations merged" if self.plan.duplicates else ""))
            self.log(f"session start: {len(self.pending)} to run, {self.skipped} skipped, {self.size} ranks")
            # Give every rank its first case before rank 0 starts one of its own (building a
            # large case can take seconds, during which rank 0 answers nobody).
            wait_until = time.perf_counter() + 10.0
            while len(self.ready) < self.size - 1 and self.pending and time.perf_counter() < wait_until:
                self.service(force=True)
                time.sleep(0.002)
            while self.master_works and self.pending and self.accepting():
                self.service(force=True)
                if not self.pending or not self.accepting():
                    break
                task = self.pending.popleft()
                self.started(task, 0)
                result = run_task(task, out, 0, self.service if self.size > 1 else None)
                self.finished(result, 0)
            while self.workers:
                self.service(force=True)
                time.sleep(0.01)
            interrupted = False
        finally:
            wall = time.perf_counter() - self.wall0
            session = {"started_at": started_at, "wall_time": wall, "ranks": self.size,
                       "master_works": self.master_works, "ran": self.ran, "skipped": self.skipped,
                       "finished": self.done, "failed": self.failed, "left": len(self.pending),
                       "interrupted": interrupted, "where": self.where}
            if hasattr(self, "table"):
                self.write_manifest(session)
                state = "interrupted" if interrupted else (f"stopped, {len(self.pending)} left"
                                                           if self.pending else "complete")
                self.log(f"session end: wall {wall:.1f} s, ran {self.ran}, {state}")
            signal.signal(signal.SIGTERM, previous)
            fcntl.flock(lock, fcntl.LOCK_UN)
            lock.close()
        if self.pending:
            self.say(f"stopped after {_hms(wall)} (--stop-after): {len(self.pending)} cases left; "
                     f"run the same command again to continue")
        self.say(f"campaign {'complete' if not self.pending else 'session over'} in {_hms(wall)} ({wall:.1f} s) "
                 f"on {self.size} rank(s): {self.done} finished, {self.failed} failed, {self.ran} run now "
                 f"-> {out / 'results.csv'}")
        return {"cases": len(self.tasks), "finished": self.done, "failed": self.failed, "ran": self.ran,
                "skipped": self.skipped, "left": len(self.pending), "wall_time": wall, "ranks": self.size}

    def write_manifest(self, session: dict | None) -> None:
        path = self.out / "sweep.json"
        manifest = read_json(path) or {}
        sessions = manifest.get("sessions", [])
        if session is not None:
            sessions.append(session)
        shutil.copyfile(self.plan.sweep_file, self.out / "sweep.toml")
        manifest.update({
            "sweep_file": str(self.plan.sweep_file), "base": str(self.plan.base_file), "mode": self.plan.mode,
            "figure": self.plan.figure, "description": self.plan.description, "columns": self.plan.columns,
            "cases": sorted(set(manifest.get("cases", [])) | {t.case_id for t in self.tasks}),
            "sessions": sessions,
        })
        write_json(path, manifest)


def worker(comm, out: Path) -> None:
    """A rank other than 0: ask for a case, run it, send its record, until told to stop."""
    from mpi4py import MPI

    rank = comm.Get_rank()
    comm.send({"host": socket.gethostname()}, dest=0, tag=TAG_READY)
    status = MPI.Status()
    while True:
        while not comm.Iprobe(source=0, tag=MPI.ANY_TAG, status=status):
            time.sleep(0.002)  # do not spin a core that a case could use
        task = comm.recv(source=0, tag=status.Get_tag())
        if status.Get_tag() == TAG_STOP:
            return
        comm.send(run_task(task, out, rank), dest=0, tag=TAG_DONE)


def most_charged_nodes(tasks: list[Task]) -> int:
    """The most charged nodes of any case among ``tasks`` (their scenes built without a field: numpy only).

    A case whose scene cannot be built counts none here; it fails in its own run, and the campaign goes on.
    """
    most = 0
    for task in tasks:
        if task.data is None:
            continue
        try:
            most = max(most, charged_nodes_of(Case(copy.deepcopy(task.data), task.source, Path(task.base_dir))))
        except Exception:  # its own run reports why, as a failed case
            continue
    return most


def run_sweep(sweep_file, out, overrides=(), where=(), retry_failed=False, dedicated_master=False,
              echo=True, comm=None, stop_after: float | None = None) -> dict:
    """Run (or resume) a campaign on every rank of ``comm`` (COMM_WORLD by default).

    Returns the campaign statistics on rank 0 and ``{"worker": True}`` on the others.
    """
    from .petsc_init import init_petsc

    init_petsc()
    from mpi4py import MPI

    comm = comm or MPI.COMM_WORLD
    out = Path(out)
    if comm.Get_rank() != 0:
        error, charged = comm.bcast(None, root=0)
        if error is not None:
            return {"worker": True, "refused": error}
        settle_vector_width(charged)
        worker(comm, out)
        return {"worker": True}
    error, charged = None, 0
    try:
        plan = load_sweep(sweep_file, list(overrides))
        tasks = select(plan, parse_where(list(where)))
        if not tasks:
            raise CaseError(str(sweep_file), "--where", "no case of the sweep matches the filters",
                            "check the values given to --where")
        charged = most_charged_nodes(tasks)
        settle_vector_width(charged)  # every rank the same width, before any case's kernels are imported
    except GossamerError as problem:
        error = problem
    if comm.Get_size() > 1:
        comm.bcast((None if error is None else str(error), charged), root=0)
    if error is not None:
        raise error
    campaign = Campaign(plan, tasks, out, comm if comm.Get_size() > 1 else None, retry_failed,
                        dedicated_master, echo, stop_after)
    campaign.where = list(where)
    return campaign.run()


def list_cases(sweep_file, out, overrides=(), where=()) -> list[dict]:
    """The cases of a sweep and their state in ``out`` (nothing is written)."""
    plan = load_sweep(sweep_file, list(overrides))
    rows = []
    for task in select(plan, parse_where(list(where))):
        case_dir = Path(out) / "cases" / task.case_id if out else None
        state = "new"
        if task.error:
            state = "invalid"
        if case_dir is not None and case_dir.exists():
            summary = read_json(case_dir / "summary.json")
            record = read_json(case_dir / "record.json") or {}
            state = (summary or {}).get("status") or record.get("status") or "interrupted"
            if state == "running":
                state = "interrupted"
        rows.append({"index": task.index, "case_id": task.case_id, "state": state, "params": task.params,
                     "error": task.error})
    return rows


# --------------------------------------------------------------------------
# Command line


def cmd_sweep(args) -> int:
    if args.list:
        for row in list_cases(args.sweep, args.out, args.set or [], args.where or []):
            label = ", ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                              for k, v in row["params"].items())
            print(f"{row['index'] + 1:4d} {row['case_id']} {row['state']:11s} {label}")
        return 0
    if not args.out:
        raise CaseError("--out", "", "a sweep needs a campaign directory", "add --out DIR")
    stats = run_sweep(args.sweep, args.out, args.set or [], args.where or [], args.retry_failed,
                      args.dedicated_master, echo=not args.quiet, stop_after=args.stop_after)
    if stats.get("worker"):
        return 2 if stats.get("refused") else 0
    if stats["left"]:
        return 3
    return 0 if stats["failed"] == 0 else 1


def add_command(sub) -> None:
    p = sub.add_parser("sweep", help="run a campaign of cases (serially, or over MPI ranks with mpirun)",
                       description="Run every case of a sweep file; under mpirun the cases are spread "
                                   "over the ranks. Running it again resumes the campaign.")
    p.add_argument("sweep", help="sweep file (TOML with a [sweep] table)")
    p.add_argument("--out", help="campaign directory (results.csv, cases/<id>/, campaign.log)")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a case key of every case (repeatable; beats [sweep.set] and [sweep.derived], "
                        "not [sweep.parameters])")
    p.add_argument("--where", action="append", metavar="KEY=V1[,V2...]",
                   help="run only the cases whose parameter KEY has one of these values (repeatable)")
    p.add_argument("--retry-failed", action="store_true", help="run failed cases again instead of skipping them")
    p.add_argument("--dedicated-master", action="store_true",
                   help="under mpirun, rank 0 only coordinates (for many ranks) instead of computing too")
    p.add_argument("--stop-after", type=float, metavar="SECONDS",
                   help="start no new case after this wall time (end before a job's time limit; exit status 3 "
                        "while cases are left)")
    p.add_argument("--list", action="store_true", help="list the cases and their state; run nothing")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=cmd_sweep)
