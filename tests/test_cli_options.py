"""The CLI options come from the config dataclasses: every field documented, flagged, defaulted."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import re
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest

from agents.rl import TrainAgentConfig
from scalenet_sim.cli import build_parser, main
from scalenet_sim.cliargs import add_dataclass_arguments, dataclass_kwargs, field_docs, field_help
from scalenet_sim.data.generate import GenerationConfig
from scalenet_sim.training import TrainConfig

ROOT = Path(__file__).resolve().parents[1]

#: (sub-command, config class, fields whose flags are hand-written adapters).
CONFIG_COMMANDS = [
    ("generate-data", GenerationConfig, set()),
    ("train", TrainConfig, {"epochs", "lr", "init_from"}),
    ("train-agent", TrainAgentConfig, set()),
]
#: Fields deliberately without a flag, per config class (none at present).
NOT_EXPOSED: dict[type, set[str]] = {GenerationConfig: set(), TrainConfig: set(),
                                     TrainAgentConfig: set()}  # fmt: skip


def _subparser(command: str) -> argparse.ArgumentParser:
    parser = build_parser()
    (commands,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return commands.choices[command]


def _squash(text: str) -> str:
    """Help text without whitespace: argparse re-wraps lines (and breaks at hyphens)."""
    return re.sub(r"\s+", "", text)


@pytest.mark.parametrize(("command", "cls", "adapted"), CONFIG_COMMANDS)
def test_every_config_field_has_a_docstring_and_a_flag(command, cls, adapted) -> None:
    docs = field_docs(cls)
    sub = _subparser(command)
    dests = {a.dest for a in sub._actions}
    for item in dataclasses.fields(cls):
        assert docs.get(item.name), f"{cls.__name__}.{item.name} has no docstring"
        if item.name not in NOT_EXPOSED[cls]:
            assert item.name in dests, f"{command} has no flag for {cls.__name__}.{item.name}"
    help_text = _squash(sub.format_help())
    for item in dataclasses.fields(cls):
        if item.name in adapted or item.name in NOT_EXPOSED[cls]:
            continue
        assert _squash(field_help(cls, item.name)) in help_text, item.name


@pytest.mark.parametrize("command", ["generate-data", "train", "train-agent", "sweep", "demo"])
def test_help_of_each_sub_command_works(command, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([command, "--help"])
    assert exit_info.value.code == 0
    assert f"usage: scalenet-sim {command}" in capsys.readouterr().out


def test_sweep_help_takes_the_sweep_config_field_docstrings() -> None:
    from scalenet_sim.evaluation import SweepConfig

    text = _squash(_subparser("sweep").format_help())
    for name in ("agents", "densities", "episodes", "seed", "videos"):
        assert _squash(field_help(SweepConfig, name)) in text, name


def _captured(monkeypatch, argv: list[str]) -> dict:
    """What ``main(argv)`` hands to generate_dataset / train / train_agent (which are faked)."""
    import agents.rl
    import scalenet_sim.data.generate
    import scalenet_sim.training

    calls: dict = {}

    def fake(name):
        def record(config, out, **kwargs):
            calls.update(function=name, config=config, out=str(out), **kwargs)
            return {"splits": {}} if name == "generate_dataset" else {}

        return record

    monkeypatch.setattr(scalenet_sim.data.generate, "generate_dataset", fake("generate_dataset"))
    monkeypatch.setattr(scalenet_sim.training, "train", fake("train"))
    monkeypatch.setattr(agents.rl, "train_agent", fake("train_agent"))
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    return calls


def test_unset_flags_give_the_dataclass_defaults(monkeypatch) -> None:
    calls = _captured(monkeypatch, ["generate-data", "--out", "d"])
    assert calls["config"] == GenerationConfig()
    assert (calls["workers"], calls["progress"]) == (1, True)
    calls = _captured(monkeypatch, ["train", "--data", "x", "--out", "o"])
    assert calls["config"] == TrainConfig(data="x")
    assert (calls["resume"], calls["progress"]) == (False, True)
    calls = _captured(monkeypatch, ["train-agent", "--out", "o"])
    assert calls["config"] == TrainAgentConfig()
    assert (calls["vec_env"], calls["resume"], calls["progress"]) == ("subproc", False, True)


def test_the_flag_names_users_know_map_to_the_fields(monkeypatch) -> None:
    calls = _captured(monkeypatch, [
        "generate-data", "--out", "d", "--env", "merge-v0", "--rollouts", "5", "--seed", "3",
        "--duration", "12.5", "--simulation-frequency", "12", "--vehicles-count", "5,9",
        "--vehicles-density", "1.5", "--lanes-count", "2,4", "--congested-fraction", "0.5",
        "--congested-speed", "3,7", "--congested-density", "2.2,2.8", "--workers", "2",
        "--no-progress",
    ])  # fmt: skip
    assert calls["config"] == GenerationConfig(
        env_id="merge-v0", rollouts=5, seed=3, duration=12.5, simulation_frequency=12,
        vehicles_count=(5, 9), vehicles_density=(1.5, 1.5), lanes_count=(2, 4),
        congested_fraction=0.5, congested_speed=(3.0, 7.0), congested_density=(2.2, 2.8),
    )  # fmt: skip
    assert (calls["workers"], calls["progress"]) == (2, False)
    calls = _captured(monkeypatch, [
        "train", "--data", "x", "--out", "o", "--model", "vlstm", "--model-config",
        '{"hidden": 8}', "--epochs", "3", "--epochs2", "0", "--lr", "0.01", "--lr2", "0.001",
        "--decay", "0", "--batch-size", "4", "--epoch-windows", "100", "--balance", "none",
        "--include-crash", "--seed", "7", "--device", "cuda", "--init-from", "a",
        "--init-from", "b", "--population-weights", '{"default": 4, "aggressive": 0.5}',
        "--resume", "--no-progress",
    ])  # fmt: skip
    assert calls["config"] == TrainConfig(
        data="x", model="vlstm", model_config={"hidden": 8}, epochs=(3, 0), lr=(0.01, 0.001),
        decay=0.0, batch_size=4, epoch_windows=100, balance="none", include_crash=True, seed=7,
        device="cuda", init_from=("a", "b"), population_weights={"default": 4, "aggressive": 0.5},
    )  # fmt: skip
    assert (calls["resume"], calls["progress"]) == (True, False)
    calls = _captured(monkeypatch, [
        "train-agent", "--out", "o", "--algo", "dqn", "--obs", "kinematics", "--predictor", "cv",
        "--timesteps", "100", "--n-envs", "1", "--vec-env", "dummy", "--seed", "4",
        "--duration", "10", "--vehicles-count", "3,5", "--vehicles-density", "1,2",
        "--eval-freq", "50", "--eval-episodes", "2", "--device", "cuda", "--resume",
        "--no-progress",
    ])  # fmt: skip
    assert calls["config"] == TrainAgentConfig(
        algo="dqn", obs="kinematics", predictor="cv", total_timesteps=100, n_envs=1, seed=4,
        duration=10, vehicles_count=(3, 5), vehicles_density=(1.0, 2.0), eval_freq=50,
        eval_episodes=2, device="cuda",
    )  # fmt: skip
    assert (calls["vec_env"], calls["resume"], calls["progress"]) == ("dummy", True, False)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["generate-data", "--out", "d", "--vehicles-count", "1,2,3"],
         "argument --vehicles-count: expected LO,HI or a single value; got '1,2,3'"),
        (["generate-data", "--out", "d", "--vehicles-count", "a,b"],
         "argument --vehicles-count: expected int values LO,HI; got 'a,b'"),
        (["train", "--data", "x", "--out", "o", "--model", "foo"],
         "argument --model: invalid choice: 'foo' (choose from 'scalenet', 'vlstm', 'cslstm')"),
        (["train-agent", "--out", "o", "--algo", "sac"],
         "argument --algo: invalid choice: 'sac' (choose from 'ppo', 'dqn')"),
        (["train-agent", "--out", "o", "--duration", "2.5"],
         "argument --duration: invalid int value: '2.5'"),
        (["train", "--data", "x", "--out", "o", "--model-config", "[1]"],
         "argument --model-config: expected a JSON object"),
    ],
)  # fmt: skip
def test_bad_values_are_refused_naming_the_flag(argv, message, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def _readme_commands() -> list[list[str]]:
    """Every ``scalenet-sim ...`` command in the README's code blocks, without placeholders."""
    text = (ROOT / "README.md").read_text()
    commands = []
    for language, block in re.findall(r"```([a-z]*)\n(.*?)```", text, flags=re.S):
        if language not in ("", "bash", "sh", "shell"):
            continue
        for line in block.replace("\\\n", " ").splitlines():
            for part in re.split(r"&&|;", line.split(" #")[0]):
                if "scalenet-sim " not in part:
                    continue
                words = shlex.split(part.replace("$m", "scalenet"))
                if "scalenet-sim" in words and "..." not in words:
                    commands.append(words[words.index("scalenet-sim") + 1 :])
    return commands


