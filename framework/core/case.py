"""Case files: TOML loading, the schema with units and defaults, validation, case id.

A case is a TOML file of sections. ``[spider]``, ``[threads]``, ``[gravity]``,
``[time]``, ``[solver]`` and ``[output]`` always exist (missing keys take the
paper's values). ``[charge]``, ``[air]`` and ``[field]`` switch physics on by
being present: a case without ``[air]`` has no drag. Units are SI throughout.
"""

from __future__ import annotations

import copy
import difflib
import hashlib
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from gossamer.core.errors import CaseError


@dataclass(frozen=True)
class Key:
    """One case key: its type, default, unit and a check of its value."""

    kind: str  # "float", "int", "str", "bool", "vector", "ints", "strs"
    default: Any
    unit: str
    doc: str
    check: Callable[[Any], str | None] | None = None
    choices: tuple[str, ...] = ()
    plausible: tuple[float, float] | None = None  # |value| outside it is a unit slip, not physics
    auto: bool = False  # "auto" (the default) lets the run choose from its scene (gossamer.drivers.settings)


def positive(value):
    return None if value > 0 else "must be > 0"


def non_negative(value):
    return None if value >= 0 else "must be >= 0"


def at_least(limit):
    def check(value):
        return None if value >= limit else f"must be >= {limit}"
    return check


def in_range(low, high):
    def check(value):
        return None if low <= value <= high else f"must lie in [{low}, {high}]"
    return check


def unit_vector(value):
    norm = math.sqrt(sum(v * v for v in value))
    return None if norm > 0 else "must be a non-zero vector"


