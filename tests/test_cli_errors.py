"""Bad input to the command line and the configs: a clear error naming what was wrong."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import pytest

import scalenet_sim  # noqa: F401
from scalenet_sim.cli import main
from scalenet_sim.evaluation import SweepConfig

ROOT = Path(__file__).resolve().parents[1]


def test_a_typo_in_an_env_setting_is_refused_with_the_closest_key() -> None:
    with pytest.raises(ValueError, match=r"'vehicle_count' \(did you mean 'vehicles_count'\?\)"):
        SweepConfig(envs={"highway-v0": {"vehicle_count": 10}})
    with pytest.raises(ValueError, match=r"envs.highway-random-density-v0.*'duraton'"):
        SweepConfig(envs={"highway-random-density-v0": {"duraton": 10}})
    with pytest.raises(ValueError, match=r"merge-v0 config: unknown .*'lanes_cout'"):
        gym.make("scalenet_sim/merge-v0", predictor="cv", config={"lanes_cout": 3})


def test_cli_errors_name_the_flag_and_never_touch_a_file(tmp_path, capsys) -> None:
    mine = tmp_path / "mine.txt"
    mine.write_text("a user's file")
    assert main(["sweep", "--quick", "--out", str(mine), "--no-progress"]) == 2
    assert "is a file" in capsys.readouterr().err and mine.read_text() == "a user's file"
    assert main(["sweep", "--quick", "--video", "x", "--out", str(tmp_path / "v")]) == 2
    assert "--video takes comma-separated episode indices" in capsys.readouterr().err
    assert main(["demo", "--density", "0"]) == 2
    assert "density (highway-env vehicles_density) must be a positive" in capsys.readouterr().err
    assert main(["demo", "--vehicles", "0"]) == 2
    assert "vehicles (highway-env vehicles_count) must be >= 1" in capsys.readouterr().err
    assert main(["sweep", "no-such-sweep", "--out", str(tmp_path / "n")]) == 2
    error = capsys.readouterr().err
    assert "name of a shipped sweep (" in error and "quick" in error.split("shipped sweep")[1]


@pytest.mark.slow
def test_a_wheel_ships_the_sweeps_checkpoints_and_agents(tmp_path) -> None:
    # built from a copy: setuptools writes build/ and *.egg-info into the source tree
    source = tmp_path / "source"
    ignore = shutil.ignore_patterns(".venv", ".git", "build", "data", "runs", "*.egg-info")
    shutil.copytree(ROOT, source, ignore=ignore)
    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(tmp_path), str(source)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    (wheel,) = tmp_path.glob("scalenet_sim-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for name in ("quick", "study", "study-merge", "scenarios"):
        assert f"scalenet_sim/sweeps/{name}.toml" in names
    for model in ("scalenet", "vlstm", "cslstm"):
        assert f"scalenet_sim/checkpoints/{model}/model.safetensors" in names
    for agent in ("ppo", "ppo-pred", "dqn-pred"):
        assert f"agents/checkpoints/{agent}/policy.safetensors" in names
        assert f"agents/checkpoints/{agent}/config.json" in names
    assert not any(n.endswith((".zip", ".pkl")) for n in names)
