"""The evaluator's pieces without simulation: config, seeds, metrics, statistics, the CSV store."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from scalenet_sim.evaluation import (
    METRICS,
    EpisodeTrace,
    MetricParams,
    SweepConfig,
    bootstrap_mean_ci,
    classify_collision,
    compute_metrics,
    episode_seed,
    paired_differences,
    register_metric,
    summarize,
    wilson_ci,
)
from scalenet_sim.evaluation.config import shipped_sweeps, sweep_path
from scalenet_sim.evaluation.episode import ego_to_world
from scalenet_sim.evaluation.runner import check_agents, episode_columns
from scalenet_sim.evaluation.stats import _rng
from scalenet_sim.evaluation.store import EpisodeStore, escape, read_episodes, unescape
from scalenet_sim.graph import positions_to_frame

ROOT = Path(__file__).resolve().parents[1]
DT = 0.1


def make_trace(n: int = 11, **overrides) -> EpisodeTrace:
    """A straight drive at 20 m/s on lane 1, no leader, on road, no crash, sampled at 10 Hz."""
    time = np.arange(n) * DT
    speed = np.full(n, 20.0)
    position = np.stack([np.concatenate([[0.0], np.cumsum(speed[:-1] * DT)]), np.zeros(n)], 1)
    fields = {
        "frame_dt": DT,
        "time": time,
        "position": position,
        "speed": speed,
        "lane": [("0", "1", 1)] * n,
        "on_road": np.ones(n, bool),
        "crashed": np.zeros(n, bool),
        "gap": np.full(n, np.nan),
        "closing_speed": np.full(n, np.nan),
    }
    fields.update(overrides)
    return EpisodeTrace(**fields)


# ---------------------------------------------------------------------- config and seeds


def test_config_round_trips_through_toml_and_dict(tmp_path) -> None:
    path = tmp_path / "my-sweep.toml"
    path.write_text(
        'agents = ["idle", "random"]\ndensities = [0.5, 2]\nepisodes = 4\nseed = 7\n'
        '[envs."scalenet_sim/highway-v0"]\nvehicles_count = 12\nduration = 5\n'
    )
    config = SweepConfig.from_toml(path)
    assert config.name == "my-sweep"  # the file's stem when the file names none
    assert config.envs == {"highway-v0": {"vehicles_count": 12, "duration": 5}}
    assert config.densities == (0.5, 2.0) and config.agents == ("idle", "random")
    again = SweepConfig.from_dict(config.to_dict())
    assert again == config and again.config_hash == config.config_hash
    assert len(config.config_hash) == 16
    assert config.replace(name="other").config_hash == config.config_hash  # a label only
    assert config.replace(episodes=5).config_hash != config.config_hash
    assert config.replace(
        envs={"highway-v0": {"vehicles_count": 13, "duration": 5}}
    ).config_hash != (config.config_hash)


def test_config_errors_name_the_problem(tmp_path) -> None:
    with pytest.raises(ValueError, match=r"unknown sweep setting\(s\) \['episode'\]"):
        SweepConfig.from_dict({"episode": 3})
    with pytest.raises(ValueError, match="no env 'highway-v9'"):
        SweepConfig(envs={"highway-v9": {}})
    with pytest.raises(ValueError, match="episodes must be at least 1"):
        SweepConfig(episodes=0)
    with pytest.raises(ValueError, match="densities must be positive"):
        SweepConfig(densities=(1.0, -1.0))
    with pytest.raises(ValueError, match="agents are listed twice"):
        SweepConfig(agents=("idm", "idm"))
    with pytest.raises(ValueError, match=r"ttc_threshold \(12.0 s\) must be below time_cap"):
        SweepConfig(ttc_threshold=12.0, time_cap=10.0)
    bad = tmp_path / "bad.toml"
    bad.write_text("agents = [")
    with pytest.raises(ValueError, match="not valid TOML"):
        SweepConfig.from_toml(bad)
    with pytest.raises(FileNotFoundError, match="no sweep config"):
        SweepConfig.from_toml(tmp_path / "missing.toml")


def test_density_axis_is_refused_where_highway_env_has_no_density() -> None:
    with pytest.raises(ValueError, match="'merge-v1' has no vehicles_density setting"):
        SweepConfig(envs={"merge-v1": {}}, densities=(1.0,))
    SweepConfig(envs={"merge-v1": {}, "roundabout-v1": {}})  # without a density axis: fine
    SweepConfig(envs={"exit-v0": {}}, densities=(1.0,))


def test_vehicles_count_scales_with_density() -> None:
    config = SweepConfig(envs={"highway-v0": {"vehicles_count": 20}}, densities=(0.5, 1.0, 2.0))
    counts = [config.cell_config("highway-v0", d)["vehicles_count"] for d in config.densities]
    assert counts == [10, 20, 40]
    assert config.cell_config("highway-v0", 2.0)["vehicles_density"] == 2.0
    # The count is the count at the config's own vehicles_density.
    config = SweepConfig(
        envs={"highway-v0": {"vehicles_count": 20, "vehicles_density": 2.0}}, densities=(1.0,)
    )
    assert config.cell_config("highway-v0", 1.0)["vehicles_count"] == 10
    # highway-v0's default: 50 vehicles at density 1.
    assert SweepConfig(densities=(1.5,)).cell_config("highway-v0", 1.5)["vehicles_count"] == 75


def test_seeds_are_paired_across_agents_and_distinct_across_episodes() -> None:
    config = SweepConfig(agents=("idle", "random", "idm"), densities=(1.0, 2.0), episodes=3)
    tasks = config.tasks()
    assert len(tasks) == 3 * 2 * 3
    by_cell: dict = {}
    for task in tasks:
        by_cell.setdefault((task.env, task.density, task.episode), set()).add(task.seed)
    assert all(len(seeds) == 1 for seeds in by_cell.values())  # every agent, same seed
    assert len({next(iter(s)) for s in by_cell.values()}) == len(by_cell)
    assert tasks[0].seed == episode_seed(0, "highway-v0", 1.0, 0)
    assert episode_seed(1, "highway-v0", 1.0, 0) != episode_seed(0, "highway-v0", 1.0, 0)
    # Episode-major order: the first tasks cover every agent and density of episode 0.
    assert {t.episode for t in tasks[:6]} == {0}


def test_shipped_sweeps_load_and_name_registered_agents() -> None:
    shipped = shipped_sweeps()
    assert {"quick", "study", "study-merge", "scenarios"} <= set(shipped)
    for path in shipped.values():
        config = SweepConfig.from_toml(path)
        assert config.tasks()
    quick = SweepConfig.from_toml(sweep_path("quick"))
    assert sweep_path("quick.toml") == shipped["quick"]
    with pytest.raises(FileNotFoundError, match=r"shipped sweep \(.*\bquick\b"):
        sweep_path("no-such-sweep")
    check_agents(quick.agents)
    assert quick.densities and "highway-v0" in quick.envs


def test_unknown_agents_are_reported_with_the_registered_ones() -> None:
    with pytest.raises(ValueError, match=r"no agent named 'nope'; registered agents: .*idle"):
        check_agents(["idle", "nope"])
    with pytest.raises(ValueError, match="no_such_module:Agent"):
        check_agents(["no_such_module:Agent"])


# ---------------------------------------------------------------------- metrics


def test_ttc_and_headway_of_a_known_leader() -> None:
    # Leader 40, 30, 35 m ahead (bumper to bumper), closing at 10 m/s: TTC 4, 3, 3.5 s.
    trace = make_trace(
        3, gap=np.array([40.0, 30.0, 35.0]), closing_speed=np.array([10.0, 10.0, 10.0])
    )
    params = MetricParams(ttc_threshold=3.5, time_cap=10.0)
    values = compute_metrics(trace, params)
    assert values["min_ttc"] == pytest.approx(3.0)
    assert values["ttc_below_frac"] == pytest.approx(1 / 3)  # only the 3.0 s frame is < 3.5 s
    assert values["min_headway"] == pytest.approx(30.0 / 20.0)


def test_ttc_is_capped_without_a_closing_leader_and_stops_at_the_collision() -> None:
    params = MetricParams(time_cap=10.0)
    # An opening gap (negative closing speed) and no leader: capped.
    trace = make_trace(
        3, gap=np.array([5.0, np.nan, 8.0]), closing_speed=np.array([-2, np.nan, -1])
    )
    assert compute_metrics(trace, params)["min_ttc"] == 10.0
    # The frames from the first collision on are left out (gap 0 there).
    trace = make_trace(
        4,
        gap=np.array([20.0, 10.0, 0.0, 0.0]),
        closing_speed=np.array([5.0, 5.0, 5.0, 0.0]),
        crashed=np.array([False, False, True, True]),
    )
    values = compute_metrics(trace, params)
    assert values["min_ttc"] == pytest.approx(2.0)
    assert values["collided"] == 1.0
    assert values["time_to_first_collision"] == pytest.approx(2 * DT)


def test_jerk_of_a_constant_jerk_speed_profile() -> None:
    t = np.arange(31) * DT
    jerk = 2.0  # [m/s³]
    speed = 20.0 + 0.5 * t + 0.5 * jerk * t**2
    values = compute_metrics(make_trace(31, speed=speed), MetricParams())
    assert values["jerk_rms"] == pytest.approx(jerk, rel=1e-9)
    assert values["mean_speed"] == pytest.approx(speed.mean())
    assert values["min_speed"] == pytest.approx(20.0)
    assert values["hard_brakes"] == 0.0


def test_hard_brakes_count_events_not_frames() -> None:
    accel = np.array([0, -5, -5, -5, 0, 0, -4.5, -4.5, 0, -3.9, 0], float)  # two events below −4
    speed = 25.0 + np.concatenate([[0.0], np.cumsum(accel * DT)])
    values = compute_metrics(make_trace(len(speed), speed=speed), MetricParams(hard_brake=-4.0))
    assert values["hard_brakes"] == 2.0


def test_lane_changes_per_km_distance_duration_offroad() -> None:
    n = 251  # 25 s at 20 m/s: 500 m
    lanes = [("0", "1", 1)] * 100 + [("0", "1", 2)] * 100 + [("0", "1", 1)] * 51
    on_road = np.ones(n, bool)
    on_road[10:15] = False
    values = compute_metrics(make_trace(n, lane=lanes, on_road=on_road), MetricParams())
    assert values["distance"] == pytest.approx(500.0)
    assert values["lane_changes_per_km"] == pytest.approx(2 / 0.5)
    assert values["duration"] == pytest.approx(25.0)
    assert values["offroad_time"] == pytest.approx(5 * DT)
    # Moving onto the next road segment is not a lane change.
    segments = [("0", "1", 1)] * 100 + [("1", "2", 0)] * 151
    assert compute_metrics(make_trace(n, lane=segments), MetricParams())["lane_changes_per_km"] == 0


def test_prediction_errors_give_rmse_ade_fde() -> None:
    rng = np.random.default_rng(0)
    errors = rng.uniform(0, 5, (7, 8))
    values = compute_metrics(make_trace(prediction_errors=errors), MetricParams())
    for horizon in (1, 2, 3, 4):
        expected = np.sqrt(np.mean(errors[:, 2 * horizon - 1] ** 2))
        assert values[f"pred_rmse_{horizon}s"] == pytest.approx(expected)
    assert values["pred_ade"] == pytest.approx(errors.mean())
    assert values["pred_fde"] == pytest.approx(errors[:, -1].mean())
    assert values["pred_count"] == 7.0
    assert math.isnan(compute_metrics(make_trace(), MetricParams())["pred_rmse_4s"])


def test_collision_kinds() -> None:
    car = (5.0, 2.0)
    assert classify_collision(4.5, 0.3, car, car) == "front"
    assert classify_collision(-4.8, -0.5, car, car) == "rear"
    assert classify_collision(1.0, 1.9, car, car) == "side"
    values = compute_metrics(
        make_trace(3, crashed=np.array([False, True, True]), collision_kind="rear"), MetricParams()
    )
    assert (values["collision_rear"], values["collision_front"], values["collision_kind"]) == (
        1.0,
        0.0,
        "rear",
    )


def test_ego_to_world_inverts_positions_to_frame() -> None:
    rng = np.random.default_rng(3)
    points = rng.normal(0, 30, (5, 8, 2))
    pose = (12.0, -3.0, 0.7)
    ego = positions_to_frame(points, np.array([pose[0], pose[1], pose[2]]))
    np.testing.assert_allclose(ego_to_world(ego, pose), points, atol=1e-9)


def test_metric_registry_refuses_duplicates_and_documents_every_metric() -> None:
    with pytest.raises(ValueError, match="registered already"):
        register_metric("collided", lambda t, p: 0.0, "1", "again", "safety")
    with pytest.raises(ValueError, match="identifiers"):
        register_metric("bad name", lambda t, p: 0.0, "1", "x", "safety")
    for metric in METRICS.values():
        assert metric.doc and metric.unit and metric.group
    assert set(METRICS) <= set(episode_columns())


# ---------------------------------------------------------------------- statistics


def test_bootstrap_ci_is_scipy_percentile_bootstrap() -> None:
    x = np.array([2.1, 3.4, 1.9, 5.0, 4.2, 3.3, 2.8, np.nan])
    mean, low, high, n = bootstrap_mean_ci(x, np.random.default_rng(7))
    finite = x[np.isfinite(x)]
    expected = stats.bootstrap(
        (finite,),
        np.mean,
        confidence_level=0.95,
        n_resamples=9999,
        method="percentile",
        rng=np.random.default_rng(7),
    ).confidence_interval
    assert n == 7 and mean == pytest.approx(finite.mean())
    assert (low, high) == pytest.approx((expected.low, expected.high))
    assert low < mean < high
    assert bootstrap_mean_ci([3.0, 3.0, 3.0])[:3] == (3.0, 3.0, 3.0)
    assert all(math.isnan(v) for v in bootstrap_mean_ci([np.nan])[:3])


def test_wilson_ci_matches_scipy_and_the_closed_form() -> None:
    k, n = 3, 10
    rate, low, high = wilson_ci(k, n)
    interval = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    assert (rate, low, high) == pytest.approx((0.3, interval.low, interval.high))
    z = stats.norm.ppf(0.975)
    p = k / n
    centre = (p + z**2 / (2 * n)) / (1 + z**2 / n)
    half = z / (1 + z**2 / n) * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    assert (low, high) == pytest.approx((centre - half, centre + half), rel=1e-9)
    assert wilson_ci(0, 4)[1] == 0.0 and wilson_ci(0, 4)[2] > 0.0


def _rows() -> list[dict]:
    rows = []
    speeds_a = [20.0, 22.0, 21.0, 25.0, 23.0]
    speeds_b = [21.5, 22.5, 23.0, 25.0, 26.0]
    for agent, speeds, crashes in (("a", speeds_a, [0, 1, 0, 0, 0]), ("b", speeds_b, [0] * 5)):
        for i, (speed, crash) in enumerate(zip(speeds, crashes, strict=True)):
            rows.append(
                {
                    "env": "highway-v0",
                    "agent": agent,
                    "density": "1.0",
                    "episode": i,
                    "seed": 100 + i,
                    "status": "ok",
                    "mean_speed": speed,
                    "collided": float(crash),
                    "time_to_first_collision": 3.0 if crash else math.nan,
                }
            )
    return rows


def test_summarize_uses_wilson_for_rates_and_drops_nan() -> None:
    rows = _rows()
    rows.append({**rows[0], "episode": 9, "seed": 999, "status": "failed", "mean_speed": ""})
    summary = {(r["agent"], r["metric"]): r for r in summarize(rows, seed=0)}
    collided = summary["a", "collided"]
    assert (collided["n"], collided["mean"], collided["failed"]) == (5, 0.2, 1)
    assert (collided["ci_low"], collided["ci_high"]) == pytest.approx(wilson_ci(1, 5)[1:])
    ttc = summary["a", "time_to_first_collision"]
    assert (ttc["n"], ttc["mean"]) == (1, 3.0)
    speed = summary["b", "mean_speed"]
    expected = bootstrap_mean_ci(
        [21.5, 22.5, 23.0, 25.0, 26.0], _rng(0, "highway-v0", "b", "1.0", "mean_speed")
    )
    assert (speed["mean"], speed["ci_low"], speed["ci_high"]) == pytest.approx(expected[:3])
    # Reproducible whatever the order of the rows.
    again = {(r["agent"], r["metric"]): r for r in summarize(rows[::-1], seed=0)}
    assert again["b", "mean_speed"] == speed


def test_paired_differences_on_common_seeds() -> None:
    rows = _rows()
    del rows[9]  # agent b lost seed 104: it drops out of the pair
    paired = paired_differences(rows, metrics=["mean_speed"], seed=0)
    assert len(paired) == 1
    (p,) = paired
    diffs = np.array([1.5, 0.5, 2.0, 0.0])
    assert (p["agent_a"], p["agent_b"], p["n"]) == ("a", "b", 4)
    assert p["mean_diff"] == pytest.approx(diffs.mean())
    expected = stats.bootstrap(
        (diffs,),
        np.mean,
        n_resamples=9999,
        method="percentile",
        rng=_rng(0, "highway-v0", "1.0", "a", "b", "mean_speed"),
    ).confidence_interval
    assert (p["ci_low"], p["ci_high"]) == pytest.approx((expected.low, expected.high))


# ---------------------------------------------------------------------- the CSV store


def test_escape_round_trips_tracebacks() -> None:
    text = 'Traceback (most recent call last):\n  File "x.py", line 1\r\nValueError: a\\nb, "c"'
    assert "\n" not in escape(text) and unescape(escape(text)) == text


def test_store_appends_whole_lines_and_cuts_a_partial_last_line(tmp_path) -> None:
    path = tmp_path / "episodes.csv"
    columns = ["env", "agent", "density", "episode", "status", "x", "error"]
    store = EpisodeStore(path, columns)
    assert store.open() == {}
    store.append(
        {"env": "e", "agent": "a", "density": "1.0", "episode": 0, "status": "ok", "x": 0.1}
    )
    store.append(
        {"env": "e", "agent": "a", "density": "1.0", "episode": 1, "status": "failed",
         "error": "Traceback:\n  line, with comma\nValueError: boom"}
    )  # fmt: skip
    store.close()
    with path.open("a") as handle:
        handle.write("e,a,1.0,2,ok,0.")  # a cut-off row
    store = EpisodeStore(path, columns)
    existing = store.open()
    assert sorted(k[3] for k in existing) == [0, 1]
    assert existing["e", "a", "1.0", 1]["error"].endswith("ValueError: boom")
    assert path.read_text().endswith("\n")
    store.append(
        {"env": "e", "agent": "a", "density": "1.0", "episode": 2, "status": "ok", "x": 2.5}
    )
    store.drop({("e", "a", "1.0", 1)})
    store.close()
    rows = read_episodes(path)
    assert [(r["episode"], r["x"]) for r in rows] == [("0", "0.1"), ("2", "2.5")]
    assert len(path.read_text().splitlines()) == 3
    with pytest.raises(ValueError, match="other columns"):
        EpisodeStore(path, [*columns, "y"]).open()


# ---------------------------------------------------------------------- provenance and resuming


def test_git_commit_is_the_checkout_commit_dirty_or_empty(tmp_path) -> None:
    import subprocess

    from scalenet_sim.evaluation.runner import git_commit

    assert git_commit(tmp_path) == ""  # not a checkout: empty, no error
    repo = tmp_path / "repo"
    repo.mkdir()

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(repo), *args], check=True, capture_output=True, text=True
        ).stdout.strip()

    git("init", "-q")
    (repo / "a.txt").write_text("1")
    git("add", "a.txt")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    head = git("rev-parse", "HEAD")
    assert git_commit(repo) == head
    (repo / "untracked.txt").write_text("x")
    assert git_commit(repo) == head  # untracked files do not make it dirty
    (repo / "a.txt").write_text("2")
    assert git_commit(repo) == head + "-dirty"
    commit = git_commit()  # this package's checkout, or "" when installed: never raises
    assert commit == "" or len(commit.removesuffix("-dirty")) == 40


def test_resuming_into_a_folder_with_an_older_header_is_refused(tmp_path) -> None:
    import json

    from scalenet_sim.evaluation import run_sweep

    config = SweepConfig(agents=("idle",), envs={"highway-v0": {"duration": 2}}, episodes=1)
    out = tmp_path / "old"
    out.mkdir()
    (out / "config.json").write_text(
        json.dumps({"config_hash": config.config_hash, "config": config.to_dict()})
    )
    new = ("git_commit", "traffic", "near_misses_per_km", "false_safe_rate")
    old_header = [c for c in episode_columns() if c not in new]
    text = ",".join(old_header) + "\n"
    (out / "episodes.csv").write_text(text)
    with pytest.raises(ValueError, match="another version of the evaluator") as error:
        run_sweep(config, out=out, progress=False, report=False)
    message = str(error.value)
    assert str(out / "episodes.csv") in message and "new --out folder" in message
    assert "git_commit" in message  # names what is missing
    assert (out / "episodes.csv").read_text() == text  # nothing migrated, nothing lost


def test_new_settings_keep_the_hash_of_older_configs() -> None:
    # The hash of the default config as computed before near_miss_* and power_* existed:
    # folders written then still resume (their config.json hash is unchanged).
    assert SweepConfig().config_hash == "de73e5bbb302da11"
    assert SweepConfig(power_width=0.1, power_relative=0.2).config_hash == "de73e5bbb302da11"
    assert SweepConfig(near_miss_ttc=2.0).config_hash != "de73e5bbb302da11"
    recorded = {k: v for k, v in SweepConfig().to_dict().items() if not k.startswith("near_")}
    assert SweepConfig().differences(recorded, "old") == []
    assert SweepConfig(near_miss_ttc=2.0).differences(recorded, "old") == [
        "near_miss_ttc: null in old, 2.0 now"
    ]


def test_agent_specs_with_keyword_arguments() -> None:
    from scalenet_sim.evaluation.config import format_agent_spec, parse_agent_spec
    from scalenet_sim.evaluation.episode import load_agent

    assert parse_agent_spec("planner-cv?headway=1.5&name=x") == (
        "planner-cv",
        {"headway": 1.5, "name": "x"},
    )
    assert format_agent_spec("a", {"z": 1, "b": True, "s": "1.0"}) == 'a?b=true&s="1.0"&z=1'
    config = SweepConfig(
        agents=("idm", "planner-cv?b=2&a=1", {"name": "idle", "action": [0, 1]}), episodes=1
    )
    assert config.agents == ("idm", "planner-cv?a=1&b=2", "idle?action=0", "idle?action=1")
    assert SweepConfig.from_dict(config.to_dict()) == config
    assert config.config_hash != config.replace(agents=("idm",)).config_hash
    assert {t.agent for t in config.tasks()} == set(config.agents)
    assert load_agent("idle?action=3").action == 3
    refused = r"agent 'idle\?speed=3': idle does not take the parameter 'speed'"
    with pytest.raises(ValueError, match=refused):
        load_agent("idle?speed=3")
    with pytest.raises(ValueError, match="does not take the parameter 'speed'"):
        check_agents(["idle?speed=3"])
    with pytest.raises(ValueError, match="is not KEY=VALUE"):
        SweepConfig(agents=("idle?3",))


def test_readme_metric_table_is_the_registry() -> None:
    from scalenet_sim.evaluation.report import _metric_table

    assert _metric_table() in (ROOT / "README.md").read_text(), (
        "README's metric table is out of date: paste scalenet_sim.evaluation.report._metric_table()"
    )


def test_power_analysis_of_paired_differences() -> None:
    from scalenet_sim.evaluation.stats import Z_95, episodes_needed, target_width

    rng = np.random.default_rng(0)
    collided_b = (rng.uniform(size=12) < 0.3).astype(float)
    speed_a = 20.0 + rng.normal(0, 1, 12)
    speed_b = speed_a + 0.5 + rng.normal(0, 2, 12)
    rows = []
    for s in range(12):
        rows.append(
            {
                "env": "e",
                "agent": "A",
                "density": "1.0",
                "seed": s,
                "episode": s,
                "status": "ok",
                "collided": 0.0,
                "mean_speed": speed_a[s],
                "wall_s": 2.0,
            }
        )
        rows.append({"env": "e", "agent": "B", "density": "1.0", "seed": s, "episode": s,
                     "status": "ok", "collided": collided_b[s], "mean_speed": speed_b[s],
                     "wall_s": 4.0})  # fmt: skip
    out = {p["metric"]: p for p in paired_differences(rows, metrics=["collided", "mean_speed"])}
    sd = np.std(collided_b, ddof=1)
    c = out["collided"]
    assert c["sd"] == pytest.approx(sd) and c["target_width"] == 0.05
    assert c["n_needed"] == math.ceil((Z_95 * sd / 0.05) ** 2)
    assert c["half_width"] == pytest.approx((c["ci_high"] - c["ci_low"]) / 2)
    assert c["wall_s_per_pair"] == 6.0
    assert c["core_hours_needed"] == pytest.approx(c["n_needed"] * 6.0 / 3600)
    m = out["mean_speed"]  # a metric with a unit: 10 % of A's mean by default
    assert m["target_width"] == pytest.approx(0.1 * speed_a.mean())
    sd = np.std(speed_b - speed_a, ddof=1)
    assert m["n_needed"] == math.ceil((Z_95 * sd / m["target_width"]) ** 2)
    power = {"width": 0.1, "widths": {"mean_speed": 0.5}}
    again = {p["metric"]: p for p in paired_differences(rows, power=power)}
    assert again["mean_speed"]["target_width"] == 0.5
    assert again["collided"]["target_width"] == 0.1
    # The formula and its edges.
    assert episodes_needed(0.5, 0.05) == math.ceil((Z_95 * 10) ** 2) == 385
    assert math.isnan(episodes_needed(0.0, 0.05))  # no variation seen: no estimate
    assert episodes_needed(0.01, 1.0) == 2
    assert target_width("false_safe_rate", 7.0) == 0.05
    assert math.isnan(target_width("mean_speed", 0.0))


def _frontier_rows(seeds: int = 20) -> list[dict]:
    """Two families over g = 1, 2, 3: speeds 10, 20, 30 m/s; B has 1 near miss/km fewer."""
    rng = np.random.default_rng(1)
    rows = []
    for s in range(seeds):
        noise = rng.normal(0, 0.3)  # the seed's traffic: shared by every agent (paired)
        for family, offset in (("fam-a", 0.0), ("fam-b", -1.0)):
            for g, speed in ((1, 10.0), (2, 20.0), (3, 30.0)):
                rows.append(
                    {
                        "env": "e", "agent": f"{family}?g={g}", "density": "2.0", "seed": s,
                        "episode": s, "status": "ok", "mean_speed": speed,
                        "near_misses_per_km": 4.0 - g + offset + noise, "wall_s": 1.0,
                    }
                )  # fmt: skip
    return rows


def test_frontier_area_between_two_families_with_a_paired_ci() -> None:
    from scalenet_sim.evaluation.stats import frontier_areas, frontier_points

    rows = _frontier_rows()
    assert set(frontier_points(rows)) == {("e", "2.0", "fam-a"), ("e", "2.0", "fam-b")}
    (area,) = frontier_areas(rows, seed=0, resamples=200)
    assert (area["family_a"], area["family_b"], area["n"]) == ("fam-a", "fam-b", 20)
    assert area["area"] == pytest.approx(-20.0)  # −1 /km over 20 m/s of shared speed range
    assert area["mean_gap"] == pytest.approx(-1.0)
    assert (area["x_low"], area["x_high"]) == (10.0, 30.0)
    # The noise is shared by both families on a seed: the paired CI is (nearly) a point.
    assert area["ci_low"] == pytest.approx(-20.0, abs=1e-6)
    assert area["ci_high"] == pytest.approx(-20.0, abs=1e-6)
    # Agents without keyword arguments are no frontier.
    assert frontier_areas([{**r, "agent": "plain"} for r in rows]) == []
    # Frontiers whose speed ranges do not overlap have no area, and so no interval either.
    apart = [
        {**r, "mean_speed": r["mean_speed"] + (100.0 if r["agent"].startswith("fam-b") else 0.0)}
        for r in rows
    ]
    (none,) = frontier_areas(apart, seed=0, resamples=50)
    assert math.isnan(none["area"]) and math.isnan(none["ci_low"]) and math.isnan(none["ci_high"])
    assert isinstance(none["x_low"], float) and none["x_low"] > none["x_high"]


def test_report_writes_power_columns_and_the_frontier(tmp_path) -> None:
    import csv
    import json

    from scalenet_sim.evaluation import write_report

    config = SweepConfig(agents=("idle",), episodes=1)
    rows = _frontier_rows(6)
    columns = episode_columns()
    numeric = [m for m, d in METRICS.items() if d.aggregate != "category"]
    for r in rows:
        r.update({m: r.get(m, 0.0) for m in numeric}, config_hash=config.config_hash)
    with EpisodeStore(tmp_path / "episodes.csv", columns) as store:
        store.open()
        for r in rows:
            store.append(r)
    saved = {"config_hash": config.config_hash, "config": {**config.to_dict(), "power_width": 0.1}}
    (tmp_path / "config.json").write_text(json.dumps(saved))
    written = write_report(tmp_path)
    assert {"frontier.csv", "frontier.png", "paired.csv"} <= set(written)
    with (tmp_path / "paired.csv").open() as handle:
        paired = list(csv.DictReader(handle))
    assert {"sd", "half_width", "target_width", "n_needed", "core_hours_needed"} <= set(paired[0])
    collided = [p for p in paired if p["metric"] == "collided"]
    assert collided and all(float(p["target_width"]) == 0.1 for p in collided)
    report = (tmp_path / "report.md").read_text()
    assert "## Safety–efficiency frontiers" in report and "seeds needed" in report
