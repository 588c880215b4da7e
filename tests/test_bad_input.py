"""Bad input, property-based: random valid cases validate and round-trip; random mistakes are
refused with one CaseError naming the key and the fix; sweep files likewise; a plugin that
fails to import stops the command line with one message, writing nothing.

The strategies build cases from the schema itself (gossamer.core.case.SCHEMA), so a key added to
the schema is covered without touching this file.
"""

from __future__ import annotations

import copy
import math
import os
import string
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from gossamer.core.case import SCHEMA, case_from_dict, load_case, validate
from gossamer.core.errors import CaseError
from gossamer.apps.sweep import load_sweep

# Derandomised: CI sees the same examples as every other run; filtering valid cases is expected.
PROFILE = settings(max_examples=25, deadline=None, database=None, derandomize=True,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
CLOSED = [s for s in SCHEMA if s not in ("field", "plugins") and any(len(k) > 3 for k in SCHEMA[s])]
NAME = st.text(string.ascii_lowercase + "_", min_size=1, max_size=12)


# ---------------------------------------------------------------------------- valid cases
def plausible_of(spec):
    """The key's range of plausible magnitudes (a unit slip outside it), if the schema gives one."""
    return getattr(spec, "plausible", None)


def value_of(spec):
    """A strategy of values that pass the key's type, its own check and its plausible range."""
    def ok(v):
        if spec.check is not None and spec.check(v) is not None:
            return False
        band = plausible_of(spec)
        return band is None or v == 0 or band[0] <= abs(v) <= band[1]

    if spec.choices:
        return st.sampled_from(spec.choices)
    if spec.kind == "float":
        band = plausible_of(spec)
        if band is not None:
            high = band[1]
            low = band[0] if band[0] > 0 else high * 1e-6
            magnitude = st.floats(math.log10(low), math.log10(high)).map(lambda e: min(max(10.0 ** e, low), high))
            return st.one_of(magnitude, magnitude.map(lambda v: -v), st.just(0.0)).filter(ok)
        return st.one_of(st.floats(-1e3, 1e3, allow_nan=False), st.floats(1e-12, 1e-3),
                         st.integers(-5, 5)).filter(ok)
    if spec.kind == "int":
        return st.integers(-3, 300).filter(ok)
    if spec.kind == "bool":
        return st.booleans()
    if spec.kind == "str":
        return st.text(string.ascii_letters, min_size=1, max_size=10)
    if spec.kind == "vector":
        return st.lists(st.floats(-10, 10, allow_nan=False), min_size=3, max_size=3).filter(ok)
    if spec.kind == "strs":
        return st.lists(st.text(string.ascii_lowercase, min_size=1, max_size=8), max_size=3)
    if spec.kind == "ints":
        return st.just([])
    raise AssertionError(spec.kind)


@st.composite
def valid_raw(draw):
    """A raw case: random sections with random keys, made consistent where keys interact."""
    raw = {}
    for section, keys in SCHEMA.items():
        if not draw(st.booleans()):
            continue
        chosen = draw(st.lists(st.sampled_from(sorted(keys)), unique=True, max_size=len(keys)))
        raw[section] = {name: draw(value_of(keys[name])) for name in chosen}
    # Cross-key checks: dt_min <= dt_initial <= dt_max, and slender edges.
    time = {k: raw.get("time", {}).get(k, SCHEMA["time"][k].default) for k in ("dt_min", "dt_initial", "dt_max")}
    if time["dt_initial"] == "auto":
        time["dt_initial"] = time["dt_min"]
    lo, mid, hi = sorted(time.values())
    if "time" in raw or (lo, mid, hi) != (time["dt_min"], time["dt_initial"], time["dt_max"]):
        raw.setdefault("time", {}).update(dt_min=lo, dt_initial=mid, dt_max=hi)
    th = {k: raw.get("threads", {}).get(k, SCHEMA["threads"][k].default) for k in ("radius", "length", "nodes")}
    if th["radius"] >= th["length"] / th["nodes"]:
        raw.setdefault("threads", {})["radius"] = 0.1 * th["length"] / th["nodes"]
    n_nodes = th["nodes"] * raw.get("threads", {}).get("count", SCHEMA["threads"]["count"].default) + 1
    if draw(st.booleans()):
        raw.setdefault("constraints", {})["fixed_nodes"] = draw(
            st.lists(st.integers(0, n_nodes - 1), max_size=3, unique=True))
    if "field" in raw:
        raw["field"]["model"] = draw(st.sampled_from(["uniform", "morley", "gorham"]))
    return raw


@PROFILE
@given(valid_raw())
def test_random_valid_cases_validate_and_round_trip_through_toml(raw):
    case = case_from_dict(raw)
    for section in raw:                                       # what was given is what is kept
        for key, value in raw[section].items():
            got = case[section][key]
            assert got == (float(value) if SCHEMA[section][key].kind == "float" else value)
    for section in ("spider", "threads", "time", "solver", "output"):
        assert set(SCHEMA[section]) <= set(case[section])     # defaults filled in
    again = validate(tomllib.loads(case.to_toml()))
    assert again == case.data
    assert case_from_dict(again).case_id == case.case_id


@PROFILE
@given(valid_raw(), st.data())
def test_a_valid_case_file_loads_with_its_overrides(raw, data):
    """The file path: load_case(file, --set overrides) is validate() of the overridden dict."""
    section = data.draw(st.sampled_from(["threads", "air", "output"]))
    key, value = {"threads": ("count", 3), "air": ("viscosity", 2e-5), "output": ("vtk", False)}[section]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "case.toml"
        path.write_text(case_from_dict(raw).to_toml())
        case = load_case(path, [f"{section}.{key}={str(value).lower()}"])
    assert case[section][key] == value


# ---------------------------------------------------------------------------- invalid cases
def refused(raw, key):
    with pytest.raises(CaseError) as info:
        validate(raw, "bad.toml")
    text = str(info.value)
    assert info.value.key == key, (info.value.key, key, text)
    assert text.startswith("bad.toml: ") and f"[{key}]" in text and "Fix: " in text, text
    assert "\n" not in text
    return text


def typo(name: str, draw) -> str:
    kind = draw(st.sampled_from(["drop", "swap", "double", "case"]))
    i = draw(st.integers(0, len(name) - 2))
    if kind == "drop":
        return name[:i] + name[i + 1:]
    if kind == "swap":
        return name[:i] + name[i + 1] + name[i] + name[i + 2:]
    if kind == "double":
        return name[:i] + name[i] + name[i:]
    return name.upper()


@PROFILE
@given(valid_raw(), st.data())
def test_a_misspelt_key_is_refused_with_the_right_suggestion(raw, data):
    section = data.draw(st.sampled_from(CLOSED))
    name = data.draw(st.sampled_from(sorted(k for k in SCHEMA[section] if len(k) > 3)))
    wrong = typo(name, data.draw)
    assume(wrong not in SCHEMA[section])
    raw = copy.deepcopy(raw)
    raw.setdefault(section, {})[wrong] = SCHEMA[section][name].default
    text = refused(raw, f"{section}.{wrong}")
    assert f"unknown key '{wrong}'" in text
    if wrong.upper() != wrong:                 # a near miss is suggested (difflib, cutoff 0.6)
        assert "did you mean '" in text


@PROFILE
@given(valid_raw(), NAME)
def test_an_unknown_key_or_section_is_refused(raw, name):
    assume(name not in SCHEMA)
    raw = copy.deepcopy(raw)
    raw[name] = {"x": 1}
    text = refused(raw, name)
    assert f"unknown section [{name}]" in text


WRONG_TYPE = {
    "float": st.one_of(st.text(string.ascii_letters, min_size=1, max_size=5), st.booleans(),
                       st.lists(st.integers(), max_size=2)),
    "int": st.one_of(st.floats(0.1, 99.9).filter(lambda v: not float(v).is_integer()), st.booleans(),
                     st.text(string.digits, min_size=1, max_size=3)),
    "bool": st.one_of(st.integers(0, 1), st.text(string.ascii_letters, min_size=1, max_size=5)),
    "str": st.one_of(st.integers(), st.floats(allow_nan=False), st.booleans()),
    "vector": st.one_of(st.lists(st.floats(-1, 1, allow_nan=False), min_size=0, max_size=2),
                        st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=5),
                        st.floats(allow_nan=False), st.lists(st.text(max_size=2), min_size=3, max_size=3)),
    "ints": st.one_of(st.integers(), st.lists(st.floats(0.5, 2.5), min_size=1, max_size=2)),
    "strs": st.one_of(st.text(max_size=4), st.lists(st.integers(), min_size=1, max_size=2)),
}


