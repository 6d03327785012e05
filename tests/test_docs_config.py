"""docs/config.md documents every key the config parsers accept.

The keys come from the parsers' own schema constants where they are importable,
and otherwise from the parsers themselves: a config with one unknown key added
is refused with a ``ConfigError`` whose fix lists the allowed keys. A key is
documented when it is the first cell of a table row, as `` `section.key` ``.
"""

import copy
import re
import tomllib
from pathlib import Path

import pytest

from jgsmc import config as C
from jgsmc.config import montecarlo as M
from jgsmc.config import schema as S
from jgsmc.config import tuning as T
from jgsmc.config.errors import ConfigError
from jgsmc.controllers import LAWS
from jgsmc.distributions import CHAIN_FIELDS, FIELDS, KINDS
from tuning.loss import LossSpec
from tuning.problem import AdversarySpec

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "config.md"
UNKNOWN = "not_a_key_zz"


def documented() -> set[str]:
    rows = re.findall(r"^\|\s*`([^`]+)`\s*\|", DOC.read_text(), flags=re.M)
    return set(rows)


def _doc(name: str) -> dict:
    with open(ROOT / "configs" / name, "rb") as f:
        return tomllib.load(f)


def _allowed(doc: dict, path: tuple, parse) -> tuple[str, ...]:
    """The keys the parser accepts in the table at ``path``: add an unknown key there
    and read the refusal's 'allowed keys: ...'."""
    doc = copy.deepcopy(doc)
    t = doc
    for p in path:
        t = t[p]
    t[UNKNOWN] = 1
    with pytest.raises(ConfigError) as e:
        parse(doc)
    assert e.value.field.endswith(UNKNOWN), e.value
    return tuple(k.strip() for k in e.value.fix.removeprefix("allowed keys:").split(","))


def _tuning(doc: dict):
    return T.parse_tuning(C.config_from_dict(doc))


def _study(doc: dict):
    return M.load_study(C.config_from_dict(doc))


def accepted_keys() -> set[str]:
    tune = _doc("tune.toml")
    keys = {"precision"}
    # [simulation], [plant], [scenario]: their key lists are local to the parser.
    for section in ("simulation", "plant", "scenario"):
        keys |= {f"{section}.{k}" for k in _allowed(tune, (section,), C.config_from_dict)}
    assert set(S.PLANT_FIELDS) <= {k.split(".", 1)[1] for k in keys if k.startswith("plant.")}
    assert set(S.SCENARIO_FIELDS) <= {k.split(".", 1)[1] for k in keys if k.startswith("scenario.")}
    keys.add("scenario.reference.kind")
    for fields in S.REFERENCES.values():
        keys |= {f"scenario.reference.{k}" for k in fields}
    keys |= {f"scenario.uncertainty.{k}" for k in C.UNCERTAINTY_FIELDS}
    # 3-D chains: their uncertainty and a DH table's rows.
    keys |= {f"scenario.uncertainty.{k}" for k in C.CHAIN_UNCERTAINTY_FIELDS}
    keys |= {f"plant.links.{k}" for k in ("kind",) + tuple(S.DH_LINK_FIELDS)}
    # [[controller]]: name, law, gains and the law's options, per law.
    for law in LAWS:
        doc = copy.deepcopy(tune)
        doc["controller"] = [{"law": law, "gains": {}}]
        doc.pop("tuning")
        keys |= {f"controller.{k}" for k in _allowed(doc, ("controller", 0), C.config_from_dict)}
        keys |= {f"controller.gains.{k}" for k in C.gain_fields(law, 2)}
    # [montecarlo] and its distributions (the [tuning.distributions] format too).
    keys |= {f"montecarlo.{k}" for k in M.KEYS}
    keys |= {"montecarlo.tolerance.metric", "montecarlo.tolerance.value"}
    keys |= {f"montecarlo.distributions.{f}" for f in FIELDS + CHAIN_FIELDS}
    for spec in KINDS.values():
        keys |= {f"montecarlo.distributions.<field>.{k}" for k in ("dist",) + spec}
    # [tuning] and its tables.
    keys |= {f"tuning.{k}" for k in _allowed(tune, ("tuning",), _tuning)}
    keys |= {f"tuning.loss.{k}" for k in LossSpec._fields}
    for table in ("loss", "optimizer", "data", "baselines", "pareto"):
        keys |= {f"tuning.{table}.{k}" for k in _allowed(tune, ("tuning", table), _tuning)}
    keys |= {f"tuning.data.{k}" for k in T.DataSpec._fields}
    keys |= {f"tuning.baselines.{k}" for k in T.BaselineSpec._fields}
    keys |= {f"tuning.pareto.{k}" for k in T.ParetoSpec._fields}
    keys |= {f"tuning.adversary.{k}" for k in AdversarySpec._fields}
    keys.add("tuning.bounds.<gain>")
    return keys


def test_the_probe_reads_the_parsers_allowed_keys():
    mc = _doc("montecarlo.toml")
    assert set(_allowed(mc, ("montecarlo",), _study)) == set(M.KEYS)
    assert set(_allowed(_doc("tune.toml"), ("tuning", "loss"), _tuning)) == set(LossSpec._fields)


def test_every_accepted_config_key_is_in_docs_config_md():
    missing = sorted(accepted_keys() - documented())
    assert not missing, f"docs/config.md has no table row for: {', '.join(missing)}"