SCHEMA: dict[str, dict[str, Key]] = {
    "spider": {
        "mass": Key("float", 1.0e-6, "kg", "spider body mass m_s", positive, plausible=(1e-9, 1e-2)),
        "radius": Key("float", 1.0e-3, "m", "radius r_s of the spherical body (Stokes drag)", positive,
                      plausible=(1e-6, 0.1)),
        "charge": Key("float", 3.0e-12, "C", "signed body charge Q_s (lift; Coulomb only if switched in)",
                      plausible=(0.0, 1e-5)),
        "position": Key("vector", [0.0, 0.0, 0.0], "m", "initial position of the spider node"),
    },
    "threads": {
        "count": Key("int", 2, "-", "number of threads n_t", at_least(1)),
        "length": Key("float", 0.5, "m", "length l_t of each thread", positive, plausible=(1e-4, 1e4)),
        "nodes": Key("int", 100, "-", "nodes per thread N_t (= edges per thread)", at_least(2)),
        "radius": Key("float", 300e-9, "m", "cross-section radius r_t", positive, plausible=(1e-9, 1e-2)),
        "density": Key("float", 1200.0, "kg/m^3", "silk density rho_t", positive, plausible=(10.0, 1e5)),
        "youngs_modulus": Key("float", 20e9, "Pa", "Young's modulus Y", positive, plausible=(1e4, 1e14)),
        "poisson_ratio": Key("float", 0.5, "-", "Poisson ratio, gives G = Y/(2(1+nu))", in_range(-0.99, 0.5)),
        "shear_modulus": Key("float", 0.0, "Pa", "shear modulus G; 0 means from Y and the Poisson ratio", non_negative),
        "spacing": Key("float", 100e-6, "m", "initial distance between neighbouring threads", positive),
        "direction": Key("vector", [0.0, 0.0, 1.0], "-", "initial direction of the straight threads", unit_vector),
    },
    "charge": {
        "total": Key("float", 2.5e-9, "C", "signed charge Q_t of all threads together, split equally",
                     plausible=(0.0, 1e-4)),
        "distribution": Key("str", "tip", "-", "where a thread's charge sits: tip (on the tip node), uniform "
                            "(a uniform line density: each node its Voronoi cell's share), equal (the paper's "
                            "literal equal share per node, tip included; does not converge in N_t)", None,
                            ("tip", "uniform", "equal")),
        "spider_in_coulomb": Key("bool", False, "-", "let the spider charge Q_s take part in Coulomb repulsion"),
    },
    "air": {
        "viscosity": Key("float", 18.37e-6, "Pa s", "dynamic viscosity mu of air", positive,
                         plausible=(1e-10, 1.0)),
        "velocity": Key("vector", [0.0, 0.0, 0.0], "m/s", "uniform background air velocity (wind, updraft)"),
        "hydrodynamics": Key("str", "rft", "-", "drag model: rft (local Resistive Force Theory, the paper's) or "
                             "slender_body (Lighthill's slender-body theory with the interactions along and "
                             "between the threads and the spider, docs/hydrodynamics.md)", None,
                             ("rft", "slender_body")),
    },
    "field": {
        "model": Key("str", "morley", "-", "registered field model (see `gossamer plugins`)"),
    },
    "gravity": {
        "g": Key("float", 9.81, "m/s^2", "gravitational acceleration, pointing along -z", non_negative,
                 plausible=(0.0, 1e3)),
    },
    "time": {
        "t_end": Key("float", 1.0, "s", "simulated time", positive),
        "dt_initial": Key("float", "auto", "s", "first time step; auto: from the start's Coulomb stiffness where "
                          "the first step runs on the lean preconditioner, else 1e-4 s", positive, auto=True),
        "dt_max": Key("float", 0.1, "s", "largest time step (the paper's cap)", positive),
        "dt_min": Key("float", 1.0e-12, "s", "smallest time step before the run gives up", positive),
        "controller": Key("str", "auto", "-", "step-size rule: paper (x10 after 10 good steps, /10 on a failure), "
                          "newton (by the Newton and GMRES iterations per step), auto (newton for a crowded "
                          "Newton-Krylov start, else paper)", None, ("auto", "paper", "newton")),
        "mode": Key("str", "march", "-", "march: time steps to t_end; terminal: solve for the steady terminal "
                    "state in the far field directly ([terminal], docs/terminal.md)", None, ("march", "terminal")),
    },
    "solver": {
        "ftol": Key("float", "auto", "-", "residual tolerance relative to the reference force (spider weight); "
                    "auto: 1e-8, or 1e-5 (docs/accuracy.md: the same errors to two digits) where a Newton-Krylov "
                    "scene is too large for the full LU", positive, auto=True),
        "reference_force": Key("float", 0.0, "N", "force scale of the residual; 0: weight of the free mass", non_negative),
        "stol": Key("float", "auto", "-", "update tolerance relative to max(l_t, the largest coordinate); auto: "
                    "1e-4 ftol", positive, auto=True),
        "max_iterations": Key("int", "auto", "-", "Newton iterations before a step is rejected (auto: 12 for a "
                              "crowded start, else 25)", at_least(1), auto=True),
        "divergence_factor": Key("float", "auto", "-", "reject a step as soon as a Newton iteration after the second "
                                 "multiplies the residual's max-norm by more than this while it is above a "
                                 "hundredth of the step's first (0: never; auto: 10 for a crowded start, else 0)",
                                 non_negative, auto=True),
        "preconditioner": Key("str", "lean", "-", "Newton-Krylov only: lean leaves the near pairs between "
                              "threads out of the LU (the operator keeps them); full keeps them; ring starts on "
                              "the block-circulant ring preconditioner (exact while the threads keep their start "
                              "polygon's symmetry) and goes on with lean", None, ("lean", "full", "ring")),
        "fallback": Key("bool", "auto", "-", "lean: solve a run's first step on the full LU and go on with it where "
                        "GMRES fails on the lean one; false: lean always, a failed solve rejects the step; auto: "
                        "true up to 1,500 charged nodes, where the full LU costs up to about 100 lean ones",
                        auto=True),
        "predictor": Key("str", "edge_lengths", "-", "initial Newton guess: old state plus dt*velocity with each "
                         "edge put back to its old length (edge_lengths), without that (velocity), or the old state (previous)",
                         None, ("velocity", "previous", "edge_lengths")),
    },
    "output": {
        "every": Key("float", 0.01, "s", "simulated time between VTK frames", positive),
        "vtk": Key("bool", True, "-", "write the VTK time series"),
        "progress": Key("float", 2.0, "s", "wall time between progress lines (0: none)", non_negative),
        "steady_window": Key("float", 0.2, "s", "v_z must stay in its band this long to count as steady", positive),
        "steady_rtol": Key("float", 1e-3, "-", "relative band of v_z for the steady state", positive),
    },
    "terminal": {
        "tolerance": Key("float", 1e-9, "-", "terminal mode: converged when every node's velocity equals the "
                         "spider's, and the spider's changed over the last step, to this fraction of |v_spider|",
                         positive),
        "max_steps": Key("int", 500, "-", "terminal mode: pseudo-time steps (accepted and rejected) before the "
                         "solve gives up", at_least(1)),
        "growth_max": Key("float", 10.0, "-", "terminal mode: largest factor the pseudo-time step grows by "
                          "per step (from time.dt_initial; dt x res_old/res_new, at least x2 after an easy step)",
                          at_least(1.0001)),
        "dt_max": Key("float", 1e4, "s", "terminal mode: largest pseudo-time step", positive),
        "stall_steps": Key("int", 40, "-", "terminal mode: stop (failed, stalled) after this many pseudo-time "
                           "steps in which neither the velocity mismatch nor the steady residual halved, outside "
                           "an escape, spanning at least 20 l_t/|V| (0: never)", at_least(0)),
        "stability": Key("bool", True, "-", "terminal mode: check the state's slowest modes for stability and "
                         "leave an unstable state along its unstable mode"),
        "escapes": Key("int", 8, "-", "terminal mode: unstable states left before the solve stops at one "
                       "(reported unstable)", at_least(0)),
        "start": Key("str", "auto", "-", "terminal mode: where the pseudo-time march starts. rest: the case's "
                     "start state; local_drag: the terminal state with the local RFT drag (air.hydrodynamics = "
                     "\"rft\"), from which a non-local drag starts on an open cone; march: the state a march "
                     "from the case's start state reaches after terminal.march_time; auto: local_drag for "
                     "slender_body, else rest (docs/terminal.md)", None, ("auto", "rest", "local_drag", "march")),
        "march_time": Key("float", 30.0, "s", "terminal mode, start = march: how long the march from the case's "
                          "start state runs (in the far field) before the pseudo-time solve", positive),
    },
    "constraints": {
        "fixed_nodes": Key("ints", [], "-", "node indices held at their initial position (0 is the spider)"),
        "fixed_twist": Key("ints", [], "-", "edge indices whose twist angle is held at zero"),
    },
    "plugins": {
        "extra": Key("strs", [], "-", "force terms to add by name besides those the scene selects"),
        "disable": Key("strs", [], "-", "force terms to leave out by name"),
    },
}