@PROFILE
@given(valid_raw(), st.data())
def test_a_value_of_the_wrong_type_is_refused(raw, data):
    section = data.draw(st.sampled_from(sorted(SCHEMA)))
    name = data.draw(st.sampled_from(sorted(SCHEMA[section])))
    spec = SCHEMA[section][name]
    if section == "field":                      # field keys beyond `model` belong to the model
        assume(name == "model")
    value = data.draw(WRONG_TYPE[spec.kind])
    raw = copy.deepcopy(raw)
    raw.setdefault(section, {})[name] = value
    text = refused(raw, f"{section}.{name}")
    assert "expected" in text or "is not one of" in text


POSITIVE = [(s, k) for s, keys in SCHEMA.items() for k, spec in keys.items()
            if spec.kind in ("float", "int") and spec.check is not None and spec.check(0) is not None
            and spec.check(-1) is not None]


@PROFILE
@given(valid_raw(), st.sampled_from(POSITIVE), st.one_of(st.just(0), st.floats(-1e6, 0.0), st.integers(-100, 0)))
def test_negative_or_zero_lengths_masses_steps_and_counts_are_refused(raw, where, value):
    section, name = where
    if SCHEMA[section][name].kind == "int":
        value = int(value)
    raw = copy.deepcopy(raw)
    raw.setdefault(section, {})[name] = value
    text = refused(raw, f"{section}.{name}")
    assert "must be" in text


