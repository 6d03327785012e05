"""A property-based fuzz over the config schema (issue #36), in the slow tier.

Hypothesis mutates one to three places of a shipped config (simulate's
paper.toml, montecarlo.toml, tune.toml): a field's value replaced by one drawn
from its type's boundaries (0, -0.0, 5e-324, 2**31, 2**53, 2**63, 10**30, ...)
and hostile values (NaN, inf, negative, wrong types, long or odd strings, deep
nesting), or an unknown key added. Every command that validates a config runs
it with --check, in process. The property: exit 0 or 2, at most 3 lines on
stderr, no traceback, no file written (--check writes nothing, so the folder
holds what it held), and every pre-existing file byte-identical.

EXAMPLES is fixed and the search derandomised, so CI runs the same cases each
time; JGSMC_FUZZ_RANDOM=1 draws new ones, JGSMC_FUZZ_EXAMPLES=N more of them.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import io
import math
import os
import tempfile
import tomllib
from pathlib import Path

import pytest
from helpers import leaves, set_at, tables
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jgsmc.app import cli
from jgsmc.config.toml import to_toml

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = {"simulate": "paper.toml", "montecarlo": "montecarlo.toml", "tune": "tune.toml"}
DOCS = {c: tomllib.loads((ROOT / "configs" / n).read_text()) for c, n in SHIPPED.items()}
EXAMPLES = int(os.environ.get("JGSMC_FUZZ_EXAMPLES", 150))


def fuzz(examples: int):
    """Hypothesis' settings here: a fixed budget, derandomised unless asked, no database."""
    return settings(
        max_examples=examples,
        derandomize=not os.environ.get("JGSMC_FUZZ_RANDOM"),
        database=None,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


RAW = "__jgsmc_raw_toml__"  # a placeholder string: replaced by raw TOML text once written

NUMBERS = [0, -1, 1, 2**31, 2**53 + 1, 2**63, -(2**63) - 1, 10**30]
FLOATS = [0.0, -0.0, 5e-324, 1e-300, 1e300, 1.7976931348623157e308, -1.0]
FLOATS += [math.nan, math.inf, -math.inf]
STRINGS = ["", " ", "x" * 5000, "../../../etc/passwd", "/tmp", "\u202e\u0000\x7f", "\U0001f916"]
DEEP = ["[" * 40 + "]" * 40, "[" * 5000 + "]" * 5000, "{a = " * 300 + "1" + "}" * 300]

scalars = st.one_of(
    st.sampled_from(NUMBERS + FLOATS + STRINGS + [True, False]),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(st.characters(exclude_categories=("Cs",)), max_size=80),
)
values = st.one_of(
    scalars,
    st.lists(scalars, max_size=5),
    st.dictionaries(st.sampled_from(["a", "kind", "seed", "x"]), scalars, max_size=3),
    st.sampled_from(DEEP).map(lambda text: (RAW, text)),
)


@st.composite
def mutated(draw):
    """(command, TOML text) of a shipped config with 1-3 places replaced."""
    command = draw(st.sampled_from(sorted(SHIPPED)))
    doc = copy.deepcopy(DOCS[command])
    raws = []
    for _ in range(draw(st.integers(1, 3))):
        spots = [p for p, _ in leaves(doc) if p] + [p + ("bogus",) for p in tables(doc)]
        path = draw(st.sampled_from(spots))
        value = draw(values)
        if isinstance(value, tuple):  # deep nesting: to_toml would recurse as deep
            raws.append(value[1])
            value = RAW
        with contextlib.suppress(KeyError, IndexError, TypeError):
            set_at(doc, path, value)
    text = to_toml(doc)
    for raw in raws:
        text = text.replace(f'"{RAW}"', raw, 1)
    return command, text


def digest(folder: Path) -> dict:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


@pytest.mark.slow
@fuzz(EXAMPLES)
@given(mutated())
def test_every_hostile_config_is_accepted_or_refused_in_one_line_writing_nothing(case):
    command, text = case
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "c.toml").write_text(text, encoding="utf-8", errors="surrogatepass")
        (tmp / "NOTES.txt").write_text("the user's own file\n")
        before = digest(tmp)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = cli.main([command, str(tmp / "c.toml"), "--out", str(tmp / "run"), "--check"])
        err = err.getvalue()
        assert code in (0, 2), err[-3000:]
        assert err.count("\n") <= 3 and "Traceback" not in err, err[-3000:]
        if code == 2:
            assert "jgsmc" in err and "error: " in err, err
        else:
            assert out.getvalue().startswith("ok: "), out.getvalue()
        assert digest(tmp) == before  # nothing written, nothing changed
        assert sorted(p.name for p in tmp.iterdir()) == ["NOTES.txt", "c.toml"]


