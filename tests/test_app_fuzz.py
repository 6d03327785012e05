"""Hostile configs (issue #14): the shipped configs, one field mutated at a time
(wrong types, NaN and inf, signs, zero and huge values, wrong sizes, unknown keys),
for simulate, montecarlo and tune. Each must be refused with exit 2 in one line
naming the problem, or accepted, and either way nothing is written: every case runs
with --check (validate CONFIG and --out, then stop), so acceptance here means the
whole validation passed, not that a run was made. Refusals come before JAX compiles
anything, so the whole file takes seconds."""

from __future__ import annotations

import copy
import math
import random
import tomllib
from pathlib import Path

import pytest
from helpers import leaves, set_at, tables

from jgsmc.app import cli
from jgsmc.config.toml import to_toml

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = {"simulate": "paper.toml", "montecarlo": "montecarlo.toml", "tune": "tune.toml"}
PER_COMMAND = 50  # mutations drawn per command (150 in all)


def mutations(value):
    """Hostile replacements for one value: (kind, new value)."""
    out = [("string", "x"), ("bool", True), ("table", {}), ("empty array", [])]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        out += [
            ("nan", math.nan),
            ("inf", math.inf),
            ("-inf", -math.inf),
            ("negated", -value if value else -1.0),
            ("zero", 0 if isinstance(value, int) else 0.0),
            ("huge", 1e300),
            ("tiny", 5e-324),
            ("big int", 10**12) if isinstance(value, int) else ("float for int", 0.5),
        ]
    if isinstance(value, list) and value and not isinstance(value[0], dict):
        out += [("one more", [*value, value[-1]]), ("one fewer", value[:-1])]
        out += [("nested", [value]), ("nan entry", [math.nan, *value[1:]])]
    if isinstance(value, str):
        out += [("empty string", ""), ("unknown choice", value + "x")]
    return out


def cases():
    rng = random.Random(14)
    out = []
    for command, name in SHIPPED.items():
        doc = tomllib.loads((ROOT / "configs" / name).read_text())
        pool = [(p, kind, new) for p, v in leaves(doc) if p for kind, new in mutations(v)]
        pool += [(p + ("bogus_key",), "unknown key", 1.0) for p in tables(doc)]
        for path, kind, new in rng.sample(pool, PER_COMMAND):
            label = ".".join(map(str, path))
            out.append(pytest.param(command, doc, path, new, id=f"{command}:{label}:{kind}"))
    return out


CASES = cases()


def test_at_least_100_hostile_configs_over_the_three_commands():
    assert len(CASES) >= 100 and {c.values[0] for c in CASES} == set(SHIPPED)


@pytest.mark.parametrize("command, doc, path, new", CASES)
def test_a_hostile_config_is_refused_in_one_line_or_accepted_and_nothing_is_written(
    command, doc, path, new, tmp_path, capsys
):
    doc = copy.deepcopy(doc)
    set_at(doc, path, new)
    cfg = tmp_path / "hostile.toml"
    cfg.write_text(to_toml(doc))
    code = cli.main([command, str(cfg), "--out", str(tmp_path / "out"), "--check"])
    captured = capsys.readouterr()
    assert code in (0, 2), captured.err[-2000:]
    if code == 2:
        assert captured.err.count("\n") == 1, captured.err
        assert captured.err.startswith("jgsmc: error: ") and "Traceback" not in captured.err
    else:
        assert captured.out.startswith("ok: "), captured.out
    assert [p.name for p in tmp_path.iterdir()] == ["hostile.toml"]


def worst_cases():
    """jgsmc worst: configs/tune.toml with a [worst] section, one field mutated (in
    [worst] half the time, where this command's own validation lives)."""
    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["worst"] = {
        "objective": "max_window",
        "starts": 8,
        "steps": 5,
        "learning_rate": 0.05,
        "k_sigma": 3.0,
        "threshold": 1.0,
        "baselines": {"methods": ["monte-carlo"], "seeds": 2, "budget": 0, "batch": 16},
    }
    rng = random.Random(34)
    own = [(p, k, n) for p, v in leaves(doc["worst"]) if p for k, n in mutations(v)]
    own = [(("worst", *p), k, n) for p, k, n in own]
    pool = [(p, k, n) for p, v in leaves(doc) if p and p[0] != "worst" for k, n in mutations(v)]
    picks = (
        rng.sample(own, 20) + rng.sample(pool, 10) + [(("worst", "bogus_key"), "unknown key", 1)]
    )
    return [
        pytest.param("worst", doc, p, n, id=f"worst:{'.'.join(map(str, p))}:{k}")
        for p, k, n in picks
    ]


@pytest.mark.parametrize("command, doc, path, new", worst_cases())
def test_a_hostile_worst_config_is_refused_in_one_line_or_accepted(
    command, doc, path, new, tmp_path, capsys
):
    test_a_hostile_config_is_refused_in_one_line_or_accepted_and_nothing_is_written(
        command, doc, path, new, tmp_path, capsys
    )
