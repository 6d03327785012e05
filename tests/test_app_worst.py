"""jgsmc worst: the worst arm it writes is a config jgsmc simulate runs as it stands,
to the value it reported; bad [worst] input is refused in one line."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from helpers import DT, looped_stages_text

from jgsmc.app import cli
from jgsmc.config.toml import to_toml

ROOT = Path(__file__).resolve().parents[1]


def worst_config(tmp_path: Path, **worst) -> Path:
    """configs/tune.toml shrunk to 0.2 s and a PD controller, with a small [worst]."""
    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["simulation"] |= {"dt": DT, "horizon": 0.2, "save_every": 5, "t_window": 0.1}
    doc["controller"] = [{"name": "PD", "law": "ctc_pd", "gains": {"kp": 100.0, "kd": 20.0}}]
    doc.pop("tuning")
    doc["worst"] = {
        "starts": 3,
        "steps": 2,
        "distributions": {
            "mass_offset": {"dist": "uniform", "low": -0.2, "high": 0.2},
            "q0": {"dist": "uniform", "low": -0.05, "high": 0.05},
        },
        "baselines": {"methods": ["monte-carlo", "cma-es"], "seeds": 2, "batch": 4},
    } | worst
    path = tmp_path / "worst.toml"
    path.write_text(looped_stages_text(to_toml(doc)))
    return path


@pytest.mark.slow  # two whole commands: a search and its baselines, then a simulate
def test_the_worst_arm_config_reproduces_the_reported_value_through_simulate(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["worst", str(worst_config(tmp_path)), "--out", str(out)]) == 0
    record = json.loads((out / "controllers" / "PD.json").read_text())
    names = {p.name for p in out.iterdir()}
    assert {"worst-PD.toml", "tracking-PD.png", "convergence-PD.png", "report.md"} <= names
    assert record["value"] >= record["nominal"] - 1e-12  # no better than the centre arm
    assert record["search"]["rollouts"][-1] == 3 * 3
    for runs in record["baselines"].values():
        assert len(runs) == 2 and all(r["rollouts"][-1] <= 9 for r in runs)
    sim = tmp_path / "sim"
    assert cli.main(["simulate", str(out / "worst-PD.toml"), "--out", str(sim)]) == 0
    metrics = json.loads((sim / "metrics.json").read_text())["controllers"]["PD"]
    assert max(metrics["max_window"]) == pytest.approx(record["value"], rel=1e-12, abs=0)
    capsys.readouterr()


@pytest.mark.parametrize(
    "worst, field",
    [
        ({"objective": "maxx"}, "worst.objective"),
        ({"objective": "effort", "joint": 1}, "worst.joint"),
        ({"joint": 3}, "worst.joint"),
        ({"starts": 0}, "worst.starts"),
        ({"distributions": {"q0": {"dist": "normal", "std": 0.01}}}, "worst.k_sigma"),
        ({"baselines": {"methods": ["annealing"]}}, "worst.baselines.methods[0]"),
        ({"bogus": 1}, "worst"),
        ({"steps": 10**15}, "worst.steps"),  # past --budget even at the machine's peak rate
        ({"seed": 2**63}, "worst.seed"),
    ],
)
def test_bad_worst_input_is_refused_in_one_line(worst, field, tmp_path, capsys):
    code = cli.main(["worst", str(worst_config(tmp_path, **worst)), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith(f"jgsmc: error: {field}"), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["worst.toml"]