@PROFILE
@given(valid_raw(), st.sampled_from([(s, k) for s, keys in SCHEMA.items() for k, spec in keys.items()
                                     if spec.kind == "float"]),
       st.sampled_from([math.inf, -math.inf, math.nan]))
def test_non_finite_numbers_are_refused(raw, where, value):
    section, name = where
    raw = copy.deepcopy(raw)
    raw.setdefault(section, {})[name] = value
    assert "a finite number" in refused(raw, f"{section}.{name}")


@PROFILE
@given(st.floats(1e-9, 1.0), st.floats(1.001, 1e3))
def test_steps_in_the_wrong_order_are_refused(dt_max, factor):
    # dt_initial above dt_max: typically milliseconds given where seconds are meant.
    text = refused({"time": {"dt_max": dt_max, "dt_initial": dt_max * factor}}, "time")
    assert "dt_min <= dt_initial <= dt_max" in text


@PROFILE
@given(st.floats(1.0, 1e3), st.integers(2, 400))
def test_a_radius_in_the_wrong_unit_is_refused_as_not_slender(factor, nodes):
    # 300 (nm meant, m given) or any radius not small against the edge length l_t/N_t.
    text = refused({"threads": {"nodes": nodes, "length": 0.5, "radius": factor * 0.5 / nodes}}, "threads.radius")
    assert "slender" in text or "implausible" in text     # above 1 cm the plausible range speaks first


PLAUSIBLE = [(s, k) for s, keys in SCHEMA.items() for k, spec in keys.items() if plausible_of(spec)]


@PROFILE
@given(valid_raw(), st.data())
def test_a_value_outside_its_plausible_range_is_refused_as_a_unit_slip(raw, data):
    """mg given as kg, nC as C, GPa as Pa, uPa s as Pa s: magnitudes no case means."""
    assume(PLAUSIBLE)
    section, name = data.draw(st.sampled_from(PLAUSIBLE))
    spec = SCHEMA[section][name]
    low, high = plausible_of(spec)
    factor = data.draw(st.floats(1.5, 1e6))
    candidates = [high * factor] + ([low / factor] if low > 0 else [])
    value = data.draw(st.sampled_from(candidates))
    assume(spec.check is None or spec.check(value) is None)
    raw = copy.deepcopy(raw)
    raw.setdefault(section, {})[name] = value
    text = refused(raw, f"{section}.{name}")
    assert "implausible" in text and spec.unit in text


@pytest.mark.parametrize("raw, key", [({"spider": {"mass": 1.0}}, "spider.mass"),            # 1 mg typed as 1 (kg)
                                      ({"charge": {"total": 2.5}}, "charge.total"),           # 2.5 nC as 2.5 (C)
                                      ({"threads": {"youngs_modulus": 20.0}}, "threads.youngs_modulus"),  # GPa
                                      ({"air": {"viscosity": 18.37}}, "air.viscosity")])      # uPa s as Pa s
def test_unit_implausible_values_are_refused(raw, key):
    if not plausible_of(SCHEMA[key.split(".")[0]][key.split(".")[1]]):
        pytest.xfail("this schema gives the key no plausible range")
    refused(raw, key)


@PROFILE
@given(st.text(string.printable, max_size=60))
def test_text_that_is_not_toml_gives_one_case_error_with_the_file(text):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "broken.toml"
        path.write_text(text)
        try:
            tomllib.loads(path.read_text())     # what load_case reads (universal newlines)
            assume(False)
        except tomllib.TOMLDecodeError:
            pass
        with pytest.raises(CaseError) as info:
            load_case(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "is not valid TOML" in message and "Fix:" in message


# ---------------------------------------------------------------------------- sweep files
BASE = "[threads]\ncount = 1\nnodes = 4\nlength = 0.05\n[charge]\ntotal = 1e-9\n[air]\n[field]\nmodel = \"morley\"\n"


def assert_sweep_refused(text, key=None):
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "base.toml").write_text(BASE)
        path = Path(tmp) / "s.sweep.toml"
        path.write_text(text)
        with pytest.raises(CaseError) as info:
            load_sweep(path)
    message = str(info.value)
    assert "Fix: " in message and "\n" not in message, message
    if key is not None:
        assert f"[{key}]" in message, message
    return message