# ---------------------------------------------------------------------------
# jgsmc report on a damaged metrics.json

REPORT_EXAMPLES = max(1, EXAMPLES // 3)
JSON_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=40),
    st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=4),
    st.lists(st.lists(st.integers(), max_size=3), max_size=3),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
    st.sampled_from(["[" * 5000 + "]" * 5000]).map(lambda text: (RAW, text)),
)


@pytest.fixture(scope="module")
def simulate_run(tmp_path_factory):
    """A finished simulate run of configs/paper.toml at 0.2 s, one passive controller."""
    tmp = tmp_path_factory.mktemp("report")
    text = (ROOT / "configs" / "paper.toml").read_text()
    text = text.replace("horizon = 10.0", "horizon = 0.2").replace(
        "t_window = 5.0", "t_window = 0.1"
    )
    text = text.split("[[controller]]")[0] + '[[controller]]\nname = "PD"\nlaw = "passive"\n'
    (tmp / "c.toml").write_text(text)
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert cli.main(["simulate", str(tmp / "c.toml"), "--out", str(tmp / "run")]) == 0
    return tmp / "run"


@st.composite
def damaged_json(draw, text: str) -> str:
    import json

    if draw(st.booleans()):  # truncated anywhere
        return text[: draw(st.integers(0, len(text) - 1))]
    doc = json.loads(text)
    raws = []
    for _ in range(draw(st.integers(1, 3))):
        spots = [p for p, _ in leaves(doc) if p]
        path = draw(st.sampled_from(spots))
        value = draw(JSON_VALUES)
        if isinstance(value, tuple):
            raws.append(value[1])
            value = RAW
        with contextlib.suppress(KeyError, IndexError, TypeError):
            if draw(st.booleans()) and isinstance(path[-1], str):
                node = doc
                for k in path[:-1]:
                    node = node[k]
                del node[path[-1]]
            else:
                set_at(doc, path, value)
    out = json.dumps(doc)
    for raw in raws:
        out = out.replace(f'"{RAW}"', raw, 1)
    return out


@pytest.mark.slow
def test_report_on_a_damaged_metrics_json_is_a_table_or_one_line(simulate_run):
    text = (simulate_run / "metrics.json").read_text()

    @fuzz(REPORT_EXAMPLES)
    @given(damaged_json(text))
    def check(bad: str):
        with tempfile.TemporaryDirectory() as tmp:
            run = Path(tmp) / "run"  # what report reads: the manifest and metrics.json
            run.mkdir()
            (run / "manifest.json").write_bytes((simulate_run / "manifest.json").read_bytes())
            (run / "metrics.json").write_text(bad)
            before = digest(Path(tmp))
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                code = cli.main(["report", str(run)])
            err = err.getvalue()
            assert code in (0, 2), err[-3000:]
            assert err.count("\n") <= 3 and "Traceback" not in err, err[-3000:]
            if code == 2:
                assert "metrics.json: is damaged" in err, err
            assert digest(Path(tmp)) == before

    check()
