"""benchmarks/rl_ablation.py: rates per training seed, CIs over seeds, comparisons (issue 16)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sps

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "rl_ablation.py"


@pytest.fixture(scope="module")
def ablation():
    spec = importlib.util.spec_from_file_location("rl_ablation", PATH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _rows(collided: dict[str, list[int]], density: str = "2.5", speed: float = 20.0) -> list[dict]:
    """Episode rows: ``collided[agent][k]`` is episode k's outcome for that agent."""
    rows = []
    for agent, outcomes in collided.items():
        for episode, c in enumerate(outcomes):
            rows.append(
                {
                    "status": "ok",
                    "agent": agent,
                    "env": "e",
                    "density": density,
                    "episode": str(episode),
                    "collided": str(float(c)),
                    "near_misses_per_km": str(2.0 * c),
                    "mean_speed": str(speed + episode),
                    "min_ttc": "nan",
                    "episode_return": "1.0",
                }
            )
    return rows


def test_the_unit_is_the_training_seed(ablation) -> None:
    # three seeds of dqn-graph: per-seed rates 0.5, 0.25, 0.75; the CI is Student-t over them
    rows = _rows(
        {
            "dqn-graph-s0": [1, 0, 1, 0],
            "dqn-graph-s1": [1, 0, 0, 0],
            "dqn-graph-s2": [1, 1, 1, 0],
        }
    )
    rows.append({**rows[0], "status": "failed", "collided": "1.0"})  # failed rows are not counted
    result = ablation.ablation(rows)
    (cell,) = result["cells"]
    graph = cell["kinds"]["dqn-graph"]
    assert graph["seeds"]["1"]["collided"] == 0.25 and graph["seeds"]["0"]["n"] == 4
    c = graph["collided"]
    assert c["n_seeds"] == 3 and c["mean"] == pytest.approx(0.5)
    half = sps.t.ppf(0.975, 2) * 0.25 / math.sqrt(3)
    # the t-interval, clipped to the rate's range
    assert (c["ci_low"], c["ci_high"]) == pytest.approx(
        (max(0.0, 0.5 - half), min(1.0, 0.5 + half))
    )
    assert cell["comparisons"] == []  # no second kind to compare with


def test_comparisons_welch_overlap_and_episode_pairing(ablation, tmp_path) -> None:
    rows = _rows(
        {
            "dqn-graph-s0": [1, 1, 1, 0],
            "dqn-graph-s1": [1, 1, 0, 1],
            "dqn-graph-s2": [1, 1, 1, 1],
            "dqn-pred-s0": [0, 0, 0, 0],
            "dqn-pred-s1": [0, 0, 1, 0],
            "dqn-pred-s2": [0, 0, 0, 0],
            "lattice-cv": [1, 1, 1, 1],  # not an ablation agent: ignored
        }
    )
    result = ablation.ablation(rows)
    (cell,) = result["cells"]
    assert set(cell["kinds"]) == {"dqn-graph", "dqn-pred"}
    (comparison,) = cell["comparisons"]
    assert (comparison["base"], comparison["other"]) == ("dqn-graph", "dqn-pred")
    seeds = comparison["collided"]["seeds"]
    a, b = np.array([0.75, 0.75, 1.0]), np.array([0.0, 0.25, 0.0])
    welch = sps.ttest_ind(b, a, equal_var=False)
    assert seeds["diff"] == pytest.approx(b.mean() - a.mean())
    assert seeds["df"] == pytest.approx(welch.df)
    assert seeds["ci_high"] < 0  # clearly fewer collisions across seeds
    assert comparison["collided"]["seed_cis_overlap"] is False
    paired = comparison["collided"]["episodes_paired"]
    assert paired["n_episodes"] == 4
    # per episode, the seeds' mean of pred minus that of graph: ep. 2 is 1/3 − 2/3, ep. 3 0 − 2/3
    assert paired["diff"] == pytest.approx(np.mean([-1.0, -1.0, -1 / 3, -2 / 3]))
    assert "dqn-pred − dqn-graph" in ablation.markdown(result)
    figure = ablation.plot_speed_risk(result, tmp_path)
    assert figure is not None and figure.stat().st_size > 0


def test_one_seed_gives_no_interval_and_no_overlap_verdict(ablation) -> None:
    rows = _rows({"dqn-graph-s0": [1, 0], "dqn-pred-s0": [0, 0]})
    (cell,) = ablation.ablation(rows)["cells"]
    assert math.isnan(cell["kinds"]["dqn-pred"]["collided"]["ci_low"])
    (comparison,) = cell["comparisons"]
    assert comparison["collided"]["seed_cis_overlap"] is None
    assert comparison["collided"]["seeds"]["diff"] == pytest.approx(-0.5)
    assert math.isnan(comparison["collided"]["seeds"]["ci_low"])
    assert "| – |" in ablation.markdown(ablation.ablation(rows))


def test_rate_intervals_are_clipped_to_the_rates_range(ablation) -> None:
    # two seeds far apart: the raw t half-width (12.7 · 0.5 / √2) spans far beyond [0, 1]
    rows = _rows(
        {
            "dqn-graph-s0": [1, 1],
            "dqn-graph-s1": [0, 0],
            "dqn-pred-s0": [0, 0],
            "dqn-pred-s1": [0, 1],
            "dqn-pred-s2": [1, 1],
        }
    )
    (cell,) = ablation.ablation(rows)["cells"]
    graph = cell["kinds"]["dqn-graph"]["collided"]
    assert (graph["ci_low"], graph["ci_high"]) == (0.0, 1.0)
    assert graph["mean"] == pytest.approx(0.5)
    (comparison,) = cell["comparisons"]
    seeds = comparison["collided"]["seeds"]
    assert seeds["ci_low"] == -1.0 and seeds["ci_high"] == 1.0
    assert seeds["diff"] == pytest.approx(0.0)
    # unbounded metrics keep their raw interval
    near = cell["kinds"]["dqn-graph"]["near_misses_per_km"]  # per seed 2.0 and 0.0
    assert near["ci_low"] == pytest.approx(1.0 - sps.t.ppf(0.975, 1) * math.sqrt(2) / math.sqrt(2))
    assert ablation.seed_ci([0.2, 0.4], (0.0, 1.0))["ci_low"] == 0.0
    raw = ablation.seed_ci([0.2, 0.4])
    assert raw["ci_low"] < 0  # unclipped, the interval goes below 0


def test_overlap_is_undefined_when_either_kind_has_one_seed(ablation) -> None:
    rows = _rows({"dqn-graph-s0": [1, 0], "dqn-graph-s1": [1, 1], "dqn-pred-s0": [0, 0]})
    (cell,) = ablation.ablation(rows)["cells"]
    (comparison,) = cell["comparisons"]
    assert comparison["collided"]["seed_cis_overlap"] is None


