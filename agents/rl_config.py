"""What an RL training run is: :class:`TrainAgentConfig` and every hyper-parameter it implies.

The algorithm's arguments are :func:`hyperparameters` (the run's ``learning_rate`` and ``gamma``
plus :data:`ALGO_SETTINGS`), the policy's are :func:`policy_kwargs` (the features extractor and
the network sizes); an agent's recipe records both (:mod:`agents.agent_files`), so an agent is
rebuilt from exactly what trained it, and :func:`algorithm_arguments` records every constructor
argument in full, SB3's defaults included.

Observation kinds (``obs``), all on :class:`envs.ScaleNetObservation`'s Dict:

``kinematics``          highway-env's own (Kinematics) observation, :class:`~agents.extractors.
                        KinematicsExtractor`; on the batched path no predictor runs.
``graph``               the scene graph, :class:`~agents.extractors.GraphPredictionExtractor`
                        with ``use_predictions=False`` (it never reads the prediction keys); on
                        the batched path no predictor runs in training (``predictions`` stay 0
                        with ``prediction_mask`` False).
``graph+predictions``   the same extractor on the graph and ``predictor``'s trajectories
                        (``cv``, ``scalenet``, a checkpoint, or ``oracle``).

:data:`RL_AGENTS` names the agents of the ablation (``dqn-graph``, ``dqn-pred``, …) by the config
that trains each. A recipe written before a field existed reads that field as
:data:`LEGACY_FIELDS` says (:meth:`TrainAgentConfig.from_dict`), so an older run keeps its
behaviour.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import json
import math
from pathlib import Path
from typing import Any, Literal, get_args

from agents.base import AGENT_ENV_CONFIG
from scalenet_sim.gym_ids import NAMESPACE, TRAFFIC_IDS

__all__ = [
    "ALGOS",
    "ALGO_SETTINGS",
    "DEFAULT_ENV_ID",
    "LEGACY_FIELDS",
    "OBS_KINDS",
    "RL_AGENTS",
    "SHIPPED_AGENTS",
    "SPEED_BAND",
    "TRAIN_ENV_ID",
    "LinearRate",
    "TrainAgentConfig",
    "algo_class",
    "algorithm_arguments",
    "algorithm_kwargs",
    "describe_policy_kwargs",
    "hyperparameters",
    "learning_rate_argument",
    "model_class",
    "policy_kwargs",
    "rl_agent_config",
    "run_policy_kwargs",
    "shipped_agent_names",
    "speed_range_of",
    "training_env_ids",
    "training_seed_of",
]

ObsKind = Literal["kinematics", "graph", "graph+predictions"]
Algo = Literal["ppo", "dqn"]
OBS_KINDS: tuple[str, ...] = get_args(ObsKind)
ALGOS: tuple[str, ...] = get_args(Algo)
#: The training env of the runs before ``env_id`` was a field (highway-v0 traffic, 10 Hz).
TRAIN_ENV_ID = f"{NAMESPACE}/highway-random-density-v0"
#: The default training env: the interacting-traffic family on highway-fast (its 5 Hz simulation,
#: no NPC-NPC collision checks), where that family is registered.
DEFAULT_ENV_ID = (
    f"{NAMESPACE}/highway-interactive-fast-v0"
    if "highway-interactive-fast-v0" in TRAFFIC_IDS
    else TRAIN_ENV_ID
)
#: Seed of the first evaluation episode: evaluation ``k`` of every run replays the same episodes.
EVAL_SEED = 10_000


@dataclasses.dataclass
class TrainAgentConfig:
    """One RL training run (recorded as ``config.json`` next to the model).

    Traffic is drawn per episode by :class:`envs.RandomDensity` (``vehicles_count`` and
    ``vehicles_density`` ranges) on ``env_id``, with the evaluation action set-points
    (:data:`agents.AGENT_ENV_CONFIG`). Read a recorded config with :meth:`from_dict`.
    """

    algo: Algo = "ppo"
    """Stable-Baselines3 algorithm."""
    obs: ObsKind = "graph+predictions"
    """What the policy observes: the env's kinematics, the scene graph, or graph + predictions."""
    predictor: str = "scalenet"
    """Predictor of the trajectories in a ``graph+predictions`` observation (else unused)."""
    total_timesteps: int = 20_000
    """Environment steps of the run [steps, all envs together]."""
    n_envs: int = 2
    """Parallel training envs."""
    seed: int = 0
    """Seeds the algorithm; training env i first resets with seed + i (evaluation: eval_seed)."""
    duration: int = 30
    """Episode length [s]."""
    vehicles_count: tuple[int, int] = (10, 30)
    """Range of highway-env ``vehicles_count``, drawn per episode."""
    vehicles_density: tuple[float, float] = (0.5, 2.5)
    """Range of highway-env ``vehicles_density``, drawn per episode."""
    eval_freq: int = 2_000
    """Steps between evaluations and checkpoints [steps, all envs together]; the end is one too."""
    eval_episodes: int = 5
    """Episodes per evaluation: the same seeded ones every time (curve.csv, curve.png)."""
    learning_rate: float = 5e-4
    """Learning rate of the algorithm's optimiser."""
    gamma: float = 0.8
    """Discount factor."""
    collision_penalty: float = 0.0
    """Extra reward ``-collision_penalty`` on the step that crashes the ego, in the training envs
    only (:class:`agents.rl.CollisionPenalty`): the learning-curve evaluations, their returns and
    the study score highway-env's own reward. 0: highway-env's reward unchanged."""
    reward_speed_range: tuple[float, float] | None = None
    """[m/s] the speed band of highway-env's ``high_speed_reward`` term in the training envs
    only (:class:`agents.rl.SpeedRangeReward`): the term rises linearly from 0 at the first
    speed to 1 at the second. None: the env's own (``reward_speed_range`` [20, 30], which pays
    nothing below 20 m/s). Evaluations and the study score highway-env's own reward."""
    learning_rate_final: float | None = None
    """The learning rate at the end of the run, reached linearly from ``learning_rate``
    (:class:`LinearRate`); None: constant."""
    double_q: bool = False
    """DQN only: Double DQN's TD target (van Hasselt, Guez & Silver 2016; :class:`agents.dqn.
    DoubleDQN`): the online network picks the next action, the target network values it. Off:
    SB3's DQN, whose target takes the target network's max and so overestimates."""
    target_update_interval: int | None = None
    """DQN only: steps between updates of the target network; None: :data:`ALGO_SETTINGS`'
    (highway-env's 50)."""
    tau: float = 1.0
    """DQN only: the target update's coefficient, target ← τ·online + (1 − τ)·target at each
    update (1: a copy; below 1 with ``target_update_interval`` 1: Polyak averaging)."""
    relative_velocity: bool = False
    """Graph kinds only: every slot's input to the features extractor also holds its velocity
    minus the ego's, the signed closing speed (:class:`agents.extractors.GraphPredictionExtractor`).
    Kinematics' rows are relative to the ego already; off: the graph's own velocities only."""
    leader_readout: bool = False
    """Graph kinds only: the features extractor's read-out also holds the vehicle ahead in the
    ego's lane (its input row, its embedding, a presence flag; :class:`agents.extractors.
    GraphPredictionExtractor`), which Kinematics' MLP reads at a fixed row; off: attention and
    max pooling over every slot only."""
    nearest_ahead: int | None = None
    """Graph kinds only: the features extractor is :class:`agents.extractors.
    NearestAheadExtractor`, the graph's ``nearest_ahead`` nearest vehicles ahead at fixed rows
    (Kinematics' field of view and read-out; 4 with the ego is Kinematics' ``vehicles_count``
    5), flattened into the policy's [256, 256] MLP as the kinematics agent's rows are; with
    predictions, each row also holds its vehicle's predicted motion. None: the graph extractor
    (:class:`agents.extractors.GraphPredictionExtractor`)."""
    nearest_ahead_scaling: Literal["graph", "kinematics"] = "graph"
    """``nearest_ahead`` only: the rows' numbers. ``graph``: ego frame, x / 50 m (the sensing
    radius), y / 10 m, velocities relative to the ego's and own / 30 m/s; ``kinematics``:
    highway-env's Kinematics numbers (world-frame offsets x / 200 m, y / 12 m, relative
    velocities / 80 m/s, the ego row its world position and velocity, all clipped to [−1, 1];
    :data:`agents.extractors.KINEMATICS_RANGE`), so that only the graph's 50 m reach differs
    from the kinematics agent's rows."""
    lanes_count: int | None = None
    """The training road's lanes (highway-env's ``lanes_count``); None: the training id's own
    (highway-fast-v0's 3 for the ``-fast`` ids, highway-v0's 4 for the others). The study's
    ``highway-interactive-v0`` has 4: with 4 here an agent trains on the road it is evaluated
    on (highway-env normalises Kinematics' lateral column by the road's width, so the kinematics
    agent's inputs otherwise shift between training and the study;
    ``benchmarks/results/rl/stopping-rule-lanes3.md``). ``nearest_ahead_scaling`` "kinematics"
    follows it (its y range is 4 m per lane)."""
    graph_radius: float | None = None
    """Graph kinds only: the training envs' sensing radius [m] (:class:`envs.ScaleNetObservation`'s
    ``radius``: the graph's nodes are the vehicles this close to the ego); None: the wrapper's 50
    m. A sweep of such an agent must sense as far (its ``radius``): the study's sweeps use 50 m.
    With ``nearest_ahead`` and ``nearest_ahead_scaling`` "kinematics", 200 m gives the rows
    Kinematics' own reach (``x`` within ±5 × 40 m/s)."""
    device: str = "cpu"
    """Torch device of the policy: ``cpu`` or ``cuda``."""
    env_id: str = DEFAULT_ENV_ID
    """Training (and learning-curve evaluation) env: a ``scalenet_sim/`` random-density id."""
    batched_prediction: bool = True
    """Predict for all training envs in one pass in the main process (envs.ScaleNetVecEnv);
    off: each env predicts for itself, in its own process. The oracle is always per-env."""
    skip_inner_observation: bool = True
    """Skip highway-env's own (Kinematics) observation for the graph kinds, which never read it."""
    eval_seed: int = EVAL_SEED
    """Evaluation episode k resets with seed eval_seed + k: every evaluation replays them."""
    warmup_redraws: int = 10
    """The training env's ``warmup_redraws`` (:class:`envs.ScaleNetObservation`), where its id
    has a warm-up: a scene whose warm-up crashed the ego is drawn anew. Runs recorded before
    this field had none (0): their training episodes followed the crashed starts."""
    oracle_range: float | None = None
    """``predictor="oracle"`` only: the training envs' oracle simulates only the vehicles within
    this distance [m] of the tracked ones (:class:`envs.ScaleNetObservation`'s ``oracle_range``:
    its futures' error against the whole road is measured in
    ``benchmarks/results/oracle_range.json``); None: the whole road (exact, slower). Evaluation
    (the study) always uses the exact oracle."""

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}; got {self.algo!r}")
        if self.obs not in OBS_KINDS:
            raise ValueError(f"obs must be one of {OBS_KINDS}; got {self.obs!r}")
        for name in ("total_timesteps", "n_envs", "duration", "eval_freq", "eval_episodes"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer; got {value!r}")
        for name in (
            "batched_prediction",
            "skip_inner_observation",
            "relative_velocity",
            "leader_readout",
        ):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False; got {getattr(self, name)!r}")
        if isinstance(self.eval_seed, bool) or not isinstance(self.eval_seed, int):
            raise ValueError(f"eval_seed must be an integer; got {self.eval_seed!r}")
        penalty = self.collision_penalty
        if isinstance(penalty, bool) or not isinstance(penalty, (int, float)):
            raise ValueError(f"collision_penalty must be a number >= 0; got {penalty!r}")
        if not math.isfinite(penalty) or penalty < 0:
            raise ValueError(f"collision_penalty must be a finite number >= 0; got {penalty!r}")
        self.collision_penalty = float(penalty)
        if self.reward_speed_range is not None:
            self.reward_speed_range = speed_range_of(self.reward_speed_range)
        if self.relative_velocity and self.obs == "kinematics":
            raise ValueError(
                "relative_velocity is a setting of the graph kinds' features extractor; the "
                "kinematics observation is relative to the ego already (got obs 'kinematics')"
            )
        if self.leader_readout and self.obs == "kinematics":
            raise ValueError(
                "leader_readout is a setting of the graph kinds' features extractor; the "
                "kinematics MLP reads the vehicle ahead at a fixed row already (got obs "
                "'kinematics')"
            )
        self._check_nearest_ahead()
        self._check_learner()
        if self.oracle_range is not None:
            if self.predictor != "oracle" or self.obs != "graph+predictions":
                raise ValueError(
                    "oracle_range is a setting of the oracle's look-ahead: it needs obs "
                    f"'graph+predictions' and predictor 'oracle' (got obs {self.obs!r}, predictor "
                    f"{self.predictor!r})"
                )
            limit = self.oracle_range
            if isinstance(limit, bool) or not isinstance(limit, int | float) or not limit > 0:
                raise ValueError(f"oracle_range must be a distance > 0 [m] or None; got {limit!r}")
            if not math.isfinite(limit):
                raise ValueError(f"oracle_range must be finite (None: the whole road); got {limit}")
            self.oracle_range = float(limit)
        radius = self.graph_radius
        if radius is not None:
            if isinstance(radius, bool) or not isinstance(radius, int | float):
                raise ValueError(f"graph_radius must be a distance > 0 [m] or None; got {radius!r}")
            if not math.isfinite(radius) or radius <= 0:
                raise ValueError(f"graph_radius must be a finite distance > 0 [m]; got {radius!r}")
            if self.obs == "kinematics":
                raise ValueError(
                    "graph_radius is the graph kinds' sensing radius; the kinematics agent reads "
                    "highway-env's own rows (got obs 'kinematics')"
                )
            self.graph_radius = float(radius)
        lanes = self.lanes_count
        if lanes is not None and (
            isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1
        ):
            raise ValueError(f"lanes_count must be a positive integer or None; got {lanes!r}")
        redraws = self.warmup_redraws
        if isinstance(redraws, bool) or not isinstance(redraws, int) or redraws < 0:
            raise ValueError(f"warmup_redraws must be an integer >= 0; got {redraws!r}")
        if not _takes_density_ranges(self.env_id):
            raise ValueError(
                f"env_id must be a registered {NAMESPACE}/ id that draws vehicles_count and "
                f"vehicles_density per episode ({', '.join(training_env_ids())}); "
                f"got {self.env_id!r}"
            )
        self.vehicles_count = tuple(int(v) for v in self.vehicles_count)
        self.vehicles_density = tuple(float(v) for v in self.vehicles_density)

    def _check_nearest_ahead(self) -> None:
        """Refuse a ``nearest_ahead`` that is not a row count, or beside the graph extractor's."""
        rows = self.nearest_ahead
        if rows is None:
            if self.nearest_ahead_scaling != "graph":
                raise ValueError(
                    "nearest_ahead_scaling is a setting of nearest_ahead's rows; got "
                    f"nearest_ahead_scaling {self.nearest_ahead_scaling!r} without nearest_ahead"
                )
            return
        if isinstance(rows, bool) or not isinstance(rows, int) or rows < 1:
            raise ValueError(f"nearest_ahead must be a positive integer or None; got {rows!r}")
        if self.obs == "kinematics":
            raise ValueError(
                "nearest_ahead is a setting of the graph kinds' features extractor; the "
                "kinematics agent reads highway-env's own rows (got obs 'kinematics')"
            )
        scaling = self.nearest_ahead_scaling
        if scaling not in ("graph", "kinematics"):
            raise ValueError(
                f"nearest_ahead_scaling must be 'graph' or 'kinematics'; got {scaling!r}"
            )
        for name in ("relative_velocity", "leader_readout"):
            if getattr(self, name):
                raise ValueError(
                    f"{name} is a setting of the graph extractor, which nearest_ahead replaces "
                    "(its rows hold the closing speed, and the vehicle ahead is its first row "
                    f"in the ego's lane); got nearest_ahead {rows} with {name} True"
                )

    def _check_learner(self) -> None:
        """Refuse learner settings that are out of range or that the algorithm does not have."""
        final = self.learning_rate_final
        if final is not None:
            if isinstance(final, bool) or not isinstance(final, int | float):
                raise ValueError(f"learning_rate_final must be a number > 0 or None; got {final!r}")
            if not math.isfinite(final) or final <= 0:
                raise ValueError(f"learning_rate_final must be a finite number > 0; got {final!r}")
            self.learning_rate_final = float(final)
        if not isinstance(self.double_q, bool):
            raise ValueError(f"double_q must be True or False; got {self.double_q!r}")
        interval = self.target_update_interval
        if interval is not None and (
            isinstance(interval, bool) or not isinstance(interval, int) or interval < 1
        ):
            raise ValueError(
                f"target_update_interval must be a positive integer or None; got {interval!r}"
            )
        tau = self.tau
        if isinstance(tau, bool) or not isinstance(tau, int | float) or not 0 < tau <= 1:
            raise ValueError(f"tau must be a number in (0, 1]; got {tau!r}")
        self.tau = float(tau)
        if self.algo != "dqn":
            given = [
                name
                for name, default in (("double_q", False), ("target_update_interval", None),
                                      ("tau", 1.0))
                if getattr(self, name) != default
            ]  # fmt: skip
            if given:
                raise ValueError(
                    f"{', '.join(given)}: DQN settings, but algo is {self.algo!r} (use algo 'dqn' "
                    "or leave them at their defaults)"
                )

    @classmethod
    def from_dict(cls, recorded: dict[str, Any]) -> TrainAgentConfig:
        """A recorded config (a recipe's ``config``, ``train_config.json``), read as it ran.

        A field the record lacks (it was written before the field existed) takes its value from
        :data:`LEGACY_FIELDS` — the behaviour of the code that wrote it — not today's default.

        Raises:
            TypeError: ``recorded`` is not a mapping, or names a field this class lacks.
            ValueError: a value is refused by the field's check.
        """
        if not isinstance(recorded, dict):
            raise TypeError(f"a recorded run config must be an object; got {recorded!r}")
        return cls(**{**LEGACY_FIELDS, **recorded})

    @property
    def prediction(self) -> Literal["batched", "per-env", "none"]:
        """Where the training envs' predictions run: one pass for all, in each env, or nowhere.

        ``per-env`` when ``batched_prediction`` is off (the path before batching: every env runs
        its predictor, ``cv`` for the kinds that do not read it), or for the oracle (it
        simulates each env ahead, so it cannot run elsewhere); else ``none`` for the kinds that
        read no predictions, ``batched`` for ``graph+predictions``.
        """
        if not self.batched_prediction:
            return "per-env"
        if self.obs != "graph+predictions":
            return "none"
        return "per-env" if self.predictor == "oracle" else "batched"

    def env_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of ``gym.make(env_id, ...)`` for the training env.

        ``predictor`` is what an agent of this run needs in its observation (the evaluator reads
        it): ``cv`` for the kinds that read no predictions, as it always was.
        """
        predictor = self.predictor if self.obs == "graph+predictions" else "cv"
        road = {"duration": self.duration}
        if self.lanes_count is not None:
            road["lanes_count"] = self.lanes_count
        kwargs: dict[str, Any] = {
            "config": {**copy.deepcopy(AGENT_ENV_CONFIG), **road},
            "predictor": predictor,
            "vehicles_count": self.vehicles_count,
            "vehicles_density": self.vehicles_density,
        }
        if (
            self.obs != "kinematics"
            and self.skip_inner_observation
            and "inner_observation" in _entry_parameters(self.env_id)
        ):
            kwargs["inner_observation"] = False
        if "warmup_redraws" in _entry_parameters(self.env_id):
            kwargs["warmup_redraws"] = self.warmup_redraws
        if self.oracle_range is not None:
            kwargs["oracle_range"] = self.oracle_range
        if self.graph_radius is not None:
            kwargs["radius"] = self.graph_radius
        return kwargs


def speed_range_of(value: Any) -> tuple[float, float]:
    """``value`` as a ``(low, high)`` speed band [m/s]: two finite numbers, low < high.

    Raises:
        ValueError: ``value`` is not two numbers, or they are not finite with low < high.
    """
    if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"a reward speed range is two numbers (low, high) in m/s; got {value!r}")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in value):
        raise ValueError(f"a reward speed range is two numbers (low, high) in m/s; got {value!r}")
    low, high = float(value[0]), float(value[1])
    if not (math.isfinite(low) and math.isfinite(high)) or low >= high:
        hint = (
            " (on the command line a single value V means V,V: give both ends, LOW,HIGH)"
            if low == high
            else ""
        )
        raise ValueError(f"a reward speed range needs finite low < high [m/s]; got {value!r}{hint}")
    return low, high


def _entry_parameters(env_id: Any) -> tuple[str, ...]:
    """The keyword parameters of a registered id's entry point (none for an unknown id)."""
    import gymnasium as gym

    import scalenet_sim  # noqa: F401  (registers the ids)

    spec = gym.registry.get(env_id) if isinstance(env_id, str) else None
    if spec is None or spec.entry_point is None:
        return ()
    creator = spec.entry_point
    if isinstance(creator, str):
        creator = gym.envs.registration.load_env_creator(creator)
    try:
        return tuple(inspect.signature(creator).parameters)
    except (TypeError, ValueError):  # pragma: no cover - a builtin entry point
        return ()


def _takes_density_ranges(env_id: Any) -> bool:
    parameters = _entry_parameters(env_id)
    return env_id.startswith(f"{NAMESPACE}/") and {"vehicles_count", "vehicles_density"} <= set(
        parameters
    )


def training_env_ids() -> tuple[str, ...]:
    """The registered ids a run can train on: those drawing the traffic density per episode."""
    import gymnasium as gym

    return tuple(
        i for i in gym.registry if i.startswith(f"{NAMESPACE}/") and _takes_density_ranges(i)
    )


#: The value of each field added since the first recorded configs, as those runs behaved:
#: highway-v0 traffic at 10 Hz, every env predicting for itself, the inner observation computed,
#: the evaluation env seeded 10 000 + seed.
LEGACY_FIELDS: dict[str, Any] = {
    "env_id": TRAIN_ENV_ID,
    "batched_prediction": False,
    "skip_inner_observation": False,
    "eval_seed": EVAL_SEED,
    "warmup_redraws": 0,
    "collision_penalty": 0.0,
    "reward_speed_range": None,
    "relative_velocity": False,
    "leader_readout": False,
    "nearest_ahead": None,
    "nearest_ahead_scaling": "graph",
    "oracle_range": None,
    "lanes_count": None,
    "graph_radius": None,
    "learning_rate_final": None,
    "double_q": False,
    "target_update_interval": None,
    "tau": 1.0,
}


#: The ablation's agents (issue 16) by name: the settings that train each (the rest defaults).
#: ``ppo`` is the kinematics PPO shipped before the ablation (``ppo-kinematics`` retrains it).
RL_AGENTS: dict[str, dict[str, Any]] = {
    "ppo": {"algo": "ppo", "obs": "kinematics"},
    "ppo-kinematics": {"algo": "ppo", "obs": "kinematics"},
    "ppo-graph": {"algo": "ppo", "obs": "graph"},
    "ppo-pred": {"algo": "ppo", "obs": "graph+predictions", "predictor": "scalenet"},
    "dqn-kinematics": {"algo": "dqn", "obs": "kinematics"},
    "dqn-graph": {"algo": "dqn", "obs": "graph"},
    "dqn-pred": {"algo": "dqn", "obs": "graph+predictions", "predictor": "scalenet"},
    "dqn-pred-cv": {"algo": "dqn", "obs": "graph+predictions", "predictor": "cv"},
    "dqn-pred-oracle": {"algo": "dqn", "obs": "graph+predictions", "predictor": "oracle"},
    # the DQN shipped as dqn-pred before the ablation (the first study's): 6 000 steps on
    # highway-v0 traffic at 10 Hz, every env predicting for itself
    "dqn-pred-highway": {
        "algo": "dqn",
        "obs": "graph+predictions",
        "predictor": "scalenet",
        "env_id": TRAIN_ENV_ID,
        "batched_prediction": False,
        "skip_inner_observation": False,
        "total_timesteps": 6_000,
        "n_envs": 1,
        "eval_freq": 500,
        "eval_episodes": 3,
    },
}
#: The same DQN ablation at the issue's budget, 5·10⁴ steps (``dqn-pred-50k``, …): its own
#: names, so the 2·10⁴-step agents stay shipped and the two budgets can be compared.
LONG_BUDGET = 50_000
RL_AGENTS.update(
    {
        f"{name}-50k": {**RL_AGENTS[name], "total_timesteps": LONG_BUDGET}
        for name in ("dqn-kinematics", "dqn-graph", "dqn-pred", "dqn-pred-cv", "dqn-pred-oracle")
    }
)
#: The discount pilot: the 5·10⁴-step pair at γ 0.95 instead of highway-env's 0.8, a horizon of
#: ≈ 20 decisions instead of ≈ 5 (``dqn-pred-50k-g95``, ``dqn-graph-50k-g95``: the final model),
#: and the kinematics agent at the same discount (``dqn-kinematics-50k-g95``: the goal's "beats
#: dqn-kinematics" like for like). ``-50k-g95v`` is the same runs' snapshot chosen on validation
#: episodes (``benchmarks/rl_validate.py``, the rule fixed before the ``-50k-stv`` study): the
#: same recipe, another checkpoint, so the selection is the one change.
RL_AGENTS.update(
    {
        f"{name}-50k-{variant}": {**RL_AGENTS[f"{name}-50k"], "gamma": 0.95}
        for variant in ("g95", "g95v")
        for name in ("dqn-kinematics", "dqn-graph", "dqn-pred")
    }
)
#: The speed-band lever (``-50k-g95r10``): the γ 0.95 recipe with the training envs' speed term
#: paid from 10 m/s instead of highway-env's 20 (``reward_speed_range`` (10, 30),
#: :class:`agents.rl.SpeedRangeReward`). At the study's densities the ego rarely reaches 20 m/s,
#: so under highway-env's band a collision-free step earns the same at 2 m/s as at 19: validation
#: by return chose near-standstill snapshots, and the learner had no reason to keep up with
#: traffic, where anticipating the neighbours is what predictions are for. Evaluations and the
#: study score highway-env's own reward.
SPEED_BAND = (10.0, 30.0)
RL_AGENTS.update(
    {
        f"{name}-50k-g95r10": {**RL_AGENTS[f"{name}-50k-g95"], "reward_speed_range": SPEED_BAND}
        for name in ("dqn-kinematics", "dqn-graph", "dqn-pred")
    }
)
#: The closing-speed lever (``-50k-g95rv``): the γ 0.95 recipe of the graph kinds with each slot's
#: velocity relative to the ego's in the features extractor's input (``relative_velocity``).
#: SCALE-Net's nodes hold every vehicle's own velocity and its edges unsigned differences, so the
#: graph extractor had to find the signed closing speed past its pooling, which Kinematics' rows
#: (relative to the ego) give the MLP directly; at γ 0.95 the graph agents kept a median minimum
#: headway of 0.46 s where the kinematics agent kept 1.9 s, and most of their crashes were into
#: the vehicle ahead.
RL_AGENTS.update(
    {
        f"{name}-50k-g95rv": {**RL_AGENTS[f"{name}-50k-g95"], "relative_velocity": True}
        for name in ("dqn-graph", "dqn-pred")
    }
)
#: The oracle bound of the closing-speed recipe (``dqn-pred-oracle-50k-g95rv``): the recipe of
#: ``dqn-pred-50k-g95rv`` with the true futures in place of SCALE-Net's. Its training envs'
#: oracle simulates only the vehicles within 150 m of the tracked ones (``oracle_range``): its
#: wrapped steps run 2.0× as fast as with the whole road, at a 4 s position RMSE of 0.17 m
#: against the whole road's futures (99th percentile 0.35 m; 1 s: 0.0003 m;
#: ``benchmarks/oracle_range.py``). The study evaluates it with the exact oracle.
ORACLE_RANGE = 150.0
RL_AGENTS["dqn-pred-oracle-50k-g95rv"] = {
    **RL_AGENTS["dqn-pred-oracle-50k"],
    "gamma": 0.95,
    "relative_velocity": True,
    "oracle_range": ORACLE_RANGE,
}
#: The leader lever (``-50k-g95rl``): the closing-speed recipe with the vehicle ahead in the
#: ego's lane in the read-out (``leader_readout``). With the closing speed in every slot's input
#: the graph agents still crashed into the vehicle ahead (front collisions 0.18–0.21 where the
#: kinematics agent had 0.01; minimum headway 0.09 s for dqn-graph-50k-g95rv): attention and max
#: pooling over sixteen slots, behind and beside included, must single out the one neighbour a
#: car-follower's braking depends on, which Kinematics' MLP reads at a fixed row. With
#: predictions, the leader's predicted motion (a braking wave's deceleration) reaches the Q head
#: directly.
RL_AGENTS.update(
    {
        f"{name}-50k-g95rl": {**RL_AGENTS[f"{name}-50k-g95rv"], "leader_readout": True}
        for name in ("dqn-graph", "dqn-pred")
    }
)
#: The field-of-view lever (``-50k-g95n``): the γ 0.95 graph kinds read through
#: :class:`agents.extractors.NearestAheadExtractor` (``nearest_ahead`` 4), Kinematics' field of
#: view and read-out taken from the graph, with the kinematics agent's [256, 256] MLP. Neither the
#: closing speed in every slot's input nor the leader in the read-out stopped the graph agents'
#: tailgating, while the kinematics agent at γ 0.95 (the same learner and reward) collided 0.03 at
#: 13.9 m/s: what differs is the extractor (attention and max pooling over up to sixteen slots,
#: behind and beside included, against four fixed rows ahead, nearest first). Here ``dqn-graph``
#: and ``dqn-pred`` share that representation and differ only in the predicted-motion columns.
NEAREST_AHEAD = 4
RL_AGENTS.update(
    {
        f"{name}-50k-g95n": {**RL_AGENTS[f"{name}-50k-g95"], "nearest_ahead": NEAREST_AHEAD}
        for name in ("dqn-graph", "dqn-pred")
    }
)
#: The scaling diagnostic (``-50k-g95nk``): the field-of-view recipe with Kinematics' own numbers
#: in the rows (``nearest_ahead_scaling`` ``"kinematics"``: world-frame offsets / 200 m and 12 m,
#: relative velocities / 80 m/s, the ego's world position and velocity, clipped), so that what
#: still differs from ``dqn-kinematics-50k-g95`` is the graph's 50 m reach against Kinematics'
#: 200 m. Asks whether the numbers are why the field-of-view graph agent still tailgated.
RL_AGENTS.update(
    {
        f"{name}-50k-g95nk": {
            **RL_AGENTS[f"{name}-50k-g95n"],
            "nearest_ahead_scaling": "kinematics",
        }
        for name in ("dqn-graph", "dqn-pred")
    }
)
#: The reach diagnostic (``-50k-g95nk200``): the scaling diagnostic's rows out to Kinematics' own
#: reach (``graph_radius`` 200 m: the graph's nodes are the vehicles within 200 m, so its four
#: nearest vehicles ahead are the ones Kinematics lists, wherever they are), so that the rows are
#: Kinematics' rows and only the path they take to the policy differs from
#: ``dqn-kinematics-50k-g95``. Asks whether the graph's 50 m reach is why the graph agent still
#: tailgated (benchmarks/results/rl/stopping-rule-50k-g95nk200.md). Its sweeps sense 200 m too.
NEAREST_AHEAD_REACH = 200.0
RL_AGENTS.update(
    {
        f"{name}-50k-g95nk200": {
            **RL_AGENTS[f"{name}-50k-g95nk"],
            "graph_radius": NEAREST_AHEAD_REACH,
        }
        for name in ("dqn-graph", "dqn-pred")
    }
)
#: The collision-cost lever: a crash costs the learner about what it costs the evaluation. Over
#: 334 training-time evaluations one collision per episode cost 15.3 of highway-env's return (the
#: ablation's ``reward_tradeoff``: the decisions an early end forfeits), but at γ 0.8 ending the
#: episode forfeits at most γ/(1 − γ) · 0.76 ≈ 3 of *discounted* reward (0.76: a collision-free
#: decision's mean reward). An extra −12 on the crash step brings the discounted cost of a crash to
#: ≈ 15 (``dqn-pred-50k-c12``, ``dqn-graph-50k-c12``, ``dqn-kinematics-50k-c12``).
COLLISION_PENALTY = 12.0
RL_AGENTS.update(
    {
        f"{name}-50k-c12": {**RL_AGENTS[f"{name}-50k"], "collision_penalty": COLLISION_PENALTY}
        for name in ("dqn-kinematics", "dqn-graph", "dqn-pred")
    }
)

#: The stabilised learner (``dqn-*-50k-st``): the ``-50k`` recipe (5·10⁴ steps, γ 0.8, no
#: collision cost) with the three changes that target a Q-learner's late drift towards
#: overvalued risky actions — the graph agents' curves drift to speed and collisions once ε
#: floors, with or without a collision cost, while the kinematics agent's do not: Double DQN's
#: target (against the max's overestimation), a Polyak-averaged target network (τ 0.005 at every
#: env step, a time constant of 200 gradient updates, instead of a copy every 50 updates; the
#: ablation's runs have n_envs 1 and one gradient step per env step — SB3 floors the interval at
#: ``target_update_interval // n_envs``, so with n envs it is every n transitions), and a learning
#: rate decaying linearly 5·10⁻⁴ → 5·10⁻⁵ (late updates small). ``-50k-st`` ships each run's
#: final model, as ``-50k`` did (the learner is the one change); ``-50k-stv`` the same runs'
#: snapshot chosen on validation episodes (``benchmarks/rl_validate.py``, a rule fixed before
#: the study: the selection is the one change).
STABLE_LEARNER: dict[str, Any] = {
    "double_q": True,
    "target_update_interval": 1,
    "tau": 0.005,
    "learning_rate_final": 5e-5,
}
RL_AGENTS.update(
    {
        f"{name}-50k-{variant}": {**RL_AGENTS[f"{name}-50k"], **STABLE_LEARNER}
        for variant in ("st", "stv")
        for name in ("dqn-kinematics", "dqn-graph", "dqn-pred")
    }
)

#: The PPO ablation at the issue's budget (``ppo-*-100k-g95``): 10⁵ steps, PPO with highway-env's
#: documented settings (:data:`ALGO_SETTINGS`, two envs: 256-step rollouts, 10 epochs of 64-sample
#: minibatches) at the DQN study's discount γ 0.95, the final model. ``ppo-graph`` isolates what
#: the predicted-motion columns add, as ``dqn-graph`` does; all three read through the same
#: extractors as their DQN twins (benchmarks/results/rl/stopping-rule-ppo-100k-g95.md).
PPO_BUDGET = 100_000
RL_AGENTS.update(
    {
        f"{name}-100k-g95": {**RL_AGENTS[name], "total_timesteps": PPO_BUDGET, "gamma": 0.95}
        for name in ("ppo-kinematics", "ppo-graph", "ppo-pred")
    }
)

#: The agents shipped with the package, one directory each (``agents/checkpoints/<name>``).
SHIPPED_AGENTS = Path(__file__).resolve().parent / "checkpoints"


def rl_agent_config(name: str, **overrides: Any) -> TrainAgentConfig:
    """The config that trains the agent ``name`` of :data:`RL_AGENTS` (``overrides`` on top).

    Raises:
        KeyError: ``name`` is not one of :data:`RL_AGENTS` (the message lists them).
    """
    if name not in RL_AGENTS:
        raise KeyError(f"no RL agent named {name!r}; known: {', '.join(RL_AGENTS)}")
    return TrainAgentConfig(**{**RL_AGENTS[name], **overrides})


def shipped_agent_names() -> tuple[str, ...]:
    """The shipped agents: each name of :data:`RL_AGENTS`, and its other training seeds.

    ``<name>`` is the directory under :data:`SHIPPED_AGENTS` of that name (one training seed,
    the one its recipe states); ``<name>-s<k>`` the run of training seed ``k`` of the same
    config, shipped so that studies can report across training seeds. A name counts once its
    directory holds an agent (``config.json``). What ``agents`` registers.
    """
    names = []
    for name in RL_AGENTS:
        if (SHIPPED_AGENTS / name / "config.json").is_file():
            names.append(name)
        seeds = sorted(
            int(path.parent.name[len(name) + 2 :])
            for path in SHIPPED_AGENTS.glob(f"{name}-s*/config.json")
            if path.parent.name[len(name) + 2 :].isdigit()
        )
        names.extend(f"{name}-s{seed}" for seed in seeds)
    return tuple(names)


def training_seed_of(name: str) -> tuple[str, int | None]:
    """``(ablation agent, training seed)`` of a shipped name: ``dqn-pred-s2`` → (dqn-pred, 2).

    A bare name (``dqn-pred``) gives the seed its recipe records, or None where it is not shipped;
    a name outside :data:`RL_AGENTS` gives ``(name, None)``.
    """
    base, _, seed = name.rpartition("-s")
    if base in RL_AGENTS and seed.isdigit():
        return base, int(seed)
    recipe = SHIPPED_AGENTS / name / "config.json"
    if name in RL_AGENTS and recipe.is_file():
        return name, int(json.loads(recipe.read_text())["config"]["seed"])
    return name, None


def policy_kwargs(
    obs: str,
    features_dim: int = 128,
    hidden: int = 64,
    relative_velocity: bool = False,
    leader_readout: bool = False,
    nearest_ahead: int | None = None,
    nearest_ahead_scaling: str = "graph",
    lanes: int = 3,
) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` selecting the features extractor for an observation kind.

    Every size is stated, defaults included, so the agent's recipe records all of them.
    ``relative_velocity`` and ``leader_readout`` (graph kinds; :class:`TrainAgentConfig`'s
    fields) are stated only when on, so the recipes recorded before they existed read the same.
    ``nearest_ahead`` (graph kinds) selects :class:`agents.extractors.NearestAheadExtractor`
    with the kinematics agent's ``net_arch``; its ``nearest_ahead_scaling`` is stated only when
    not ``"graph"``, and with ``"kinematics"`` the training road's ``lanes`` (the y range) only
    when not highway-fast's 3.
    """
    # imported here: the run config (and the CLI that reads it) needs neither torch nor SB3
    from agents.extractors import (
        GraphPredictionExtractor,
        KinematicsExtractor,
        NearestAheadExtractor,
    )

    if obs not in OBS_KINDS:
        raise ValueError(f"obs must be one of {OBS_KINDS}; got {obs!r}")
    if obs == "kinematics":
        for name, on in (
            ("relative_velocity", relative_velocity),
            ("leader_readout", leader_readout),
            ("nearest_ahead", nearest_ahead is not None),
            ("nearest_ahead_scaling", nearest_ahead_scaling != "graph"),
        ):
            if on:
                raise ValueError(f"{name} is a graph kinds' setting; got obs 'kinematics'")
        return {"features_extractor_class": KinematicsExtractor, "net_arch": [256, 256]}
    if nearest_ahead is None and nearest_ahead_scaling != "graph":
        raise ValueError("nearest_ahead_scaling is a setting of nearest_ahead's rows")
    if nearest_ahead is not None:
        if relative_velocity or leader_readout:
            raise ValueError(
                "nearest_ahead replaces the graph extractor; relative_velocity and "
                "leader_readout are that extractor's settings"
            )
        rows: dict[str, Any] = {
            "vehicles": nearest_ahead,
            "use_predictions": obs == "graph+predictions",
        }
        if nearest_ahead_scaling != "graph":
            rows["scaling"] = nearest_ahead_scaling
            if lanes != 3:
                rows["lanes"] = lanes
        return {
            "features_extractor_class": NearestAheadExtractor,
            "features_extractor_kwargs": rows,
            "net_arch": [256, 256],
        }
    extractor: dict[str, Any] = {
        "features_dim": features_dim,
        "hidden": hidden,
        "use_predictions": obs == "graph+predictions",
    }
    if relative_velocity:
        extractor["relative_velocity"] = True
    if leader_readout:
        extractor["leader_readout"] = True
    return {
        "features_extractor_class": GraphPredictionExtractor,
        "features_extractor_kwargs": extractor,
        "net_arch": [128, 128],
    }


def run_policy_kwargs(config: TrainAgentConfig) -> dict[str, Any]:
    """:func:`policy_kwargs` of a run's recipe."""
    return policy_kwargs(
        config.obs,
        relative_velocity=config.relative_velocity,
        leader_readout=config.leader_readout,
        nearest_ahead=config.nearest_ahead,
        nearest_ahead_scaling=config.nearest_ahead_scaling,
        lanes=training_lanes(config),
    )


def training_lanes(config: TrainAgentConfig) -> int:
    """The lanes of a run's training road: ``lanes_count``, or its id's own (3 where unknown)."""
    if config.lanes_count is not None:
        return config.lanes_count
    from scalenet_sim.evaluation.config import env_defaults

    short = config.env_id.removeprefix(f"{NAMESPACE}/")
    defaults = env_defaults(short, base_of_wrappers=True) or {}
    return int(defaults.get("lanes_count", 3))


#: The algorithm arguments of each algorithm besides ``learning_rate`` and ``gamma``.
ALGO_SETTINGS: dict[str, dict[str, int | float]] = {
    # highway-env's documented PPO settings, sized for a short CPU run
    "ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 10},
    # highway-env's documented DQN settings
    "dqn": {
        "buffer_size": 15_000,
        "learning_starts": 200,
        "batch_size": 32,
        "train_freq": 1,
        "gradient_steps": 1,
        "target_update_interval": 50,
        "exploration_fraction": 0.7,
    },
}


def hyperparameters(config: TrainAgentConfig) -> dict[str, int | float]:
    """Every algorithm argument ``agents.rl._make_model`` passes, besides the policy and the I/O.

    ``learning_rate`` is the initial rate (:func:`learning_rate_argument` gives what the
    algorithm gets); ``tau`` appears where it is not SB3's 1.0, so the recipes of runs before it
    existed keep their recorded set.
    """
    settings = dict(ALGO_SETTINGS[config.algo])
    if config.target_update_interval is not None:
        settings["target_update_interval"] = config.target_update_interval
    if config.tau != 1.0:
        settings["tau"] = config.tau
    return {"learning_rate": config.learning_rate, "gamma": config.gamma, **settings}


class LinearRate:
    """A learning rate going linearly from ``start`` to ``end`` over the run (SB3 schedule).

    SB3 calls it with the progress remaining, 1 at the start of training and 0 at its end (of
    the whole run: a run resumed to the same ``total_timesteps`` continues the same line; one
    resumed to more steps recomputes the progress, so its rate steps back up, as ε does).
    """

    def __init__(self, start: float, end: float) -> None:
        self.start, self.end = float(start), float(end)

    def __call__(self, progress_remaining: float) -> float:
        """The rate at ``progress_remaining`` (1 → ``start``, 0 → ``end``)."""
        return self.end + (self.start - self.end) * float(progress_remaining)

    def __repr__(self) -> str:
        return f"LinearRate({self.start}, {self.end})"


def learning_rate_argument(config: TrainAgentConfig) -> float | LinearRate:
    """The ``learning_rate`` the algorithm gets: the number, or the run's :class:`LinearRate`."""
    if config.learning_rate_final is None:
        return config.learning_rate
    return LinearRate(config.learning_rate, config.learning_rate_final)


def algorithm_kwargs(config: TrainAgentConfig) -> dict[str, Any]:
    """What a training run passes to its algorithm, besides the policy and the I/O.

    :func:`hyperparameters`, with the ``learning_rate`` of :func:`learning_rate_argument` (a
    number or the run's schedule).
    """
    return {**hyperparameters(config), "learning_rate": learning_rate_argument(config)}


def algo_class(algo: str, double_q: bool = False) -> type:
    """The Stable-Baselines3 class of ``algo`` (imported on use: SB3 is heavy).

    ``double_q``: :class:`agents.dqn.DoubleDQN` (a DQN) instead of SB3's DQN.
    """
    from stable_baselines3 import DQN, PPO

    if double_q:
        if algo != "dqn":
            raise ValueError(f"double_q is a DQN setting; got algo {algo!r}")
        from agents.dqn import DoubleDQN

        return DoubleDQN
    return {"ppo": PPO, "dqn": DQN}[algo]


def model_class(config: TrainAgentConfig) -> type:
    """The class that trains (and resumes) ``config``'s run."""
    return algo_class(config.algo, config.double_q)


def describe_policy_kwargs(config: TrainAgentConfig) -> dict[str, Any]:
    """:func:`run_policy_kwargs` as data (classes by name)."""
    return {
        key: value.__name__ if isinstance(value, type) else value
        for key, value in run_policy_kwargs(config).items()
    }


def _as_data(value: Any) -> Any:
    """A constructor argument as JSON data: classes and functions by qualified name."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, dict):
        return {str(k): _as_data(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_as_data(v) for v in value]
    if isinstance(value, type) or callable(value):
        return f"{getattr(value, '__module__', '?')}.{getattr(value, '__qualname__', value)}"
    return repr(value)


def _signature_defaults(function: Any) -> dict[str, Any]:
    """Every public parameter of ``function`` with its default (no ``self``, no ``*args``)."""
    return {
        name: parameter.default
        for name, parameter in inspect.signature(function).parameters.items()
        if name != "self"
        and not name.startswith("_")
        and parameter.kind not in (parameter.VAR_POSITIONAL, parameter.VAR_KEYWORD)
    }


def algorithm_arguments(config: TrainAgentConfig, **given: Any) -> dict[str, Any]:
    """Every constructor argument of the run's algorithm and policy, SB3's defaults included.

    What a recipe records as ``algorithm_arguments``: ``{"algorithm": {...}, "policy": {...}}``,
    the arguments of ``PPO``/``DQN`` and of their ``MultiInputPolicy`` as JSON data, each the
    value passed (:func:`hyperparameters`, :func:`policy_kwargs`, ``given``: the run's I/O
    arguments such as ``env`` or ``tensorboard_log``) or else SB3's default. Parameters without
    a default that are not passed (``observation_space``, ``lr_schedule``: built by SB3) are left
    out.
    """
    cls = model_class(config)
    passed = {
        "policy": "MultiInputPolicy",
        "policy_kwargs": run_policy_kwargs(config),
        "seed": config.seed,
        "device": config.device,
        "verbose": 0,
        **algorithm_kwargs(config),
        **given,
    }
    algorithm = {**_signature_defaults(cls.__init__), **passed}
    policy_class = cls.policy_aliases["MultiInputPolicy"]
    policy = {**_signature_defaults(policy_class.__init__), **run_policy_kwargs(config)}
    algorithm, policy = (
        {k: v for k, v in arguments.items() if v is not inspect.Parameter.empty}
        for arguments in (algorithm, policy)
    )
    data = {
        "algorithm": {"class": f"{cls.__module__}.{cls.__qualname__}", **algorithm},
        "policy": {"class": f"{policy_class.__module__}.{policy_class.__qualname__}", **policy},
    }
    return json.loads(json.dumps(_as_data(data)))