@PROFILE
@given(st.data())
def test_a_sweep_over_a_misspelt_case_key_is_refused_naming_it(data):
    section = data.draw(st.sampled_from(CLOSED))
    name = data.draw(st.sampled_from(sorted(k for k in SCHEMA[section] if len(k) > 3)))
    wrong = typo(name, data.draw)
    assume(wrong not in SCHEMA[section])
    where = data.draw(st.sampled_from(["parameters", "set"]))
    value = "[1, 2]" if where == "parameters" else "1"
    text = f'[sweep]\nbase = "base.toml"\n[sweep.{where}]\n"{section}.{wrong}" = {value}\n'
    message = assert_sweep_refused(text, f'sweep.{where}."{section}.{wrong}"')
    assert f"unknown key '{wrong}'" in message


@PROFILE
@given(NAME)
def test_an_unknown_sweep_key_is_refused(name):
    assume(name not in ("base", "mode", "parameters", "set", "derived", "figure", "name", "description"))
    assert_sweep_refused(f'[sweep]\nbase = "base.toml"\n{name} = 1\n', f"sweep.{name}")


@PROFILE
@given(st.sampled_from(["linspace", "logspace", "geomspace"]),
       st.one_of(st.lists(st.floats(1, 2), max_size=2), st.tuples(st.floats(1, 2), st.floats(1, 2),
                                                                   st.integers(-3, 0)).map(list)))
def test_a_bad_range_table_is_refused(form, args):
    text = f'[sweep]\nbase = "base.toml"\n[sweep.parameters]\n"charge.total" = {{ {form} = {args} }}\n'
    assert_sweep_refused(text, 'sweep.parameters."charge.total"')


@pytest.mark.parametrize("text, key", [
    ('[sweep]\nmode = "zip"\n', "sweep.base"),
    ('[sweep]\nbase = "nowhere.toml"\n', "sweep.base"),
    ('[campaign]\nbase = "base.toml"\n', "campaign"),
    ('[sweep]\nbase = "base.toml"\nfigure = "lifts"\n', "sweep.figure"),
    ('[sweep]\nbase = "base.toml"\n[sweep.set]\n"threads.count" = 0\n', None),      # the base is refused
    ('[sweep]\nbase = "base.toml"\n[sweep.parameters]\n"plugins.coulumb.min_distance" = [1e-6]\n',
     'sweep.parameters."plugins.coulumb.min_distance"'),
])
def test_structural_sweep_mistakes_are_refused(text, key):
    assert_sweep_refused(text, key)


# ---------------------------------------------------------------------------- plugins that fail to import
CASE = "[threads]\ncount = 1\nnodes = 4\nlength = 0.05\n[air]\n[time]\nt_end = 0.01\n"


@pytest.mark.parametrize("module, code, fragment", [
    ("gossamer_no_such_module_xyz", None, "ModuleNotFoundError"),
    ("gossamer_broken_plugin_xyz", "import math\nraise ImportError('needs libfoo 2.0')\n", "needs libfoo 2.0"),
])
def test_a_plugin_that_fails_to_import_stops_the_run_with_one_message(tmp_path, module, code, fragment):
    """An installed entry point whose module is missing or raises on import (a fake dist-info on
    PYTHONPATH, the way pip installs a plugin): `gossamer run` prints one line naming the plugin and the
    fix, exits with 2 and writes nothing. (tests/test_plugin_errors.py checks plugin_manager itself.)"""
    site = tmp_path / "site"
    info = site / "broken_gossamer_plugin-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-gossamer-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[gossamer]\nbroken_plugin = {module}\n")
    if code is not None:
        (site / f"{module}.py").write_text(code)
    case = tmp_path / "case.toml"
    case.write_text(CASE)
    out = tmp_path / "never"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]))
    result = subprocess.run([sys.executable, "-m", "gossamer.apps.cli", "run", str(case), "--out", str(out)],
                            capture_output=True, text=True, timeout=120, env=env)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert f"plugin 'broken_plugin' ({module}) failed to import" in lines[0] and fragment in lines[0]
    assert "Fix: reinstall or uninstall" in lines[0]
    assert not out.exists()
