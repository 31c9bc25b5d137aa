"""What the stabilised learner costs per step: SB3's DQN against ``agents.dqn.DoubleDQN``.

For ``dqn-graph-50k`` (SB3's DQN, a copy of the target every 50 steps) and ``dqn-graph-50k-st``
(Double DQN, a Polyak target every step, a decaying learning rate), on the graph observation
and ``GraphPredictionExtractor`` of the ablation: the time of one gradient step (batch 32,
from a replay buffer of random observations of the training env's space), of one Polyak update
of the target network, and of one greedy action. Alternating rounds, torch on one thread; the
median over rounds. Writes ``results/rl/dqn_step.json``.

    python benchmarks/dqn_step.py [--rounds 5] [--steps 50]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from agents.agent_files import _SpacesEnv
from agents.rl import SHIPPED_AGENTS, SB3Agent
from agents.rl_config import algorithm_kwargs, model_class, rl_agent_config, run_policy_kwargs

AGENTS = ("dqn-graph-50k", "dqn-graph-50k-st")
OUT = Path(__file__).resolve().parent / "results" / "rl" / "dqn_step.json"


def _model(name: str, observation_space, action_space):
    config = rl_agent_config(name)
    arguments = {**algorithm_kwargs(config), "learning_starts": 0}
    model = model_class(config)(
        "MultiInputPolicy",
        _SpacesEnv(observation_space, action_space),
        policy_kwargs=run_policy_kwargs(config),
        seed=0,
        **arguments,
    )
    model._setup_learn(10_000)
    for _ in range(300):
        obs, nxt = observation_space.sample(), observation_space.sample()
        model.replay_buffer.add(
            {k: v[None] for k, v in obs.items()},
            {k: v[None] for k, v in nxt.items()},
            np.array([1]),
            np.array([0.5]),
            np.array([False]),
            [{}],
        )
    return model, obs


def _time(function, steps: int) -> float:
    started = time.perf_counter()
    for _ in range(steps):
        function()
    return (time.perf_counter() - started) / steps * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    from stable_baselines3.common.utils import polyak_update

    reference = SB3Agent(SHIPPED_AGENTS / "dqn-graph-50k").model
    spaces = (reference.observation_space, reference.action_space)
    models = {name: _model(name, *spaces) for name in AGENTS}
    times: dict[str, dict[str, list[float]]] = {
        name: {"train_step_ms": [], "polyak_ms": [], "predict_ms": []} for name in AGENTS
    }
    for _ in range(args.rounds):
        for name, (model, obs) in models.items():
            times[name]["train_step_ms"].append(_time(lambda m=model: m.train(1, 32), args.steps))
            times[name]["polyak_ms"].append(
                _time(
                    lambda m=model: polyak_update(
                        m.q_net.parameters(), m.q_net_target.parameters(), 0.005
                    ),
                    args.steps,
                )
            )
            times[name]["predict_ms"].append(
                _time(lambda m=model, o=obs: m.predict(o, deterministic=True), args.steps)
            )
    medians = {
        name: {key: statistics.median(values) for key, values in rows.items()}
        for name, rows in times.items()
    }
    plain, stable = (medians[name] for name in AGENTS)
    result = {
        "machine": platform.processor() or platform.machine(),
        "torch_threads": 1,
        "rounds": args.rounds,
        "steps_per_round": args.steps,
        "median_ms": medians,
        "stable_over_plain_train_step": stable["train_step_ms"] / plain["train_step_ms"],
        "note": "SB3's DQN copies the target every 50 steps (its per-step cost ~polyak_ms / 50); "
        "the stable recipe runs one Polyak update every step",
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
