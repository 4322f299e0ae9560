"""YAML that remembers lines (``swarmlink/yaml_lines.py``): libyaml's parser and PyYAML's own
give the same containers, lines and duplicates, and every error is PyYAML's message."""

from __future__ import annotations

import copy

from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmlink import yaml_lines
from swarmlink.errors import MissionError
from swarmlink.yaml_lines import LineDict, LineList, LineLoader, load_yaml

REPO = Path(__file__).resolve().parents[2]

TRICKY = """\
# anchors, merge keys, a duplicate, YAML 1.2 floats, flow and block styles
base: &base {gain: 1.0, max_speed: 1e0}
control:
  <<: *base
  gain: 2.0
  rate_hz: 2e1
vehicles:
  - {id: a, start: [0.0, -1.5e-1, -5.0]}
  -
    id: b
    start:
      - 1
      - 2
      - -5
name: x
name: y
empty:
quoted: '1e3'
"""


PLAIN = """\
# no alias: built without PyYAML's construct_object (PLAIN_VARIANTS: with it)
control: {gain: 1.0, max_speed: 1e0, rate_hz: 2e1}
vehicles:
  - {id: a, start: [0.0, -1.5e-1, -5.0], note: !!str 3}
  -
    id: b
    start:
      - 1
      - 2
      - -5
    tags: !!set {x, y}
nested: [[1, [2, {k: v}]], {}, []]
7: seven
name: x
name: y
empty:
quoted: '1e3'
text: "not an alias"
"""
PLAIN_VARIANTS = [PLAIN, PLAIN + "merged:\n  <<: {gain: 3.0}\n  gain: 2.0\n",
                  PLAIN.replace("not an alias", "a * that is not an alias")]
"""PLAIN, then with what sends it to PyYAML's construct_object: a merge key (with no alias),
a '*' (in a string)."""


def pure(text: str) -> Any:
    loader = LineLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()


def shape(value: Any) -> Any:
    """Everything the validator reads of a loaded document, containers and lines included."""
    if isinstance(value, LineDict):
        return ("map", value.line, sorted(value.key_lines.items(), key=repr),
                sorted(value.value_lines.items(), key=repr), value.duplicates,
                {repr(k): shape(v) for k, v in value.items()})
    if isinstance(value, LineList):
        return ("seq", value.line, value.item_lines, [shape(v) for v in value])
    return (type(value).__name__, value)


@pytest.mark.skipif(yaml_lines.CParser is None, reason="PyYAML here has no libyaml")
@pytest.mark.parametrize("text", [TRICKY, *PLAIN_VARIANTS,
                                  *(p.read_text() for p in sorted((REPO / "missions").glob("*.yaml")))])
def test_libyaml_and_pyyaml_load_the_same_document_with_the_same_lines(text):
    fast = yaml_lines._load_fast(text)
    assert fast is not None  # libyaml read it
    assert shape(fast) == shape(pure(text))


def test_the_tricky_document_reads_as_a_user_means_it():
    doc = load_yaml(TRICKY, "m.yaml")
    assert doc["control"] == {"gain": 2.0, "max_speed": 1.0, "rate_hz": 20.0}
    assert doc["vehicles"][0]["start"] == [0.0, -0.15, -5.0]
    assert doc["vehicles"].item_lines == [8, 10]
    assert doc.duplicates == [("name", 16, 15)] and doc["name"] == "y"
    assert doc["quoted"] == "1e3" and doc["empty"] is None


@pytest.mark.parametrize("text, message", [
    ("a: [1, 2\nb: 3\n", r"^m\.yaml:2: yaml: expected ',' or '\]', but got ':' \(while parsing a "
                        r"flow sequence on line 1\)$"),
    ("a: 1\n  b: 2\n", r"^m\.yaml:2: yaml: mapping values are not allowed here$"),
    ("a: 1\n---\nb: 2\n", r"^m\.yaml:2: yaml: expected a single document in the stream \(line 1\), "
                           r"but found another document$"),
    ("? [1, 2]\n: a list as a key\n", r"^m\.yaml:1: yaml: found unhashable key \(while "
                                        r"constructing a mapping on line 1\)$"),
    ("a: \x07\n", r"^m\.yaml:1: yaml: unacceptable character #x0007: special characters are "
                  r"not allowed$"),
])
def test_errors_are_pyyamls_messages_with_the_line(text, message, monkeypatch):
    with pytest.raises(MissionError, match=message) as fast:
        load_yaml(text, "m.yaml")
    monkeypatch.setattr(yaml_lines, "CParser", None)  # PyYAML alone
    with pytest.raises(MissionError) as alone:
        load_yaml(text, "m.yaml")
    assert str(fast.value) == str(alone.value)


NUMBERS = ["1.5", "-0.0", "+.5", "1e3", "1.0e-3", "1_000.5", ".inf", "-.Inf", ".NaN",
           "190:20:30.15", "0", "012", "0x1f", "-17", "+3", "1_000", "0b101", "190:20:30", "3.",
           "-1E+2", "'7'", "true"]


@pytest.mark.parametrize("fast", [True, False])
def test_numbers_read_exactly_as_pyyamls_own_constructors_read_them(fast, monkeypatch):
    import math

    class PyYamlAlone(yaml.SafeLoader):
        """PyYAML's constructors under our resolvers (YAML 1.2 floats such as 1e3)."""

    PyYamlAlone.yaml_implicit_resolvers = LineLoader.yaml_implicit_resolvers
    if not fast:
        monkeypatch.setattr(yaml_lines, "CParser", None)
    text = "\n".join(f"k{i}: {value}" for i, value in enumerate(NUMBERS)) + "\n"
    ours, theirs = load_yaml(text, "m.yaml"), yaml.load(text, Loader=PyYamlAlone)
    for i, value in enumerate(NUMBERS):
        a, b = ours[f"k{i}"], theirs[f"k{i}"]
        assert type(a) is type(b), value
        if isinstance(a, float) and math.isnan(a):
            assert math.isnan(b), value
        else:
            assert a == b and (not isinstance(a, float) or math.copysign(1, a) == math.copysign(1, b)), value


scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=False), st.text(max_size=8))
documents = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=4)
    | st.dictionaries(st.one_of(st.text(max_size=6), st.integers(-99, 99)), inner, max_size=4),
    max_leaves=25)


@pytest.mark.skipif(yaml_lines.CParser is None, reason="PyYAML here has no libyaml")
@settings(max_examples=200, deadline=None)
@given(doc=documents, flow=st.sampled_from([None, True, False]))
def test_any_document_without_aliases_reads_as_pyyaml_reads_it(doc, flow):
    # Block, flow and mixed styles; the copy is a second object, so it is not dumped as an alias.
    text = yaml.safe_dump({"doc": doc, "again": copy.deepcopy(doc)}, default_flow_style=flow,
                          allow_unicode=True)
    assert shape(yaml_lines._load_fast(text)) == shape(pure(text)), text