def test_curves_are_drawn_per_kind(ablation, tmp_path) -> None:
    runs = {}
    for seed in (0, 1):
        d = tmp_path / f"dqn-graph-s{seed}"
        d.mkdir()
        (d / "curve.csv").write_text(
            "steps,mean_return,collision_rate,mean_speed,wall_s,eval_s\n"
            f"2000,{seed},1.0,20,1,1\n4000,{seed + 1},0.5,21,2,1\n"
        )
        runs.setdefault("dqn-graph", {})[seed] = d
    path = ablation.plot_curves(runs, tmp_path)
    assert path is not None and path.stat().st_size > 0
    runs["dqn-graph-50k"] = {0: runs["dqn-graph"][0]}  # a second budget: a second row of panels
    import matplotlib.image

    one_row = matplotlib.image.imread(path).shape[0]
    two_rows = matplotlib.image.imread(ablation.plot_curves(runs, tmp_path)).shape[0]
    assert two_rows == 2 * one_row
    assert ablation.plot_curves({"dqn-pred": {0: tmp_path / "missing"}}, tmp_path) is None


def test_budgets_are_compared_within_and_each_kind_against_its_longer_run(ablation) -> None:
    pairs = ablation.comparisons(
        {"dqn-graph", "dqn-pred", "dqn-graph-50k", "dqn-pred-50k", "dqn-kinematics"}
    )
    assert ("dqn-graph", "dqn-pred") in pairs and ("dqn-graph-50k", "dqn-pred-50k") in pairs
    assert ("dqn-graph", "dqn-graph-50k") in pairs and ("dqn-pred", "dqn-pred-50k") in pairs
    # never across budgets and kinds at once, and nothing for a kind trained at one budget only
    assert ("dqn-graph", "dqn-pred-50k") not in pairs
    assert not [p for p in pairs if "dqn-kinematics-50k" in p]
    assert ("dqn-kinematics", "dqn-graph") in pairs
    # the discount pilot: within its variant, and each kind against its γ = 0.8 self
    pairs = ablation.comparisons({"dqn-graph-50k", "dqn-pred-50k", "dqn-pred-50k-g95",
                                  "dqn-graph-50k-g95", "dqn-pred"})  # fmt: skip
    assert ("dqn-graph-50k-g95", "dqn-pred-50k-g95") in pairs
    assert ("dqn-pred-50k", "dqn-pred-50k-g95") in pairs and ("dqn-pred", "dqn-pred-50k") in pairs
    assert ("dqn-pred", "dqn-pred-50k-g95") not in pairs
    assert ablation.split_variant("dqn-pred-cv-50k-g95") == ("dqn-pred-cv", "-50k-g95")
    assert not [p for p in pairs if "dqn-kinematics-50k" in p]  # none in the set
    pairs = ablation.comparisons({"dqn-kinematics-50k", "dqn-pred-50k-g95"})
    assert pairs == [("dqn-kinematics-50k", "dqn-pred-50k-g95")]  # the goal's third comparison
    # the collision cost: within its variant, each kind against its plain self, and against the
    # plain kinematics agent only while no kinematics agent of the variant exists
    kinds = {"dqn-kinematics-50k", "dqn-graph-50k", "dqn-pred-50k", "dqn-graph-50k-c12",
             "dqn-pred-50k-c12"}  # fmt: skip
    pairs = ablation.comparisons(kinds)
    assert ("dqn-graph-50k-c12", "dqn-pred-50k-c12") in pairs
    assert ("dqn-pred-50k", "dqn-pred-50k-c12") in pairs
    assert ("dqn-kinematics-50k", "dqn-pred-50k-c12") in pairs
    assert ("dqn-kinematics-50k", "dqn-graph-50k-c12") in pairs
    pairs = ablation.comparisons(kinds | {"dqn-kinematics-50k-c12"})
    assert ("dqn-kinematics-50k-c12", "dqn-pred-50k-c12") in pairs
    assert ("dqn-kinematics-50k", "dqn-pred-50k-c12") not in pairs
    assert ablation.split_variant("dqn-pred-50k-c12") == ("dqn-pred", "-50k-c12")
    # the stabilised learner: the same pairs, its own variant
    kinds = {"dqn-kinematics-50k", "dqn-graph-50k", "dqn-pred-50k", "dqn-graph-50k-st",
             "dqn-pred-50k-st"}  # fmt: skip
    pairs = ablation.comparisons(kinds)
    assert ("dqn-graph-50k-st", "dqn-pred-50k-st") in pairs
    assert ("dqn-graph-50k", "dqn-graph-50k-st") in pairs
    assert ("dqn-kinematics-50k", "dqn-pred-50k-st") in pairs
    assert ("dqn-graph-50k-c12", "dqn-pred-50k-st") not in pairs
    assert ablation.split_variant("dqn-kinematics-50k-st") == ("dqn-kinematics", "-50k-st")
    # and its validated snapshots: against the same runs' final models
    pairs = ablation.comparisons(kinds | {"dqn-pred-50k-stv"})
    assert ("dqn-pred-50k-st", "dqn-pred-50k-stv") in pairs
    assert ("dqn-pred-50k", "dqn-pred-50k-stv") in pairs  # the learner and the selection
    assert ablation.split_variant("dqn-pred-50k-stv") == ("dqn-pred", "-50k-stv")
    # the γ 0.95 runs' validated snapshots: against their final models, and within the variant
    pairs = ablation.comparisons({"dqn-pred-50k-g95", "dqn-pred-50k-g95v", "dqn-graph-50k-g95v"})
    assert ("dqn-pred-50k-g95", "dqn-pred-50k-g95v") in pairs
    assert ("dqn-graph-50k-g95v", "dqn-pred-50k-g95v") in pairs
    assert ("dqn-graph-50k-g95", "dqn-pred-50k-g95v") not in pairs
    assert ablation.split_variant("dqn-graph-50k-g95v") == ("dqn-graph", "-50k-g95v")
    # the γ 0.95 kinematics agent: like for like within the variant, and the nearest
    # kinematics agent of the validated and speed-band variants, which have none of their own
    kinds = {"dqn-kinematics-50k", "dqn-kinematics-50k-g95", "dqn-pred-50k-g95",
             "dqn-pred-50k-g95v", "dqn-pred-50k-g95r10", "dqn-graph-50k-g95r10"}  # fmt: skip
    pairs = ablation.comparisons(kinds)
    assert ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95") in pairs
    assert ("dqn-kinematics-50k", "dqn-pred-50k-g95") not in pairs
    assert ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95v") in pairs
    assert ("dqn-kinematics-50k", "dqn-pred-50k-g95v") in pairs
    assert ("dqn-kinematics-50k-g95", "dqn-pred-50k-g95r10") in pairs
    assert ("dqn-graph-50k-g95r10", "dqn-pred-50k-g95r10") in pairs
    assert ("dqn-pred-50k-g95", "dqn-pred-50k-g95r10") in pairs
    assert ("dqn-kinematics-50k-g95", "dqn-kinematics-50k-g95r10") not in pairs  # none trained
    assert ablation.split_variant("dqn-pred-50k-g95r10") == ("dqn-pred", "-50k-g95r10")
    assert ablation.split_variant("dqn-pred-cv") == ("dqn-pred-cv", "")
    rows = _rows({"dqn-pred-s0": [1, 1], "dqn-pred-50k-s0": [0, 1], "dqn-graph-50k-s1": [0, 0]})
    (cell,) = ablation.ablation(rows)["cells"]
    assert set(cell["kinds"]) == {"dqn-pred", "dqn-pred-50k", "dqn-graph-50k"}
    by_pair = {(c["base"], c["other"]): c for c in cell["comparisons"]}
    assert set(by_pair) == {("dqn-graph-50k", "dqn-pred-50k"), ("dqn-pred", "dqn-pred-50k")}
    assert by_pair[("dqn-pred", "dqn-pred-50k")]["collided"]["seeds"]["diff"] == -0.5


