"""The structure the design promises: a core without the simulator, one adapter, no cycles."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from envs import spec
from scalenet_sim.frames import Pose

ROOT = Path(__file__).resolve().parents[1]
CORE = [
    "scalenet_sim",
    "scalenet_sim.graph",
    "scalenet_sim.frames",
    "scalenet_sim.models",
    "scalenet_sim.predictors",
    "scalenet_sim.checkpoint",
    "scalenet_sim.training",
]
SIMULATOR = ("highway_env", "envs", "agents", "stable_baselines3", "pygame")


@pytest.mark.parametrize("module", CORE)
def test_the_core_imports_without_the_simulator(module: str) -> None:
    code = (
        f"import sys, gymnasium as gym, {module}; "
        f"bad = sorted(m for m in sys.modules if m.split('.')[0] in {SIMULATOR!r}); "
        "print(bad); print('scalenet_sim/highway-v0' in gym.registry)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    imported, registered = out.stdout.strip().splitlines()
    assert imported == "[]", f"import {module} pulled in {imported}"
    assert registered == "True"  # import scalenet_sim still registers the ids


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
    return found


def test_only_the_adapter_reaches_into_highway_env() -> None:
    """``highway_env`` submodules are imported by envs/highway.py alone (registration reads ids)."""
    allowed = {ROOT / "envs" / "highway.py"}
    offenders = []
    for package in ("scalenet_sim", "envs", "agents"):
        for path in sorted((ROOT / package).rglob("*.py")):
            internals = {m for m in _imports(path) if m.startswith("highway_env.")}
            if internals and path not in allowed:
                offenders.append(f"{path.relative_to(ROOT)}: {sorted(internals)}")
    assert not offenders, offenders


def test_no_module_patches_road_step_but_the_adapter() -> None:
    offenders = [
        str(p.relative_to(ROOT))
        for package in ("scalenet_sim", "envs", "agents")
        for p in (ROOT / package).rglob("*.py")
        if ".step = " in p.read_text() and p.name != "highway.py"
    ]
    assert not offenders, offenders


def test_the_report_does_not_import_the_runner() -> None:
    """Row parsing lives with the store: the report reads rows without the runner."""
    evaluation = ROOT / "scalenet_sim" / "evaluation"
    assert "scalenet_sim.evaluation.runner" not in _imports(evaluation / "report.py")


# ---------------------------------------------------------------------- frames


def test_pose_round_trips_numpy_and_torch_and_matches_by_hand() -> None:
    pose = Pose(10.0, -2.0, np.pi / 2)  # x axis along world +y
    np.testing.assert_allclose(pose.to_frame(np.array([10.0, 1.0])), [3.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(pose.from_frame(np.array([3.0, 0.0])), [10.0, 1.0], atol=1e-12)
    rng = np.random.default_rng(0)
    points = rng.normal(size=(4, 3, 2)) * 100
    np.testing.assert_allclose(pose.from_frame(pose.to_frame(points)), points, atol=1e-9)
    tensor = torch.from_numpy(points)
    assert torch.allclose(pose.to_frame(tensor), torch.from_numpy(pose.to_frame(points)))
    state = np.array([10.0, 1.0, 0.0, 5.0, np.pi / 2])  # moving along +y at 5 m/s
    np.testing.assert_allclose(pose.states_to_frame(state), [3.0, 0.0, 5.0, 0.0, 0.0], atol=1e-12)
    # one pose per time step broadcasts against [J, K, 2]
    headings = np.array([0.0, np.pi / 2])
    per_step = Pose(np.zeros(2), np.zeros(2), headings)
    local = per_step.to_frame(np.array([[[1.0, 0.0], [1.0, 0.0]]]))
    np.testing.assert_allclose(local, [[[1.0, 0.0], [0.0, -1.0]]], atol=1e-12)
    with pytest.raises(ValueError, match="x, y, heading"):
        Pose.of(np.zeros(4))


# ---------------------------------------------------------------------- the spec


def test_the_spec_declares_every_key_once_and_the_readme_shows_it() -> None:
    names = [key.name for key in spec.KEYS]
    assert len(names) == len(set(names))
    for key in spec.KEYS:
        assert not key.mask or key.mask in names
    observation_spec = spec.ObservationSpec(4, 8, 8, 50.0)
    from gymnasium import spaces

    space = observation_spec.space(spaces.Box(-1, 1, (3,)))
    assert sorted(space.spaces) == sorted(names)
    for name, array in observation_spec.empty().items():
        assert space[name].contains(array), name
    assert space[spec.PREDICTIONS].shape == (4, 8, 2) and space[spec.HISTORY].shape == (8, 5, 5)
    readme = (ROOT / "README.md").read_text()
    assert spec.markdown_table() in readme, "README's observation table is out of date"
