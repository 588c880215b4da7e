"""Sweep files: reading, checking and expanding a ``[sweep]`` table into the tasks of a campaign.

Every structural mistake raises one ``CaseError`` naming the file, the key and the fix; nothing is written.
"""

from __future__ import annotations

import copy
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gossamer.apps.sweep.expressions import CONSTANTS, QUANTITIES, Expression
from gossamer.core.case import OPEN_TABLES, SCHEMA, case_id, parse_value, read_toml, set_dotted, suggest, validate
from gossamer.core.constants import coulomb_constant, normalised_quantities
from gossamer.core.errors import CaseError

SWEEP_KEYS = ("base", "mode", "parameters", "set", "derived", "figure", "name", "description")
MODES = ("product", "zip")
RANGE_FORMS = ("values", "linspace", "logspace", "geomspace")
FIGURES = ("lift", "viscous", "stiffness", "gorham", "trajectory", "xy")

# Columns that lead every row of results.csv, then the parameters, then the
# case's input quantities, then every scalar of summary.json.
LEADING = ["case_id", "status", "message", "wall_time", "rank", "host", "finished_at"]
INPUT_COLUMNS = ("n_t", "distribution", "m_s", "Q_t", "mu", "Y", "E0", "W_s", "F_l_bar", "F_v_bar", "YI_bar",
                 "v_charac")



def far_field(data: dict, registry=None) -> float | None:
    """E0 of the case's field model (V/m), or None without a [field] section."""
    if "field" not in data:
        return None
    if registry is None:
        from gossamer.core.registry import build_registry

        registry = build_registry()
    cls = registry.fields.get(data["field"]["model"])
    if cls is None:
        return None
    return float(cls(data["field"]).far_field())


def normalised(data: dict, registry=None) -> dict[str, float | None]:
    """The characteristic and normalised quantities of a resolved case (``gossamer.core.constants``)."""
    return normalised_quantities(data, far_field(data, registry))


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
        return value * coulomb_constant(data) * Q ** 2 / (n ** 2 * math.sqrt(g) * l_t ** 3.5)
    return value * coulomb_constant(data) * Q ** 2 / (n ** 2 * q["I_t"])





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
        from gossamer.core.registry import build_registry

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
            set_dotted(start, key, value)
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
                set_dotted(raw_case, key, value)
        error, data, inputs = None, None, {}
        try:
            data = validate(copy.deepcopy(raw_case), case_source)
            for name in TARGETS:
                if name in assignment:
                    value = solve_target(name, float(assignment[name]), data, registry)
                    set_dotted(raw_case, TARGETS[name].key, value)
                    params[TARGETS[name].key] = value
                    data = validate(copy.deepcopy(raw_case), case_source)
            for key, expression in derived.items():
                value = expression.evaluate(data, normalised(data, registry))
                set_dotted(raw_case, key, value)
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


def same(a, b) -> bool:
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
        if all(any(same(task.params.get(k), v) for v in allowed) for k, allowed in filters):
            chosen.append(task)
    return chosen


