"""Case files: defaults, refusals with file/key/fix, overrides, ids, round trip."""

import tomllib

import pytest

from gossamer.core.case import SCHEMA, apply_override, case_from_dict, load_case, set_dotted, validate
from gossamer.core.errors import CaseError


def assert_refused(raw, *fragments):
    with pytest.raises(CaseError) as info:
        validate(raw, "bad.toml")
    text = str(info.value)
    assert text.startswith("bad.toml: ")
    assert "Fix: " in text
    for fragment in fragments:
        assert fragment in text, text
    return text


def test_defaults_are_the_papers_values():
    data = validate({})
    assert data["spider"]["mass"] == 1e-6
    assert data["spider"]["radius"] == 1e-3
    assert data["spider"]["charge"] == 3e-12
    assert data["threads"]["radius"] == 300e-9
    assert data["threads"]["density"] == 1200.0
    assert data["threads"]["nodes"] == 100
    assert data["threads"]["spacing"] == 100e-6
    assert data["gravity"]["g"] == 9.81
    assert data["time"]["dt_max"] == 0.1
    # Physics sections switch terms on by being present: absent means absent.
    assert "air" not in data and "charge" not in data and "field" not in data
    assert validate({"air": {}})["air"]["viscosity"] == 18.37e-6


def test_unknown_section_and_key_suggest_the_right_name():
    assert_refused({"thread": {}}, "[thread]", "did you mean 'threads'?")
    assert_refused({"threads": {"node": 10}}, "[threads.node]", "unknown key 'node'", "did you mean 'nodes'?")


@pytest.mark.parametrize("raw, fragment", [
    ({"threads": {"nodes": 0}}, "[threads.nodes]"),
    ({"threads": {"length": -1.0}}, "[threads.length]"),
    ({"threads": {"nodes": 2.5}}, "expected an integer"),
    ({"spider": {"mass": "heavy"}}, "expected a number"),
    ({"spider": {"position": [0, 0]}}, "three numbers"),
    ({"charge": {"distribution": "tips"}}, "did you mean 'tip'"),
    ({"time": {"dt_initial": 1.0, "dt_max": 0.1}}, "dt_min <= dt_initial <= dt_max"),
    ({"threads": {"radius": 1e-2}}, "slender"),
    ({"constraints": {"fixed_nodes": [500]}}, "node 500 does not exist"),
    ({"air": {"viscosity": 0.0}}, "must be > 0"),
    ({"gravity": {"g": True}}, "expected a number"),
])
def test_non_physical_or_mistyped_values_are_refused(raw, fragment):
    assert_refused(raw, fragment)


def test_override_parses_toml_values_and_nests():
    raw = {}
    apply_override(raw, "threads.count=4")
    apply_override(raw, "charge.distribution=uniform")
    apply_override(raw, "air.velocity=[0, 0, 0.1]")
    apply_override(raw, "solver.petsc.snes_monitor=")
    assert raw["threads"]["count"] == 4
    assert raw["charge"]["distribution"] == "uniform"
    assert raw["air"]["velocity"] == [0, 0, 0.1]
    with pytest.raises(CaseError, match="section.key=value"):
        apply_override(raw, "threads.count")


def test_the_dotted_setter_nests_refuses_a_value_as_a_section_and_makes_integer_keys_ints():
    raw = {"threads": {"count": 2}}
    set_dotted(raw, "threads.count", 4.0)               # a sweep's linspace gives floats
    assert raw["threads"]["count"] == 4 and isinstance(raw["threads"]["count"], int)
    set_dotted(raw, "threads.length", 1.0)
    assert isinstance(raw["threads"]["length"], float)
    value = [0.0, 0.0, 1.0]
    set_dotted(raw, "plugins.coulomb.far_action", "tree")
    set_dotted(raw, "air.velocity", value)
    value[2] = 5.0
    assert raw["plugins"]["coulomb"]["far_action"] == "tree" and raw["air"]["velocity"] == [0.0, 0.0, 1.0]
    with pytest.raises(CaseError, match="'count' is a value, not a section"):
        set_dotted(raw, "threads.count.x", 1)
    with pytest.raises(CaseError, match="names a section and a key"):
        set_dotted(raw, "threads", 1)


def test_a_case_answers_in_for_its_sections():
    case = case_from_dict({"air": {}})
    assert "air" in case and case.has("air")
    assert "charge" not in case and not case.has("charge")


def test_load_case_reports_toml_syntax_with_the_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[threads\ncount = 2\n")
    with pytest.raises(CaseError) as info:
        load_case(path)
    assert str(path) in str(info.value) and "not valid TOML" in str(info.value)


def test_resolved_case_round_trips_through_toml_and_keeps_its_id():
    case = case_from_dict({"threads": {"count": 3}, "charge": {"total": 1e-9},
                           "solver": {"petsc": {"ksp": {"type": "preonly"}}}})
    again = validate(tomllib.loads(case.to_toml()))
    assert again == case.data
    assert case_from_dict(again).case_id == case.case_id
    assert case_from_dict({"threads": {"count": 4}}).case_id != case.case_id


def test_every_schema_key_has_unit_doc_and_a_valid_default():
    for section, keys in SCHEMA.items():
        for name, key in keys.items():
            assert key.unit and key.doc, (section, name)
    # The defaults themselves must pass validation with every section present.
    validate({section: {} for section in SCHEMA})


def test_docs_case_reference_is_generated_from_the_code():
    from pathlib import Path

    from gossamer.apps.reference import case_reference

    docs = Path(__file__).parent.parent / "docs" / "cases.md"
    assert docs.read_text() == case_reference(), "regenerate: python -m gossamer.apps.reference > docs/cases.md"


def test_a_key_of_an_earlier_version_says_where_it_went():
    with pytest.raises(CaseError) as error:
        case_from_dict({"solver": {"line_search": "bt"}})
    assert str(error.value) == ("<dict>: [solver.line_search] 'line_search' is no longer a key of [solver]. Fix: "
                                "write it as the PETSc option [solver.petsc] snes_linesearch_type")
    with pytest.raises(CaseError, match=r"\[time.grow_after\] .* the paper's rule is fixed"):
        case_from_dict({"time": {"grow_after": 5}})


def test_a_value_out_of_range_names_the_range_in_plain_words():
    with pytest.raises(CaseError) as error:
        case_from_dict({"threads": {"count": 0}})
    assert str(error.value) == "<dict>: [threads.count] 0 must be >= 1. Fix: give a value that is >= 1"
    with pytest.raises(CaseError, match=r"Fix: give a value that lies in \[-0.99, 0.5\]$"):
        case_from_dict({"threads": {"poisson_ratio": 0.7}})