def test_the_readme_commands_parse() -> None:
    commands = _readme_commands()
    assert len(commands) >= 15  # the quick start, data, training, agents, sweeps, the study
    parser = build_parser()
    for argv in commands:
        try:
            parser.parse_args(argv)
        except SystemExit:
            pytest.fail(f"README command does not parse: scalenet-sim {shlex.join(argv)}")


# ---------------------------------------------------------------------- the helper itself


@dataclass(frozen=True)
class _Example:
    name: str
    """A required field (no default)."""
    mode: Literal["fast", "slow"] = "fast"
    """How to run, 100 % of the time: ``fast`` or ``slow``."""
    size: tuple[float, float] = (1.0, 2.0)
    """Range [m]."""
    verbose: bool = False
    """Print more."""
    colour: bool = True
    """Colour the output."""
    limit: int | None = None
    """At most this many (:func:`~os.path.join`)."""


def test_the_helper_reads_docstrings_hints_and_defaults() -> None:
    parser = argparse.ArgumentParser()
    assert add_dataclass_arguments(parser, _Example, rename={"limit": "--max"}) == [
        "name", "mode", "size", "verbose", "colour", "limit",
    ]  # fmt: skip
    args = parser.parse_args(["--name", "a", "--size", "3", "--verbose", "--no-colour"])
    assert _Example(**dataclass_kwargs(_Example, args)) == _Example(
        name="a", size=(3.0, 3.0), verbose=True, colour=False
    )
    args = parser.parse_args(["--name", "a", "--mode", "slow", "--max", "4"])
    assert dataclass_kwargs(_Example, args)["limit"] == 4
    text = _squash(parser.format_help())
    assert _squash("How to run, 100 % of the time: fast or slow. (default: fast)") in text
    assert _squash("Range [m]. (default: 1.0,2.0)") in text
    assert _squash("At most this many (join).") in text
    with contextlib.redirect_stderr(io.StringIO()), pytest.raises(SystemExit):
        parser.parse_args(["--mode", "fast"])  # --name is required


def test_an_undocumented_field_is_refused() -> None:
    @dataclass
    class Undocumented:
        size: int = 1

    with pytest.raises(ValueError, match=r"Undocumented.size has no docstring"):
        add_dataclass_arguments(argparse.ArgumentParser(), Undocumented)