# Keys of earlier versions: a case that gives one is told where it went.
REMOVED = {
    ("time", "grow_after"): "the paper's rule is fixed (x10 after 10 good steps); remove the key",
    ("time", "factor"): "the paper's rule is fixed (x10 after 10 good steps); remove the key",
    ("time", "target_iterations"): "the automatic settings choose the newton rule's targets; remove the key",
    ("time", "target_linear_iterations"): "the automatic settings choose the newton rule's targets; remove the key",
    ("time", "target_linear_until"): "the automatic settings choose the newton rule's targets; remove the key",
    ("solver", "lean_lu"): "remove it: the lean LU is substructured where that pays; a pc_ option in "
                           "[solver.petsc] (e.g. pc_factor_mat_ordering_type) keeps PETSc's LU",
    ("solver", "ring_max_linear"): "remove it: the ring's limit is fixed (10 GMRES iterations per Newton iteration)",
    ("solver", "fallback_max_cost"): "remove it: fallbacks stop where the full LU costs over 100 lean ones",
    ("solver", "line_search"): "write it as the PETSc option [solver.petsc] snes_linesearch_type",
}

ALWAYS_PRESENT = ("spider", "threads", "gravity", "time", "solver", "output", "terminal", "constraints", "plugins")
OPTIONAL_PHYSICS = ("charge", "air", "field")
# Tables whose keys are checked later, against the plugin that owns them.
OPEN_TABLES = {("field",), ("plugins",), ("solver", "petsc")}


@dataclass
class Case:
    """A validated case: resolved sections (defaults filled in) and where it came from."""

    data: dict[str, Any]
    source: str = "<case>"
    base_dir: Path = field(default_factory=Path.cwd)

    def __getitem__(self, section: str) -> dict[str, Any]:
        return self.data[section]

    def __contains__(self, section: str) -> bool:
        return section in self.data

    def has(self, section: str) -> bool:
        """Whether the case has the section (the same as ``section in case``)."""
        return section in self.data

    @property
    def case_id(self) -> str:
        return case_id(self.data)

    def to_toml(self) -> str:
        return dumps_toml(self.data)


ID_ESCAPES = 3  # terminal.escapes as case_id hashes it


