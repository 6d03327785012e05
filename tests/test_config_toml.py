"""jgsmc.config.toml: ``to_toml`` reads back as the document it wrote, and writes an
array of scalars on one line (``tomli_w`` writes one item a line), in the fast tier.

The round trip is a Hypothesis property over hostile keys and strings (commas,
brackets, quotes, backslashes, newlines, control characters), floats at their
edges (inf, nan, -0.0, subnormals), 64-bit integers, nested arrays and arrays of
tables; the search is derandomised so every run checks the same cases.
"""

from __future__ import annotations

import math
import tomllib
from itertools import pairwise
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from jgsmc.config.load import load_config
from jgsmc.config.toml import resolved_toml, to_toml

ROOT = Path(__file__).resolve().parent.parent

NASTY = ["", "a,b", "[", "]", "],", " = [", "[1, 2]", '"', '",', "\\", "\\n", "\n", "\r\n"]
NASTY += ["\t", "\x00", "\x7f", "{ a = 1 }", "# not a comment", "'''", '"""', "é∑😀"]
TEXT = st.text(st.characters(exclude_categories=["Cs"]), max_size=12)
STRINGS = st.sampled_from(NASTY) | TEXT
FLOATS = st.sampled_from([0.0, -0.0, 1e-300, -1e-300, 5e-324, 1.7976931348623157e308])
FLOATS = FLOATS | st.floats(allow_nan=True, allow_infinity=True)
SCALARS = st.booleans() | st.integers(-(2**63), 2**63 - 1) | FLOATS | STRINGS
# Arrays hold scalars or arrays; tables sit in arrays of tables only (tomli_w writes
# an array mixing tables and arrays with newlines inside an inline table, which
# TOML 1.0 does not allow).
ARRAYS = st.recursive(st.lists(SCALARS, max_size=4), lambda a: st.lists(a, max_size=3))


def tables(depth: int):
    values = SCALARS | ARRAYS
    if depth:
        inner = tables(depth - 1)
        values = values | inner | st.lists(inner, min_size=1, max_size=3)
    return st.dictionaries(STRINGS, values, max_size=4)


def same(a, b) -> bool:
    """Equal, with nan equal to nan and -0.0 told apart from 0.0."""
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b and math.copysign(1, a) == math.copysign(1, b)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


@settings(max_examples=300, derandomize=True, deadline=None)
@given(tables(2))
def test_to_toml_reads_back_as_the_document(doc):
    assert same(tomllib.loads(to_toml(doc)), doc)


def test_scalar_arrays_are_written_on_one_line():
    doc = {"mass": [4.8152, 0.7134], "on": [True, False], "n": [1, -2]}
    doc["names"] = ["a,b", "]", '"', "x\ny", "\\"]
    doc["plant"] = {"q0": [0.0, -0.0, float("inf")]}
    assert to_toml(doc) == (
        "mass = [4.8152, 0.7134]\n"
        "on = [true, false]\n"
        "n = [1, -2]\n"
        'names = ["a,b", "]", "\\"", "x\\ny", "\\\\"]\n'
        "\n"
        "[plant]\n"
        "q0 = [0.0, -0.0, inf]\n"
    )


def test_nested_arrays_keep_one_inner_array_a_line():
    assert (
        to_toml({"dh": [[1.0, 2.0], [3.0, 4.0]]}) == "dh = [\n    [1.0, 2.0],\n    [3.0, 4.0],\n]\n"
    )


def test_shipped_configs_resolve_with_every_scalar_array_on_one_line():
    # An array left open holds tables ({ ... }) or arrays, never a scalar.
    for name in ("tune.toml", "montecarlo.toml", "panda.toml"):
        lines = resolved_toml(load_config(ROOT / "configs" / name)).splitlines()
        opened = [after for line, after in pairwise(lines) if line.endswith("[")]
        assert all(after.lstrip()[:1] in "{[" for after in opened), name
