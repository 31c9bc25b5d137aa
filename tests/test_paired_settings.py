"""benchmarks/paired_settings.py: the same agents under two settings, paired by episode."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "paired_settings.py"


@pytest.fixture(scope="module")
def paired_settings():
    spec = importlib.util.spec_from_file_location("paired_settings", PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sweep(folder: Path, envs: dict, outcomes: dict[str, list[int]]) -> Path:
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"config": {"envs": envs}}))
    lines = ["env,agent,density,episode,seed,status,collided"]
    for agent, values in outcomes.items():
        for episode, value in enumerate(values):
            lines.append(f"e,{agent},2.0,{episode},{100 + episode},ok,{float(value)}")
    lines.append("e,dqn-k-s1,2.0,9,109,failed,1.0")  # failed rows are not paired
    (folder / "episodes.csv").write_text("\n".join(lines) + "\n")
    return folder


def test_it_pairs_the_same_agents_episode_by_episode(
    paired_settings, tmp_path, monkeypatch, capsys
):
    road = {"e": {"vehicles_count": 20}}
    seen = {"e": {"vehicles_count": 20, "observation": {"type": "Kinematics"}}}
    a = _sweep(tmp_path / "a", road, {"dqn-k": [0, 0, 1, 0], "dqn-k-s1": [0, 0], "other": [1]})
    b = _sweep(tmp_path / "b", seen, {"dqn-k": [1, 0, 1], "dqn-k-s1": [1, 1]})
    base = paired_settings.rows_by_episode([a], "dqn-k", "collided")
    other = paired_settings.rows_by_episode([b], "dqn-k", "collided")
    (cell,) = paired_settings.paired(base, other)
    # shared episodes: dqn-k 0, 1, 2 (+1, 0, 0) and dqn-k-s1 0, 1 (+1, +1): mean 3 / 5
    assert cell["episodes"] == 5 and cell["diff"] == pytest.approx(0.6)
    assert cell["agents"] == ["dqn-k", "dqn-k-s1"] and cell["ci_low"] <= 0.6 <= cell["ci_high"]
    out = tmp_path / "r.json"
    argv = ["p", str(a), "--versus", str(b), "--agents", "dqn-k", "--out", str(out)]
    monkeypatch.setattr(sys, "argv", argv)
    paired_settings.main()  # an observation setting may differ: the traffic is the same
    assert json.loads(out.read_text())["cells"][0]["episodes"] == 5
    assert "B − A +0.600" in capsys.readouterr().out


def test_it_refuses_folders_that_ran_other_roads(paired_settings, tmp_path, monkeypatch, capsys):
    a = _sweep(tmp_path / "a", {"e": {"vehicles_count": 20}}, {"dqn-k": [0]})
    b = _sweep(tmp_path / "b", {"e": {"vehicles_count": 20, "lanes_count": 3}}, {"dqn-k": [1]})
    monkeypatch.setattr(sys, "argv", ["p", str(a), "--versus", str(b)])
    with pytest.raises(SystemExit):
        paired_settings.main()
    assert "ran other roads" in capsys.readouterr().err
    monkeypatch.setattr(sys, "argv", ["p", str(a), "--versus", str(tmp_path / "none")])
    with pytest.raises(SystemExit):
        paired_settings.main()
    assert "none/episodes.csv does not exist" in capsys.readouterr().err