def case_id(data: dict[str, Any]) -> str:
    """Stable 12-hex id from the resolved parameters (order-independent).

    A time-marched case (``time.mode = "march"``) leaves ``time.mode`` and
    ``[terminal]`` out: they do not change its result, and the ids of the cases
    run before they existed stay valid (campaign tables, checkpoints). A
    uniformly charged case carries the rule's name, so that it never takes
    the id of a case run when "uniform" meant the equal share. ``terminal.start``
    (and ``terminal.march_time``) is left out too: where the pseudo-time march starts is how the terminal
    state is found, and the ids of the terminal cases run before it existed
    stay valid.
    """
    if data.get("time", {}).get("mode", "march") == "march":
        data = {k: v for k, v in data.items() if k != "terminal"}
        if "time" in data:
            data["time"] = {k: v for k, v in data["time"].items() if k != "mode"}
    elif "terminal" in data:
        terminal = {k: v for k, v in data["terminal"].items() if k not in ("start", "march_time", "stall_steps")}
        if "escapes" in terminal:
            terminal["escapes"] = ID_ESCAPES
        data = {**data, "terminal": terminal}
    if data.get("charge", {}).get("distribution") == "uniform":
        data = {**data, "uniform_rule": "voronoi"}  # "uniform" once meant the equal share: new ids for new physics
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def suggest(name: str, options) -> str:
    close = difflib.get_close_matches(name, list(options), n=1, cutoff=0.6)
    return f"did you mean '{close[0]}'?" if close else "valid keys: " + ", ".join(sorted(options))