def test_main_names_a_folder_that_is_not_a_sweep(ablation, tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setattr(sys, "argv", ["rl_ablation", str(tmp_path / "nothing")])
    with pytest.raises(SystemExit):
        ablation.main()
    assert "nothing/episodes.csv does not exist" in capsys.readouterr().err


def test_main_refuses_to_pair_sweeps_of_one_env_on_other_roads(
    ablation, tmp_path, monkeypatch, capsys
):
    import json
    import sys

    header = "env,agent,density,episode,status\n"
    for name, lanes in (("four", None), ("same", None), ("three", 3)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "episodes.csv").write_text(header)
        envs = {"highway-interactive-v0": {"vehicles_count": 20, "duration": 30}}
        if lanes:
            envs["highway-interactive-v0"]["lanes_count"] = lanes
        (tmp_path / name / "config.json").write_text(json.dumps({"config": {"envs": envs}}))
    folders = [tmp_path / "four", tmp_path / "same", tmp_path / "three"]
    assert ablation.road_mismatch(folders[:2]) is None
    message = ablation.road_mismatch(folders)
    assert "four" in message and "three" in message and "lanes_count None vs 3" in message
    monkeypatch.setattr(sys, "argv", ["rl_ablation", *map(str, folders)])
    with pytest.raises(SystemExit):
        ablation.main()
    assert "do not pair" in capsys.readouterr().err


def test_episodes_begun_crashed_are_left_out_for_every_agent(ablation) -> None:
    rows = _rows({"dqn-graph-s0": [1, 0, 1], "dqn-pred-s0": [1, 0, 0]})
    for row in rows:  # episode 0: both began crashed (a warm-up crash); episode 2 a later one
        row["time_to_first_collision"] = {"0": "0.0", "1": "nan", "2": "7.5"}[row["episode"]]
    result = ablation.ablation(rows)
    assert result["dropped_episodes"] == [{"env": "e", "density": "2.5", "episode": 0, "seed": ""}]
    (cell,) = result["cells"]
    graph = cell["kinds"]["dqn-graph"]["seeds"]["0"]
    assert (graph["collided"], graph["n"]) == (0.5, 2)  # episodes 1 and 2 only
    assert cell["kinds"]["dqn-pred"]["seeds"]["0"]["collided"] == 0.0
    assert "Left out for every agent: 1 episodes" in ablation.markdown(result)
    # a cut row (its tail None) or an empty time is not a crash at the start; it never raises
    cut = {**rows[1], "collided": "1.0", "time_to_first_collision": None}
    assert ablation.crashed_at_start([cut, {**cut, "time_to_first_collision": ""}]) == set()
    # another sweep's episode 0 (another seed) is other traffic: not dropped with this one
    other = [{**r, "seed": "7"} for r in rows if r["episode"] == "0"]
    for r in other:
        r["time_to_first_collision"] = "3.0"
    assert len(ablation.ablation(rows + other)["dropped_episodes"]) == 1
    kept = ablation.ablation(rows, drop_crashed_at_start=False)
    assert kept["dropped_episodes"] == []
    assert kept["cells"][0]["kinds"]["dqn-pred"]["seeds"]["0"]["n"] == 3


def test_the_reward_tradeoff_is_a_least_squares_fit_over_the_curves(ablation, tmp_path) -> None:
    # return = 20 − 10·collision + 0.5·speed exactly, in two runs; rows before 8 000 steps ignored
    runs = {}
    points = [(8000, 0.0, 20.0), (10000, 0.4, 24.0), (12000, 0.2, 18.0), (14000, 1.0, 26.0)]
    for seed in (0, 1):
        d = tmp_path / f"dqn-graph-s{seed}"
        d.mkdir()
        lines = ["steps,mean_return,collision_rate,mean_speed,wall_s,eval_s", "2000,99,0,0,1,1"]
        for steps, collision, speed in points:
            speed += seed
            lines.append(f"{steps},{20 - 10 * collision + 0.5 * speed},{collision},{speed},1,1")
        (d / "curve.csv").write_text("\n".join(lines) + "\n")
        runs.setdefault("dqn-graph", {})[seed] = d
    fit = ablation.reward_tradeoff(runs)
    assert fit["n_evaluations"] == 8 and fit["r2"] == pytest.approx(1.0)
    assert (fit["intercept"], fit["per_collision"], fit["per_m_s"]) == pytest.approx((20, -10, 0.5))
    assert fit["speed_paying_one_collision"] == pytest.approx(20.0)
    assert fit["collision_free"] == {"n": 2, "mean_return": 30.25, "mean_speed": 20.5}
    text = ablation.markdown({"cells": [], "reward_tradeoff": fit})
    assert "one collision per episode costs what 20 m/s" in text
    assert ablation.reward_tradeoff({}) == {"n_evaluations": 0}
    # a run shipped twice (final model and validated snapshot) is one run's curve, counted once
    again = tmp_path / "dqn-graph-50k-stv"
    again.mkdir()
    (again / "curve.csv").write_bytes((runs["dqn-graph"][0] / "curve.csv").read_bytes())
    twice = {**runs, "dqn-graph-50k-stv": {0: again}}
    assert ablation.reward_tradeoff(twice) == fit


def test_collision_timing_and_curve_phases(ablation, tmp_path) -> None:
    rows = _rows({"dqn-graph-s0": [1, 1, 0, 0, 1]})
    for row, t, ret in zip(rows, ["0.0", "12.0", "nan", "nan", "20.0"], ["1", "5", "24", "18", "9"],
                           strict=True):  # fmt: skip
        row.update(time_to_first_collision=t, episode_return=ret, steps="30")
    timing = ablation.collision_timing(rows)
    assert timing["n_collisions"] == 2 and timing["median_time_to_first_collision_s"] == 16.0
    assert timing["n_collision_free"] == 2
    assert timing["collision_free_return_per_decision"] == pytest.approx(42 / 60)
    d = tmp_path / "dqn-graph-50k"
    d.mkdir()
    lines = ["steps,mean_return,collision_rate,mean_speed,wall_s,eval_s"]
    lines += [f"{s},1,{0.2 if s < 30000 else 0.6},{20 if s < 30000 else 25},1,1"
              for s in range(2000, 50001, 2000)]  # fmt: skip
    (d / "curve.csv").write_text("\n".join(lines) + "\n")
    short = tmp_path / "dqn-graph"
    short.mkdir()
    (short / "curve.csv").write_text(lines[0] + "\n" + "\n".join(lines[1:11]) + "\n")
    phases = ablation.curve_phases({"dqn-graph-50k": {0: d}, "dqn-graph": {0: short}})
    early, late = phases["dqn-graph-50k"]
    assert (early["n_evaluations"], early["collision_rate"], early["mean_speed"]) == pytest.approx(
        (10, 0.2, 20)
    )
    assert (late["n_evaluations"], late["collision_rate"], late["mean_speed"]) == pytest.approx(
        (11, 0.6, 25)
    )
    assert (early["n_risky"], late["n_risky"]) == (0, 11)
    assert "dqn-graph" not in phases  # its 2·10⁴ steps reach neither window's end
    text = ablation.markdown({"cells": [], "collision_timing": timing, "curve_phases": phases})
    assert "come at 16.0 s at the median" in text
    assert "collision rate 0.60 at 25.0 m/s (11, 11 at ≥ 0.4)" in text
    # a 10⁵-step run (PPO's) also gets its second half; one bad evaluation there is counted
    ppo = tmp_path / "ppo-graph-100k-g95"
    ppo.mkdir()
    rates = {s: (0.4 if s == 60000 else 0.0) for s in range(2000, 100001, 2000)}
    (ppo / "curve.csv").write_text(
        lines[0] + "\n" + "\n".join(f"{s},1,{r},15,1,1" for s, r in rates.items()) + "\n"
    )
    second_half = ablation.curve_phases({"ppo-graph-100k-g95": {0: ppo}})["ppo-graph-100k-g95"][2]
    assert (second_half["from_steps"], second_half["to_steps"]) == (52_000, 100_000)
    assert (second_half["n_evaluations"], second_half["n_risky"]) == (25, 1)
    assert second_half["collision_rate"] == pytest.approx(0.4 / 25)


def test_speed_adjusted_residuals_separate_safer_from_slower(ablation) -> None:
    # graph and pred seeds lie on rate = 0.05·(speed − 16) + offset: pred's offset is −0.25
    # at every seed, so pred is safer at equal speed although it drives at the same speeds
    rows = []
    for kind, offset in (("dqn-graph", 0.25), ("dqn-pred", 0.0)):
        for seed, speed in enumerate((16.0, 20.0, 24.0)):
            rate = 0.05 * (speed - 16.0) + offset
            # 20 episodes, rate·20 of them collided (exactly); speeds speed − 9.5 … speed + 9.5
            collided = round(rate * 20)
            assert collided == pytest.approx(rate * 20)
            name = kind if seed == 0 else f"{kind}-s{seed}"
            rows += _rows({name: [1] * collided + [0] * (20 - collided)}, speed=speed - 9.5)
    result = ablation.ablation(rows)
    (adjusted,) = result["speed_adjusted"]
    assert adjusted["n_seeds"] == 6
    assert adjusted["per_m_s"] == pytest.approx(0.05)
    graph, pred = adjusted["kinds"]["dqn-graph"], adjusted["kinds"]["dqn-pred"]
    assert graph["mean"] == pytest.approx(0.125) and pred["mean"] == pytest.approx(-0.125)
    (comparison,) = adjusted["comparisons"]
    assert (comparison["base"], comparison["other"]) == ("dqn-graph", "dqn-pred")
    assert comparison["diff"] == pytest.approx(-0.25)
    assert "Collision rate at equal speed" in ablation.markdown(result)
    # too few seeds, or no spread of speed, for a line: no entry
    assert (
        ablation.ablation(_rows({"dqn-graph-s0": [1], "dqn-pred-s0": [0]}))["speed_adjusted"] == []
    )
    same_speed = _rows({"dqn-graph-s0": [1], "dqn-graph-s1": [0], "dqn-pred-s0": [0]})
    assert ablation.ablation(same_speed)["speed_adjusted"] == []


def test_the_oracle_is_measured_against_the_speed_line_but_not_fitted(ablation) -> None:
    # graph and pred on rate = 0.05·(speed − 16) exactly; an oracle 0.1 above the line must not
    # tilt it, and its residual is how far above it lies
    rows = []
    for kind, offset in (("dqn-graph", 0.0), ("dqn-pred", 0.0), ("dqn-pred-oracle", 0.1)):
        for seed, speed in enumerate((16.0, 20.0, 24.0)):
            collided = round((0.05 * (speed - 16.0) + offset) * 20)
            name = kind if seed == 0 else f"{kind}-s{seed}"
            rows += _rows({name: [1] * collided + [0] * (20 - collided)}, speed=speed - 9.5)
    result = ablation.ablation(rows)
    (adjusted,) = result["speed_adjusted"]
    assert adjusted["n_seeds"] == 6  # graph and pred only
    assert adjusted["per_m_s"] == pytest.approx(0.05)
    assert adjusted["kinds"]["dqn-pred"]["mean"] == pytest.approx(0.0, abs=1e-12)
    assert adjusted["kinds"]["dqn-pred-oracle"]["mean"] == pytest.approx(0.1)
    (oracle,) = [
        c
        for c in adjusted["comparisons"]
        if (c["base"], c["other"]) == ("dqn-graph", "dqn-pred-oracle")
    ]
    assert oracle["diff"] == pytest.approx(0.1)


def test_a_variant_step_is_also_paired_by_training_seed(ablation) -> None:
    # final models of seeds 0–2, validated snapshots of seeds 1–3 (seed 0 kept no snapshots)
    rows = _rows(
        {
            "dqn-pred-50k-g95": [1, 1, 1, 1],
            "dqn-pred-50k-g95-s1": [1, 1, 0, 0],
            "dqn-pred-50k-g95-s2": [1, 1, 1, 0],
            "dqn-pred-50k-g95v-s1": [0, 0, 0, 0],
            "dqn-pred-50k-g95v-s2": [1, 0, 0, 0],
            "dqn-pred-50k-g95v-s3": [1, 1, 1, 1],
            "dqn-graph-50k-g95v-s1": [0, 0, 0, 1],
            "dqn-graph-50k-g95v-s2": [0, 1, 0, 1],
        }
    )
    (cell,) = ablation.ablation(rows)["cells"]
    by_pair = {(c["base"], c["other"]): c for c in cell["comparisons"]}
    step = by_pair[("dqn-pred-50k-g95", "dqn-pred-50k-g95v")]["collided"]
    paired = step["seeds_paired"]
    # only seeds 1 and 2 are in both: differences −0.5 and −0.5
    assert paired["seeds"] == [1, 2] and paired["n_seeds"] == 2
    assert paired["diff"] == pytest.approx(-0.5)
    assert paired["ci_low"] == pytest.approx(-0.5) and paired["ci_high"] == pytest.approx(-0.5)
    # the unpaired comparison uses every seed of each: (0 + 0.25 + 1) / 3 − (1 + 0.5 + 0.75) / 3
    assert step["seeds"]["diff"] == pytest.approx((1.25 - 2.25) / 3)
    # two kinds of one variant are not paired by seed
    assert "seeds_paired" not in by_pair[("dqn-graph-50k-g95v", "dqn-pred-50k-g95v")]["collided"]
    # a spread of differences gives the t interval of their mean
    base = {1: 0.5, 2: 0.25, 3: 0.75}
    other = {1: 0.25, 2: 0.25, 3: 0.25, 4: 0.0}
    out = ablation.paired_seed_ci(base, other, (0.0, 1.0))
    d = np.array([-0.25, 0.0, -0.5])
    half = sps.t.ppf(0.975, 2) * d.std(ddof=1) / math.sqrt(3)
    assert out["seeds"] == [1, 2, 3]
    assert out["diff"] == pytest.approx(d.mean())
    assert out["ci_low"] == pytest.approx(max(d.mean() - half, -1.0))
    assert out["ci_high"] == pytest.approx(d.mean() + half)
    assert math.isnan(ablation.paired_seed_ci({0: 0.1}, {0: 0.2})["ci_low"])
    table = ablation.markdown(ablation.ablation(rows))
    assert "paired by training seed" in table
    assert (
        "| e | 2.5 | dqn-pred-50k-g95v − dqn-pred-50k-g95 | 1,2 | -0.500 [-0.500, -0.500] |"
        in table
    )


def test_pooled_pairs_are_one_recipe_and_one_seed(ablation) -> None:
    # two pooled recipes and a validated selection (not pooled: it re-uses its recipe's runs)
    rows = _rows(
        {
            "dqn-graph-50k": [1, 1, 0, 0],
            "dqn-pred-50k": [1, 0, 0, 0],  # seed 0: −0.25
            "dqn-graph-50k-s1": [1, 1, 1, 0],
            "dqn-pred-50k-s1": [1, 1, 1, 0],  # seed 1: 0
            "dqn-graph-50k-g95rv": [1, 1, 1, 1],
            "dqn-pred-50k-g95rv": [0, 0, 0, 0],  # seed 0: −1
            "dqn-pred-50k-g95rv-s1": [0, 0, 0, 0],  # no graph twin: no pair
            "dqn-graph-50k-g95v-s1": [1, 1, 1, 1],
            "dqn-pred-50k-g95v-s1": [0, 0, 0, 0],  # not a pooled recipe
            "dqn-kinematics-50k": [0, 0, 0, 0],
        }
    )
    result = ablation.ablation(rows)
    by = {(p["base"], p["other"]): p for p in result["pooled"]}
    graph = by[("dqn-graph", "dqn-pred")]
    assert [(p["recipe"], p["seed"]) for p in graph["pairs"]] == [
        ("-50k", 0),
        ("-50k", 1),
        ("-50k-g95rv", 0),
    ]
    d = np.array([-0.25, 0.0, -1.0])
    half = sps.t.ppf(0.975, 2) * d.std(ddof=1) / math.sqrt(3)
    over = graph["over_pairs"]
    assert over["n"] == 3 and over["mean"] == pytest.approx(d.mean())
    assert over["ci_low"] == pytest.approx(max(-1.0, d.mean() - half))
    assert over["ci_high"] == pytest.approx(d.mean() + half)
    # over the recipes: −0.125 and −1, two values
    recipes = graph["over_recipes"]
    assert recipes["n"] == 2 and recipes["mean"] == pytest.approx((-0.125 - 1.0) / 2)
    assert graph["sign"] == {"lower": 2, "higher": 0, "tied": 1, "p": pytest.approx(0.5)}
    # the speeds of _rows do not depend on the agent: no speed difference, no line to fit
    assert graph["mean_speed"]["mean"] == pytest.approx(0.0)
    assert "equal_speed_over_pairs" not in graph
    # kinematics: only the recipe that has one of its own
    kin = by[("dqn-kinematics", "dqn-pred")]
    assert [(p["recipe"], p["seed"]) for p in kin["pairs"]] == [("-50k", 0)]
    assert kin["over_pairs"]["mean"] == pytest.approx(0.25)
    assert math.isnan(kin["over_pairs"]["ci_low"])  # one pair: no interval
    table = ablation.markdown(result)
    assert "Pooled over the recipes" in table
    assert "| e | 2.5 | dqn-pred − dqn-graph | 3 (2) |" in table


def test_pooled_at_equal_speed_removes_the_speed_line(ablation) -> None:
    # every seed on rate = 0.05·(speed − 16): pred is faster and collides more, but no more
    # than the line says, so its equal-speed difference is 0 while its raw difference is not
    rows = []
    for kind, speeds in (("dqn-graph-50k", (16.0, 20.0)), ("dqn-pred-50k", (20.0, 24.0))):
        for seed, speed in enumerate(speeds):
            collided = round(0.05 * (speed - 16.0) * 20)
            name = kind if seed == 0 else f"{kind}-s{seed}"
            rows += _rows({name: [1] * collided + [0] * (20 - collided)}, speed=speed - 9.5)
    (entry,) = ablation.ablation(rows)["pooled"]
    assert entry["over_pairs"]["mean"] == pytest.approx(0.2)
    assert entry["equal_speed_over_pairs"]["mean"] == pytest.approx(0.0, abs=1e-12)
    assert entry["mean_speed"]["mean"] == pytest.approx(4.0)
    assert [p["equal_speed"] for p in entry["pairs"]] == pytest.approx([0.0, 0.0], abs=1e-12)


def test_the_goal_is_generated_per_recipe_with_separation_signs_and_kinematics(ablation) -> None:
    # -50k-g95n: pred 0 at three seeds, graph 1 / 0.75 / 1: separated seed CIs; its kinematics
    # reference is the γ 0.95 agent (the recipe has none of its own)
    agents = {
        "dqn-graph-50k-g95n-s0": [1, 1, 1, 1],  # not shipped yet: its seed by name
        "dqn-graph-50k-g95n-s1": [1, 1, 1, 0],
        "dqn-graph-50k-g95n-s2": [1, 1, 1, 1],
        "dqn-pred-50k-g95n-s0": [0, 0, 0, 0],
        "dqn-pred-50k-g95n-s1": [0, 0, 0, 0],
        "dqn-pred-50k-g95n-s2": [0, 0, 0, 0],
        # -50k: overlapping CIs, and a kinematics agent of its own
        "dqn-graph-50k": [1, 0, 0, 0],
        "dqn-graph-50k-s1": [1, 1, 0, 0],
        "dqn-pred-50k": [1, 0, 0, 0],
        "dqn-pred-50k-s1": [0, 0, 0, 0],
        "dqn-kinematics-50k": [0, 0, 0, 0],
        "dqn-kinematics-50k-s1": [0, 0, 0, 0],
    }
    # a kinematics agent that never collides: pred (0) is not below it, the goal is not met
    safe = {"dqn-kinematics-50k-g95": [0, 0, 0, 0], "dqn-kinematics-50k-g95-s1": [0, 0, 0, 0]}
    result = ablation.ablation(_rows({**agents, **safe}))
    by = {g["variant"]: g for g in result["goal"]}
    assert set(by) == {"-50k", "-50k-g95n"}
    n = by["-50k-g95n"]
    assert n["kinematics"] == "dqn-kinematics-50k-g95" and n["pred"] == "dqn-pred-50k-g95n"
    c = n["collided"]
    graph = [1.0, 0.75, 1.0]
    half = sps.t.ppf(0.975, 2) * np.std(graph, ddof=1) / math.sqrt(3)
    assert c["graph"]["ci_low"] == pytest.approx(np.mean(graph) - half)
    assert c["pred"]["ci_high"] == pytest.approx(0.0) and c["separated"] is True
    assert c["pred_minus_graph"]["diff"] == pytest.approx(-np.mean(graph))
    assert c["sign"] == {"lower": 3, "higher": 0, "tied": 0, "p": pytest.approx(0.25)}
    assert c["beats_kinematics"] is False and c["pred_minus_kinematics"]["diff"] == 0.0
    assert n["met"] is False
    plain = by["-50k"]
    assert plain["kinematics"] == "dqn-kinematics-50k" and plain["collided"]["separated"] is False
    assert plain["collided"]["sign"] == {"lower": 1, "higher": 0, "tied": 1, "p": 1.0}
    # against a kinematics agent at 0.25 / 0.5, the separated pred agent meets the goal
    risky = {"dqn-kinematics-50k-g95": [1, 0, 0, 0], "dqn-kinematics-50k-g95-s1": [1, 1, 0, 0]}
    result = ablation.ablation(_rows({**agents, **risky}))
    n = {g["variant"]: g for g in result["goal"]}["-50k-g95n"]
    assert n["collided"]["beats_kinematics"] is True and n["met"] is True
    assert {g["variant"]: g for g in result["goal"]}["-50k"]["met"] is False
    table = ablation.markdown(result)
    assert "The goal per recipe" in table
    assert "| e | 2.5 | `-50k-g95n` | 3/3 | 0.00 [0.00, 0.00] |" in table


def test_a_one_seed_recipe_has_no_separation_verdict(ablation) -> None:
    rows = _rows({"dqn-graph-50k-st": [1, 1, 0, 0], "dqn-pred-50k-st": [0, 0, 0, 0]})
    (g,) = ablation.ablation(rows)["goal"]
    assert g["collided"]["separated"] is None and g["kinematics"] is None and g["met"] is False
    assert "pred_minus_kinematics" not in g["collided"]


def test_the_ppo_ablation_has_its_own_goal_and_meets_its_dqn_twins(ablation) -> None:
    # the PPO recipe: graph and kinematics against pred within PPO, and each PPO kind against
    # its γ 0.95 DQN twin on the same episodes; the goal is asked of PPO within its own recipe
    agents = {  # not shipped yet: their seeds by name
        "ppo-graph-100k-g95-s0": [1, 1, 1, 1],
        "ppo-graph-100k-g95-s1": [1, 1, 1, 0],
        "ppo-graph-100k-g95-s2": [1, 1, 1, 1],
        "ppo-pred-100k-g95-s0": [0, 0, 0, 0],
        "ppo-pred-100k-g95-s1": [0, 0, 0, 0],
        "ppo-pred-100k-g95-s2": [0, 0, 0, 0],
        "ppo-kinematics-100k-g95-s0": [1, 0, 0, 0],
        "ppo-kinematics-100k-g95-s1": [1, 1, 0, 0],
        "dqn-pred-50k-g95": [1, 1, 0, 0],
        "dqn-pred-50k-g95-s1": [1, 0, 0, 0],
        "dqn-graph-50k-g95": [1, 0, 0, 0],
    }
    result = ablation.ablation(_rows(agents))
    pairs = {(c["base"], c["other"]) for cell in result["cells"] for c in cell["comparisons"]}
    assert {
        ("ppo-graph-100k-g95", "ppo-pred-100k-g95"),
        ("ppo-kinematics-100k-g95", "ppo-graph-100k-g95"),
        ("ppo-kinematics-100k-g95", "ppo-pred-100k-g95"),
        ("dqn-pred-50k-g95", "ppo-pred-100k-g95"),
        ("dqn-graph-50k-g95", "ppo-graph-100k-g95"),
    } <= pairs
    goals = {(g["algo"], g["variant"]): g for g in result["goal"]}
    assert set(goals) == {("dqn", "-50k-g95"), ("ppo", "-100k-g95")}
    ppo = goals[("ppo", "-100k-g95")]
    assert (ppo["pred"], ppo["graph"], ppo["kinematics"]) == (
        "ppo-pred-100k-g95",
        "ppo-graph-100k-g95",
        "ppo-kinematics-100k-g95",
    )
    assert ppo["collided"]["separated"] is True and ppo["collided"]["beats_kinematics"] is True
    assert ppo["met"] is True
    assert "reachable" not in ppo["collided"]  # its three pre-registered seeds are all in
    # the DQN recipe has no kinematics agent here, and is not held against PPO's
    assert goals[("dqn", "-50k-g95")]["kinematics"] is None
    table = ablation.markdown(result)
    assert "| e | 2.5 | `ppo -100k-g95` | 3/3 |" in table
    assert "| e | 2.5 | `-50k-g95` | 2/1 |" in table


def test_whether_the_seeds_to_come_can_still_separate_the_cis(ablation) -> None:
    rates = [k / 50 for k in range(51)]
    # the PPO ablation at density 2.5 after two seeds: pred 0.08, 0.08; graph 0.06, 0.02. No
    # third seed can lift graph's lower end above 0 or pull pred's upper end below 0.08
    r = ablation.still_separable([0.08, 0.08], [0.06, 0.02], 3, rates, (0.0, 1.0))
    assert r["seeds_to_come"] == (1, 1) and r["possible"] is False
    assert r["max_graph_ci_low"] == 0.0 and r["min_pred_ci_high"] == pytest.approx(0.08)
    # far apart and tight: a third seed like the first two keeps them apart
    r = ablation.still_separable([0.0, 0.02], [0.5, 0.52], 3, rates, (0.0, 1.0))
    assert r["possible"] is True and r["min_pred_ci_high"] < 0.05 < 0.45 < r["max_graph_ci_low"]
    # nothing to come: the ends are the CIs themselves
    done = ablation.still_separable([0.1, 0.2, 0.3], [0.4, 0.5, 0.6], 3, rates, (0.0, 1.0))
    assert done["seeds_to_come"] == (0, 0)
    assert done["min_pred_ci_high"] == ablation.seed_ci([0.1, 0.2, 0.3], (0, 1))["ci_high"]
    # through the goal: a pre-registered recipe short of its seeds carries the bound per metric
    agents = {
        "ppo-graph-100k-g95-s0": [1, 0, 0, 0],
        "ppo-graph-100k-g95-s1": [0, 0, 0, 0],
        "ppo-pred-100k-g95-s0": [1, 0, 0, 0],
        "ppo-pred-100k-g95-s1": [1, 0, 0, 0],
        "dqn-graph-50k-g95": [1, 0, 0, 0],
        "dqn-graph-50k-g95-s1": [1, 1, 0, 0],
        "dqn-pred-50k-g95": [0, 0, 0, 0],
        "dqn-pred-50k-g95-s1": [1, 0, 0, 0],
    }
    result = ablation.ablation(_rows(agents))
    goals = {(g["algo"], g["variant"]): g for g in result["goal"]}
    reach = goals[("ppo", "-100k-g95")]["collided"]["reachable"]
    assert reach["possible"] is False and reach["min_pred_ci_high"] == pytest.approx(0.25)
    assert "reachable" in goals[("ppo", "-100k-g95")]["near_misses_per_km"]
    assert "reachable" not in goals[("dqn", "-50k-g95")]["collided"]  # no pre-registered count
    text = ablation.markdown(result)
    assert "`ppo -100k-g95`, density 2.5, collision rate: over all results of the 1 seed(s)" in text
    assert "the separation is no longer possible." in text


def test_between_seed_correlation_says_whose_an_episodes_outcome_is(ablation) -> None:
    same = {0: {e: float(e % 2) for e in range(6)}, 1: {e: float(e % 2) for e in range(6)}}
    assert ablation.between_seed_correlation(same) == pytest.approx(1.0)
    flipped = {0: same[0], 1: {e: 1.0 - v for e, v in same[0].items()}}
    assert ablation.between_seed_correlation(flipped) == pytest.approx(-1.0)
    # only the episodes both seeds ran count; a seed without variation gives no pair
    x, y = [1, 0, 0, 1, 1], [1, 1, 0, 0, 1]
    partial = {0: dict(enumerate(map(float, x))), 1: {**dict(enumerate(map(float, y))), 9: 0.0}}
    expected = np.corrcoef(x, y)[0, 1]
    assert ablation.between_seed_correlation(partial) == pytest.approx(expected)
    assert math.isnan(
        ablation.between_seed_correlation({0: same[0], 1: {e: 0.0 for e in range(6)}})
    )


def test_the_seed_spread_is_split_into_episodes_and_training(ablation) -> None:
    # the residual of the additive seed + episode model, by hand: 2 seeds × 4 episodes
    by_seed = {0: {0: 1.0, 1: 0.0, 2: 1.0, 3: 0.0}, 1: {0: 1.0, 1: 1.0, 2: 0.0, 3: 0.0}}
    y = np.array([[1, 0, 1, 0], [1, 1, 0, 0]], dtype=float)
    r = y - y.mean(1, keepdims=True) - y.mean(0, keepdims=True) + y.mean()
    interaction = (r**2).sum() / ((2 - 1) * (4 - 1))
    assert ablation.interaction_variance(by_seed) == pytest.approx(interaction)
    c = ablation.spread_components([0.5, 0.5], by_seed)
    within = np.var([1, 0, 1, 0], ddof=1)  # the same for both seeds
    assert c["episodes"] == 4 and c["episode_variance"] == pytest.approx(within)
    assert c["sd_episodes"] == pytest.approx(math.sqrt(interaction / 4))
    assert c["unshared_fraction"] == pytest.approx(interaction / within)
    assert c["sd_seeds"] == 0.0 and c["sd_training"] == 0.0
    # scaled to 16 episodes only the episodes' share shrinks; a rate projected at another
    # rate takes a 0/1 outcome's variance there, times the unshared share
    assert ablation.projected_sd(c, 16) == pytest.approx(math.sqrt(interaction / 16))
    share = c["unshared_fraction"]
    assert ablation.projected_sd(c, 16, 0.1) == pytest.approx(math.sqrt(share * 0.09 / 16))
    # the same episodes hard for both: nothing of the spread is the episodes'; a spread of the
    # means is then all training's
    shared = {0: {0: 1.0, 1: 0.0, 2: 1.0, 3: 0.0}, 1: {0: 1.0, 1: 0.0, 2: 1.0, 3: 0.0}}
    c = ablation.spread_components([0.3, 0.7], shared)
    assert c["sd_episodes"] == 0.0 and c["unshared_fraction"] == 0.0
    assert c["sd_training"] == pytest.approx(np.std([0.3, 0.7], ddof=1))
    assert ablation.projected_sd(c, 200) == pytest.approx(c["sd_training"])
    # only the episodes every seed ran enter the residual
    extra = {0: {**by_seed[0], 7: 1.0}, 1: by_seed[1]}
    assert ablation.interaction_variance(extra) == pytest.approx(interaction)
    # recovers known components: a seed effect (SD 0.1) and an unshared noise (SD 0.3)
    # around episode effects (SD 1), 400 seeds × 100 episodes
    rng = np.random.default_rng(3)
    episode = rng.normal(0, 1.0, 100)
    table = 0.1 * rng.normal(size=(400, 1)) + episode + 0.3 * rng.normal(size=(400, 100))
    sim = {s: dict(enumerate(row)) for s, row in enumerate(table)}
    c = ablation.spread_components(list(table.mean(axis=1)), sim)
    assert c["interaction_variance"] == pytest.approx(0.09, rel=0.05)
    assert c["sd_training"] == pytest.approx(0.1, rel=0.15)
    # one seed, or one episode each: nothing to split, NaN rather than a number
    lone = ablation.spread_components([0.5], {0: by_seed[0]})
    assert math.isnan(lone["sd_training"]) and math.isnan(lone["sd_episodes"])
    single = ablation.spread_components([1.0, 0.0], {0: {0: 1.0}, 1: {0: 0.0}})
    assert math.isnan(single["sd_training"])


def test_power_and_the_seeds_a_separation_needs(ablation) -> None:
    bounds = (0.0, 1.0)
    # the Monte Carlo is the goal's reading: the same draws through seed_ci give the same power
    n, sims = 3, 4000
    rng = np.random.default_rng(0)
    pred = np.clip(rng.normal(0.15, 0.06, size=(sims, n)), 0, 1)
    graph = np.clip(rng.normal(0.3, 0.06, size=(sims, n)), 0, 1)
    by_hand = np.mean(
        [
            ablation.seed_ci(list(a), bounds)["ci_high"]
            < ablation.seed_ci(list(b), bounds)["ci_low"]
            for a, b in zip(pred, graph, strict=True)
        ]
    )
    assert ablation.separation_power(0.15, 0.3, 0.06, 0.06, n, bounds) == pytest.approx(by_hand)
    # far apart and tight: three seeds separate almost always; equal means almost never
    assert ablation.separation_power(0.1, 0.5, 0.02, 0.02, 3, bounds) > 0.95
    assert ablation.separation_power(0.3, 0.3, 0.05, 0.05, 10, bounds) < 0.01
    # more seeds, more power; a wider spread needs more seeds; none suffice within the cap
    # where the spread swamps the effect, nor where an SD is unknown
    low = ablation.separation_power(0.2, 0.3, 0.05, 0.05, 3, bounds)
    high = ablation.separation_power(0.2, 0.3, 0.05, 0.05, 12, bounds)
    assert low < high
    tight = ablation.seeds_needed(0.2, 0.3, 0.03, 0.03, bounds)
    wide = ablation.seeds_needed(0.2, 0.3, 0.06, 0.06, bounds)
    assert tight is not None and wide is not None and 2 <= tight < wide
    assert ablation.separation_power(0.2, 0.3, 0.06, 0.06, wide, bounds) >= ablation.SIZING_POWER
    assert ablation.separation_power(0.2, 0.3, 0.06, 0.06, wide - 1, bounds) < ablation.SIZING_POWER
    assert ablation.seeds_needed(0.28, 0.3, 0.3, 0.3, bounds) is None
    assert ablation.seeds_needed(0.1, 0.3, math.nan, 0.03, bounds) is None
    assert math.isnan(ablation.separation_power(0.1, 0.3, math.nan, 0.03, 3, bounds))


def test_sizing_is_generated_for_every_goal_entry_with_two_seeds_each(ablation) -> None:
    agents = {
        "ppo-graph-100k-g95-s0": [1, 0, 0, 1, 0, 0, 1, 0],
        "ppo-graph-100k-g95-s1": [0, 1, 0, 0, 1, 0, 0, 0],
        "ppo-pred-100k-g95-s0": [1, 0, 0, 0, 0, 0, 0, 0],
        "ppo-pred-100k-g95-s1": [0, 0, 1, 0, 0, 0, 0, 0],
        "dqn-graph-50k-st": [1, 1, 0, 0, 0, 0, 0, 0],  # one seed each: no sizing
        "dqn-pred-50k-st": [0, 0, 0, 0, 0, 0, 0, 0],
    }
    result = ablation.ablation(_rows(agents))
    (entry,) = result["sizing"]
    assert (entry["algo"], entry["variant"]) == ("ppo", "-100k-g95")
    c = entry["collided"]
    assert c["graph_mean"] == pytest.approx(0.3125) and c["n_seeds"] == 2
    assert c["graph"]["episodes"] == 8
    # the graph kind's components, from its outcomes as the rows give them
    graph = np.array([agents["ppo-graph-100k-g95-s0"], agents["ppo-graph-100k-g95-s1"]], float)
    r = graph - graph.mean(1, keepdims=True) - graph.mean(0, keepdims=True) + graph.mean()
    assert c["graph"]["interaction_variance"] == pytest.approx((r**2).sum() / 7)
    assert c["graph"]["sd_seeds"] == pytest.approx(np.std([0.375, 0.25], ddof=1))
    plans = {(p["effect"], p["episodes"]): p for p in c["plans"]}
    assert set(plans) == {(e, m) for e in ablation.SIZING_EFFECTS for m in ablation.SIZING_EPISODES}
    # each plan projects pred at the rate it tests, and its seed count is seeds_needed's
    big, small = ablation.SIZING_EFFECTS
    few, many = ablation.SIZING_EPISODES
    plan = plans[(big, many)]
    pred_rate = (1 - big) * 0.3125
    assert plan["pred_sd"] == pytest.approx(ablation.projected_sd(c["pred"], many, pred_rate))
    assert plan["seeds_needed"] == ablation.seeds_needed(
        pred_rate, 0.3125, plan["pred_sd"], plan["graph_sd"], (0.0, 1.0)
    )
    # the power now: these two seeds at these 8 episodes
    now = ablation.separation_power(
        pred_rate,
        0.3125,
        ablation.projected_sd(c["pred"], 8, pred_rate),
        ablation.projected_sd(c["graph"], 8, 0.3125),
        2,
        (0.0, 1.0),
    )
    assert plan["power_at_seeds_and_episodes_measured"] == pytest.approx(now)
    # more episodes per seed never need more seeds; a smaller effect never needs fewer
    cap = ablation.SIZING_MAX_SEEDS + 1
    need = {k: (p["seeds_needed"] or cap) for k, p in plans.items()}
    assert need[(big, many)] <= need[(big, few)] <= need[(small, few)]
    assert plans[(big, many)]["graph_sd"] < plans[(big, few)]["graph_sd"]
    text = ablation.markdown(result)
    assert "Sizing a next recipe" in text
    assert "| e | 2.5 | `ppo -100k-g95` | collision rate | 0.312 |" in text
