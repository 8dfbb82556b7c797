"""Hypothesis-generated robot files: every built-in robot file with one key changed,
removed or added, through `ctr-jax check`. Each either validates (exit 0) or is
refused with exit status 2 and one line that names the problem; nothing ends in a
traceback. The malformed-input corpus of `tests/test_cli.py` is the hand-written half."""

import json
import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ctr_jax.cli import main

ROBOTS = sorted((Path(__file__).resolve().parents[1] / "robots").glob("*.toml"))
DOCS = {p.stem: tomllib.loads(p.read_text()) for p in ROBOTS}


def _value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(doc: dict, prefix: str = "") -> str:
    """A small TOML writer for the documents below (tables, arrays of tables,
    scalars and arrays)."""
    lines, tables = [], []
    for k, v in doc.items():
        key = json.dumps(k)
        if isinstance(v, dict):
            tables.append(f"\n[{prefix}{key}]\n" + dumps(v, f"{prefix}{key}."))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for x in v:
                tables.append(f"\n[[{prefix}{key}]]\n" + dumps(x, f"{prefix}{key}."))
        else:
            lines.append(f"{key} = {_value(v)}")
    return "\n".join(lines) + "".join(tables) + "\n"


def test_the_writer_round_trips_every_built_in_robot():
    for name, doc in DOCS.items():
        assert tomllib.loads(dumps(doc)) == doc, name


def _paths(doc, prefix=()):
    """Every key path to a scalar or an array of scalars."""
    for k, v in doc.items():
        if isinstance(v, dict):
            yield from _paths(v, (*prefix, k))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, x in enumerate(v):
                yield from _paths(x, (*prefix, k, i))
        else:
            yield (*prefix, k)


SCALARS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**20, max_value=10**20),
    st.booleans(),
    st.text(max_size=12),
    st.sampled_from([0.0, -1.0, 1e-30, 1e30, -0.0, 1e308, 5e-324]),
)
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=7), st.just([]),
                   st.dictionaries(st.text(max_size=5), SCALARS, max_size=2))


@st.composite
def mutated(draw):
    name = draw(st.sampled_from(sorted(DOCS)))
    doc = json.loads(json.dumps(DOCS[name]))  # a deep copy
    paths = list(_paths(doc))
    path = draw(st.sampled_from(paths))
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    action = draw(st.sampled_from(["replace", "replace", "delete", "add", "perturb"]))
    if action == "delete":
        del parent[path[-1]]
    elif action == "add":
        parent[draw(st.text(min_size=1, max_size=10))] = draw(VALUES)
    elif action == "perturb" and isinstance(parent[path[-1]], (int, float)) and not isinstance(
            parent[path[-1]], bool):
        parent[path[-1]] = parent[path[-1]] * draw(st.sampled_from([-1.0, 0.0, 1e-9, 1e9]))
    else:
        parent[path[-1]] = draw(VALUES)
    return name, path, doc


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(case=mutated())
def test_mutated_robot_files_validate_or_end_in_one_line(case, tmp_path, capsys):
    name, path, doc = case
    try:
        text = dumps(doc)
        tomllib.loads(text)
    except (tomllib.TOMLDecodeError, TypeError, ValueError):
        return  # not expressible as TOML (e.g. a key the writer cannot quote)
    f = tmp_path / "robot.toml"
    f.write_text(text, encoding="utf-8")
    code = main(["check", str(f)])
    out = capsys.readouterr()
    err = out.err.strip().splitlines()
    where = f"{name}: {path} in\n{text}"
    assert code in (0, 2), f"exit status {code}; {where}"
    assert "Traceback" not in out.err, where
    if code == 2:
        assert len(err) == 1, f"{err}; {where}"
        assert err[0].startswith("ctr-jax"), f"{err}; {where}"
    else:
        assert "valid" in out.out, where


@pytest.mark.parametrize("name", sorted(DOCS))
def test_every_built_in_robot_file_is_valid(name, tmp_path, capsys):
    f = tmp_path / f"{name}.toml"
    f.write_text(dumps(DOCS[name]))
    assert main(["check", str(f)]) == 0