def parse_value(text: str) -> Any:
    """A command-line value in TOML syntax; a bare word is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def set_dotted(data: dict, dotted: str, value: Any, source: str = "--set") -> None:
    """Set ``section.key[.sub]`` in a raw case dict, creating tables on the way (the one dotted-key setter).

    A float with an integer value given to an integer key of the schema becomes an int.
    """
    parts = [p.strip() for p in dotted.strip().split(".")]
    if len(parts) < 2 or not all(parts):
        raise CaseError(source, dotted, "an override names a section and a key",
                        "write for example --set charge.total=1e-9")
    table = data
    for part in parts[:-1]:
        table = table.setdefault(part, {})
        if not isinstance(table, dict):
            raise CaseError(source, dotted, f"'{part}' is a value, not a section", "check the dotted key")
    spec = SCHEMA.get(parts[0], {}).get(parts[1]) if len(parts) == 2 else None
    if spec is not None and spec.kind == "int" and isinstance(value, float) and value.is_integer():
        value = int(value)
    table[parts[-1]] = copy.deepcopy(value)


def apply_override(data: dict, assignment: str, source: str = "--set") -> None:
    """Apply one ``section.key=value`` assignment (dotted keys nest tables)."""
    if "=" not in assignment:
        raise CaseError(source, assignment, "an override needs the form section.key=value",
                        "write for example --set threads.count=4")
    path, text = assignment.split("=", 1)
    set_dotted(data, path, parse_value(text.strip()), source)


def coerce(source: str, where: str, spec: Key, value: Any) -> Any:
    """Check the type of one value and convert ints to floats where floats are asked."""
    def refuse(what):
        fix = f"set it to {what} in {spec.unit}" if spec.unit != "-" else f"set it to {what}"
        raise CaseError(source, where, f"expected {what}, got {value!r}",
                        fix + (', or "auto" to let the run choose' if spec.auto else ""))

    if spec.auto and value == "auto":
        return value
    if spec.kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            refuse("a number")
        value = float(value)
        if not math.isfinite(value):
            refuse("a finite number")
    elif spec.kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            refuse("an integer")
    elif spec.kind == "bool":
        if not isinstance(value, bool):
            refuse("true or false")
    elif spec.kind == "str":
        if not isinstance(value, str):
            refuse("a string")
        if spec.choices and value not in spec.choices:
            raise CaseError(source, where, f"'{value}' is not one of {', '.join(spec.choices)}",
                            suggest(value, spec.choices).replace("valid keys", "choose one of"))
    elif spec.kind == "vector":
        if (not isinstance(value, list) or len(value) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
            refuse("a list of three numbers")
        value = [float(v) for v in value]
    elif spec.kind == "ints":
        if not isinstance(value, list) or not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            refuse("a list of integers")
    elif spec.kind == "strs":
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            refuse("a list of strings")
    problem = spec.check(value) if spec.check else None
    if problem:
        wanted = problem.replace("must be", "is", 1).replace("must lie", "lies", 1)
        raise CaseError(source, where, f"{value!r} {problem}", f"give a value that {wanted}")
    if spec.plausible and value != 0.0 and not spec.plausible[0] <= abs(value) <= spec.plausible[1]:
        low, high = spec.plausible
        raise CaseError(source, where, f"{value!r} {spec.unit} is implausible (|value| expected between "
                        f"{low:g} and {high:g} {spec.unit})", f"check the unit: values are SI ({spec.unit})")
    return value


def validate(raw: dict[str, Any], source: str = "<case>") -> dict[str, Any]:
    """Check every section and key of a raw case; return it with defaults filled in."""
    for section in raw:
        if section not in SCHEMA:
            raise CaseError(source, section, f"unknown section [{section}]", suggest(section, SCHEMA))
        if not isinstance(raw[section], dict):
            raise CaseError(source, section, f"[{section}] must be a table", f"write it as a [{section}] section")
    data: dict[str, Any] = {}
    for section, keys in SCHEMA.items():
        if section not in raw and section not in ALWAYS_PRESENT:
            continue
        given = raw.get(section, {})
        out: dict[str, Any] = {}
        for name, value in given.items():
            where = f"{section}.{name}"
            if name not in keys:
                if (section,) in OPEN_TABLES or (section, name) in OPEN_TABLES:
                    out[name] = copy.deepcopy(value)
                    continue
                if (section, name) in REMOVED:
                    raise CaseError(source, where, f"'{name}' is no longer a key of [{section}]",
                                    REMOVED[(section, name)])
                raise CaseError(source, where, f"unknown key '{name}' in [{section}]", suggest(name, keys))
            out[name] = coerce(source, where, keys[name], value)
        for name, spec in keys.items():
            out.setdefault(name, copy.deepcopy(spec.default))
        data[section] = out
    check_consistency(data, source)
    return data


def check_consistency(data: dict[str, Any], source: str) -> None:
    """Checks that involve more than one key."""
    time = data["time"]
    if time["dt_initial"] == "auto":
        if not time["dt_min"] <= time["dt_max"]:
            raise CaseError(source, "time", "dt_min <= dt_max does not hold",
                            f"choose dt_min below dt_max={time['dt_max']:g}")
    elif not time["dt_min"] <= time["dt_initial"] <= time["dt_max"]:
        raise CaseError(source, "time", "dt_min <= dt_initial <= dt_max does not hold",
                        f"choose dt_initial between dt_min={time['dt_min']:g} and dt_max={time['dt_max']:g}")
    threads = data["threads"]
    if threads["radius"] >= threads["length"] / threads["nodes"]:
        raise CaseError(source, "threads.radius", "the thread radius is not small against the edge length",
                        "use fewer nodes or a thinner thread (DER and RFT assume slender edges)")
    n_nodes = threads["count"] * threads["nodes"] + 1
    for index in data["constraints"]["fixed_nodes"]:
        if not 0 <= index < n_nodes:
            raise CaseError(source, "constraints.fixed_nodes", f"node {index} does not exist",
                            f"use node indices from 0 to {n_nodes - 1}")
    for index in data["constraints"]["fixed_twist"]:
        if not 0 <= index < n_nodes - 1:
            raise CaseError(source, "constraints.fixed_twist", f"edge {index} does not exist",
                            f"use edge indices from 0 to {n_nodes - 2}")


def read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except OSError as error:
        raise CaseError(str(path), "", f"cannot read the file ({error.strerror})",
                        "check the path") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise CaseError(str(path), "", f"is not valid TOML ({error})",
                        "correct the syntax at the line and column given") from None


def load_case(path: str | Path, overrides: list[str] = ()) -> Case:
    """Read, override and validate a case file."""
    path = Path(path)
    raw = read_toml(path)
    for assignment in overrides:
        apply_override(raw, assignment)
    return Case(validate(raw, str(path)), str(path), path.parent)


def case_from_dict(raw: dict[str, Any], source: str = "<dict>") -> Case:
    """Validate a case given as a nested dict (for scripts and tests)."""
    return Case(validate(copy.deepcopy(raw), source), source)


def dumps_toml(data: dict[str, Any]) -> str:
    """Write nested dicts of scalars and lists as TOML (enough for resolved cases)."""
    lines: list[str] = []

    def scalar(value):
        if isinstance(value, bool):
            return "true" if value else "false"
        if isinstance(value, str):
            return json.dumps(value)
        if isinstance(value, float):
            return repr(value)
        if isinstance(value, list):
            return "[" + ", ".join(scalar(v) for v in value) + "]"
        return str(value)

    def table(name, content):
        plain = {k: v for k, v in content.items() if not isinstance(v, dict)}
        nested = {k: v for k, v in content.items() if isinstance(v, dict)}
        if plain or not nested:
            lines.append(f"[{name}]")
            lines.extend(f"{json.dumps(k) if '.' in k else k} = {scalar(v)}" for k, v in plain.items())
            lines.append("")
        for key, sub in nested.items():
            table(f"{name}.{key}", sub)

    for section, content in data.items():
        table(section, content)
    return "\n".join(lines)
