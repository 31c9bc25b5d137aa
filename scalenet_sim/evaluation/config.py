"""What a sweep is: :class:`SweepConfig`, its TOML form, its hash, and the episode tasks it makes.

A sweep runs every agent on every env at every density for ``episodes`` episodes. Each episode
is an independent :class:`EpisodeTask` whose seed depends only on ``(seed, env, density,
episode)`` — never on the agent — so every agent meets the same traffic (a paired comparison),
and a task's result depends on nothing but the task.

The density axis is highway-env's ``vehicles_density`` (the spacing of the vehicles placed at
reset). To keep the stretch of road that traffic covers the same at every density,
``vehicles_count`` is scaled with it: the env config's ``vehicles_count`` (or the env's default)
is the count at the env config's ``vehicles_density`` (or the env's default, 1 for highway-v0),
and a density ``d`` gets ``round(count · d / reference_density)`` vehicles. Only scenarios whose
default config has ``vehicles_density`` (highway-v0, highway-fast-v0, exit-v0/v1) accept a density
axis; merge, roundabout, intersection and the others place a fixed set of vehicles, so a sweep
over them must leave ``densities`` empty (the rows still record the measured density).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import importlib
import itertools
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "NAMESPACE",
    "EpisodeTask",
    "MetricParams",
    "SweepConfig",
    "density_key",
    "episode_seed",
    "format_agent_spec",
    "normalize_env_id",
    "parse_agent_spec",
    "shipped_sweeps",
    "sweep_path",
]

NAMESPACE = "scalenet_sim"


def _toml_loads(text: str) -> dict[str, Any]:
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    return tomllib.loads(text)


#: The sweep configs shipped with the package (``scalenet_sim/sweeps/*.toml``, package data).
SWEEPS_DIR = Path(__file__).resolve().parents[1] / "sweeps"


def shipped_sweeps() -> dict[str, Path]:
    """Name → path of every sweep config shipped with the package (``quick``, ``study``, …)."""
    return {path.stem: path for path in sorted(SWEEPS_DIR.glob("*.toml"))}


def sweep_path(spec: str | os.PathLike[str]) -> Path:
    """The TOML file of ``spec``: an existing file, or the name of a shipped sweep.

    Raises:
        FileNotFoundError: neither, naming the shipped sweeps.
    """
    path = Path(spec)
    if path.is_file():
        return path
    shipped = shipped_sweeps()
    name = path.name[: -len(".toml")] if path.name.endswith(".toml") else path.name
    if path.parent == Path(".") and name in shipped:
        return shipped[name]
    raise FileNotFoundError(
        f"no sweep config at {path}; give a TOML file or the name of a shipped sweep "
        f"({', '.join(shipped) or 'none found in ' + str(SWEEPS_DIR)})"
    )


def normalize_env_id(env_id: str) -> str:
    """The short id (``highway-v0``) of a ``scalenet_sim`` env given with or without the prefix.

    Raises:
        ValueError: no ``scalenet_sim/<id>`` is registered (the message lists those that are).
    """
    import gymnasium as gym

    import scalenet_sim  # noqa: F401  (registers the ids)

    if not isinstance(env_id, str) or not env_id.strip():
        raise ValueError(f"env ids are non-empty strings; got {env_id!r}")
    short = env_id.strip()
    if short.startswith(f"{NAMESPACE}:"):
        short = short.split(":", 1)[1]
    if short.startswith(f"{NAMESPACE}/"):
        short = short[len(NAMESPACE) + 1 :]
    from scalenet_sim.gym_ids import REFUSED

    if short in REFUSED:
        raise ValueError(
            f"env {env_id!r} is not wrapped: highway-env's {short} is {REFUSED[short]}"
        )
    if f"{NAMESPACE}/{short}" not in gym.registry:
        known = sorted(
            k[len(NAMESPACE) + 1 :]
            for k in gym.registry
            if k.startswith(f"{NAMESPACE}/") and k[len(NAMESPACE) + 1 :] not in REFUSED
        )
        raise ValueError(
            f"no env {env_id!r}: the evaluator runs the registered {NAMESPACE}/<id> envs, "
            f"one of {', '.join(known)}"
        )
    return short


#: The highway-env scenario under each ``scalenet_sim`` id that wraps one without a ``base_id``.
_WRAPPED_BASE = {"highway-random-density-v0": "highway-v0"}


def env_defaults(short_id: str, base_of_wrappers: bool = False) -> dict[str, Any] | None:
    """highway-env's default config of the scenario behind ``scalenet_sim/<short_id>``.

    None for an id that is not a plain highway-env scenario (the random-density env), unless
    ``base_of_wrappers``: then the scenario it wraps (highway-v0's). No env is built: the class's
    ``default_config()`` is read.
    """
    import gymnasium as gym

    spec = gym.spec(f"{NAMESPACE}/{short_id}")
    base_id = (spec.kwargs or {}).get("base_id")
    if base_id is None and base_of_wrappers:
        base_id = _WRAPPED_BASE.get(short_id)
    if base_id is None:
        return None
    import highway_env  # noqa: F401  (registers the base ids)

    entry = gym.spec(base_id).entry_point
    if not isinstance(entry, str):
        return None
    module, _, attr = entry.partition(":")
    cls = getattr(importlib.import_module(module), attr)
    return cls.default_config()


def density_key(density: float | None) -> str:
    """The text form of a density in rows, keys and seeds: ``""`` for none, else ``repr``."""
    return "" if density is None else repr(float(density))


def episode_seed(seed: int, env: str, density: float | None, episode: int) -> int:
    """The reset seed of one episode: a hash of (sweep seed, env, density, episode index).

    The agent is not part of it, so every agent meets the same seeds (paired comparison); the
    worker count and the backend are not either.
    """
    text = f"{int(seed)}|{env}|{density_key(density)}|{int(episode)}"
    return int(hashlib.sha256(text.encode()).hexdigest()[:8], 16)


# ---------------------------------------------------------------------- agent specs


def _spec_value(text: str) -> Any:
    """A keyword value of an agent spec: a JSON number / bool / quoted string, else the text."""
    try:
        value = json.loads(text)
    except ValueError:
        return text
    if isinstance(value, bool | int | float | str):
        return value
    return text


def _spec_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"agent parameters must be finite numbers; got {value!r}")
        return repr(value)
    if isinstance(value, str):
        text = value
        plain = _spec_value(text) == text and not any(c in text for c in '&=?, "')
        return text if plain else json.dumps(text)
    raise ValueError(
        f"agent parameters are numbers, booleans or strings; got {type(value).__name__} {value!r}"
    )


def parse_agent_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``(name, keyword arguments)`` of an agent spec ``NAME[?KEY=VALUE[&KEY=VALUE…]]``.

    ``NAME`` is a registered agent or a ``module:attr`` factory; each VALUE is read as JSON (a
    number, ``true`` / ``false``, a quoted string) or else taken as plain text, e.g.
    ``lattice-cv?time_gap=1.0&comfort_brake=3``.

    Raises:
        ValueError: an empty name, a parameter without ``=``, or a parameter given twice.
    """
    name, _, query = str(spec).strip().partition("?")
    name = name.strip()
    if not name:
        raise ValueError(f"agent spec {spec!r} has no agent name before '?'")
    kwargs: dict[str, Any] = {}
    for part in query.split("&") if query else []:
        key, eq, text = part.partition("=")
        key = key.strip()
        if not eq or not key.isidentifier():
            raise ValueError(
                f"agent spec {spec!r}: {part!r} is not KEY=VALUE (KEY a Python identifier)"
            )
        if key in kwargs:
            raise ValueError(f"agent spec {spec!r} gives {key!r} twice")
        kwargs[key] = _spec_value(text.strip())
    return name, kwargs


def format_agent_spec(name: str, kwargs: dict[str, Any] | None = None) -> str:
    """The canonical spec of an agent with keyword arguments (``lattice-cv?time_gap=1.0``).

    Keys sorted, values normalised; the plain name without any. The inverse of
    :func:`parse_agent_spec`, and what the ``agent`` column and the config hash hold.
    """
    if not kwargs:
        return name
    return name + "?" + "&".join(f"{k}={_spec_text(kwargs[k])}" for k in sorted(kwargs))


def _agent_entries(entry: Any) -> list[str]:
    """The canonical specs of one ``agents`` entry.

    A spec string, or a table ``{name = …, KEY = VALUE | [VALUES…]}`` whose list values are
    swept (every combination, in order).
    """
    if isinstance(entry, str):
        if not entry.strip():
            return [""]  # refused with the other empty names
        return [format_agent_spec(*parse_agent_spec(entry))]
    if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
        raise ValueError(
            f"an agents entry is a name, NAME?KEY=VALUE, or a table with a name; got {entry!r}"
        )
    name, kwargs = parse_agent_spec(entry["name"])
    axes: list[tuple[str, list[Any]]] = []
    for key, value in entry.items():
        if key == "name":
            continue
        if not str(key).isidentifier():
            raise ValueError(f"agent {name!r}: parameter {key!r} is not a Python identifier")
        if key in kwargs:
            raise ValueError(f"agent {name!r} gives {key!r} twice")
        values = list(value) if isinstance(value, list | tuple) else [value]
        if not values:
            raise ValueError(f"agent {name!r}: parameter {key!r} has an empty list of values")
        axes.append((str(key), values))
    specs = []
    for combination in itertools.product(*(values for _, values in axes)):
        chosen = {**kwargs, **{k: v for (k, _), v in zip(axes, combination, strict=True)}}
        specs.append(format_agent_spec(name, chosen))
    return specs


# ---------------------------------------------------------------------- metric parameters


@dataclass(frozen=True)
class MetricParams:
    """Thresholds of the metrics that have one (part of the sweep config and its hash)."""

    ttc_threshold: float = 3.0
    """[s] ``ttc_below_frac`` counts frames with a time-to-collision below this."""
    hard_brake: float = -4.0
    """[m/s²] ``hard_brakes`` counts decelerations below this."""
    time_cap: float = 10.0
    """[s] TTC and time headway above this (or undefined: no closing leader) count as this."""
    near_miss_ttc: float = 1.5
    """[s] a frame is a near miss when its TTC to the leader is below this …"""
    near_miss_headway: float = 0.5
    """[s] … or its time gap to the leader (gap / ego speed) is below this."""


@dataclass(frozen=True)
class EpisodeTask:
    """One episode: everything a worker needs, as plain picklable values."""

    env: str
    """Short env id (``highway-v0``)."""
    agent: str
    """Registered agent name, or a ``module:attr`` factory."""
    density: float | None
    """Requested ``vehicles_density`` (None: the env's own traffic)."""
    episode: int
    """Episode index within the cell."""
    seed: int
    """Reset seed (:func:`episode_seed`)."""
    config: dict[str, Any]
    """The cell's highway-env config; the agent's ``env_config`` goes under it."""
    max_vehicles: int = 16
    """Slots of the observation wrapper."""
    radius: float = 50.0
    """Sensing radius [m] of the wrapper."""
    config_hash: str = ""
    """Hash of the sweep config, recorded in the row."""
    video: bool = False
    """Record a GIF of this episode with the predictions drawn."""
    timeout_s: float | None = None
    """[s] wall-clock limit of the episode: past it, its worker is killed and the row fails."""

    @property
    def key(self) -> tuple[str, str, str, int]:
        """``(env, agent, density_key, episode)``: what identifies the episode in a sweep."""
        return (self.env, self.agent, density_key(self.density), self.episode)


_FIELD_DOCS = {
    "name": "label of the sweep (not part of its hash)",
    "envs": "table of env id -> highway-env config of every cell of that env",
    "agents": "agent names (agents.agent_names()) or module:attr factories",
    "densities": "vehicles_density values; empty: each env's own traffic",
    "episodes": "episodes per (env, agent, density)",
    "seed": "sweep seed; episode seeds derive from it",
    "max_vehicles": "wrapper slots M",
    "radius": "wrapper sensing radius [m]",
    "ttc_threshold": "[s] threshold of ttc_below_frac",
    "hard_brake": "[m/s^2] threshold of hard_brakes",
    "time_cap": "[s] cap of TTC and time headway",
    "videos": "episode indices recorded as GIFs in every cell",
    "episode_timeout": "[s] wall-clock limit per episode (default: from the episode duration)",
    "near_miss_ttc": "[s] TTC below which a frame is a near miss",
    "near_miss_headway": "[s] time gap below which a frame is a near miss",
    "power_width": "target 95 % CI half-width of rates and fractions in the power analysis",
    "power_widths": "table metric -> target 95 % CI half-width (in the metric's unit)",
    "power_relative": "target half-width of other metrics, as a fraction of the baseline mean",
}

#: The default per-episode wall-clock limit: this many seconds per simulated second, and at
#: least MIN_EPISODE_TIMEOUT — a margin over the slowest episodes measured before an episode is
#: called blocked (the measurement: README, "Closed-loop evaluation: density sweeps").
TIMEOUT_PER_SIMULATED_S = 20.0
MIN_EPISODE_TIMEOUT = 300.0  # [s]
_FALLBACK_DURATION = 60.0  # [s] simulated, for a scenario without a duration setting
#: Fields that decide nothing about an episode's result and so are not part of the config hash.
_UNHASHED = ("name", "episode_timeout", "power_width", "power_widths", "power_relative")
#: Hashed fields added after sweeps had been run: left out of the hash (and of
#: :meth:`SweepConfig.differences`) while they have these values, so that the hash of every config
#: written before they existed, and so resuming its folder, is unchanged.
_HASHED_IF_CHANGED = {"near_miss_ttc": 1.5, "near_miss_headway": 0.5}


def _check_envs(
    given: Any, densities: tuple[float, ...] | None
) -> tuple[dict[str, dict[str, Any]], list[str], list[str]]:
    """Check a sweep's ``envs`` against the env registry: ids, highway-env keys, density axis.

    Every id is normalised (:func:`normalize_env_id`); every env's settings must be keys of its
    scenario's default config (``envs.registration.check_config_keys``); with a density axis,
    every env must have ``vehicles_density`` and a ``vehicles_count`` to scale with it.

    Args:
        given: ``SweepConfig.envs`` as given: a table of id → settings, a list of ids, or an id.
        densities: the density axis (None or empty: none).

    Returns:
        ``(short id → a copy of its settings, problems with the ids, problems with the
        settings)``; :class:`SweepConfig` reports the first before and the second after those of
        its other fields.
    """
    id_problems: list[str] = []
    envs = given
    if isinstance(envs, str | list | tuple):
        envs = {e: {} for e in ([envs] if isinstance(envs, str) else envs)}
    if not isinstance(envs, dict) or not envs:
        id_problems.append(f"envs must name at least one env; got {given!r}")
        envs = {}
    normalized: dict[str, dict[str, Any]] = {}
    for env_id, config in envs.items():
        try:
            short = normalize_env_id(env_id)
        except ValueError as error:
            id_problems.append(str(error))
            continue
        if config is None:
            config = {}
        if not isinstance(config, dict):
            id_problems.append(f"envs.{env_id} must be a table of highway-env settings")
            continue
        if short in normalized:
            id_problems.append(f"env {short!r} is listed twice")
        normalized[short] = copy.deepcopy(dict(config))

    from envs.registration import check_config_keys

    setting_problems: list[str] = []
    for short, config in normalized.items():
        defaults = env_defaults(short, base_of_wrappers=True)
        try:
            check_config_keys(config, defaults or {}, f"envs.{short}")
        except ValueError as error:
            setting_problems.append(str(error))
    if densities:
        for short, config in normalized.items():
            defaults = env_defaults(short)
            if defaults is None or "vehicles_density" not in defaults:
                setting_problems.append(
                    f"env {short!r} has no vehicles_density setting (highway-env honours it "
                    "in highway-v0, highway-fast-v0 and exit-v0/v1; the other scenarios place "
                    "a fixed set of vehicles): sweep it in a config with densities = []"
                )
            elif "vehicles_count" not in {**defaults, **config}:
                setting_problems.append(
                    f"env {short!r} has no vehicles_count to scale with density"
                )
    return normalized, id_problems, setting_problems


@dataclass(frozen=True)
class SweepConfig:
    """A density sweep: envs × agents × densities × episodes.

    Example (TOML, as shipped in ``scalenet_sim/sweeps/``)::

        name = "quick"
        agents = ["idm", "planner-cv"]
        densities = [0.5, 1.0, 1.5]
        episodes = 3

        [envs."highway-v0"]
        vehicles_count = 15
        duration = 20
    """

    envs: dict[str, dict[str, Any]] = field(default_factory=lambda: {"highway-v0": {}})
    """Env id (with or without ``scalenet_sim/``) → the highway-env config of its cells."""
    agents: tuple[str, ...] = ("idm",)
    """Agent specs, in report order: registered names (``agents.agent_names()``) or
    ``module:attr`` factories, each optionally with keyword arguments for its factory,
    ``NAME?KEY=VALUE&…`` (:func:`parse_agent_spec`); in TOML also a table
    ``{name = "lattice-cv", time_gap = [0.8, 1.0, 1.5]}`` whose lists are swept (one agent per
    value). Stored, hashed and written to the ``agent`` column in canonical form
    (:func:`format_agent_spec`)."""
    densities: tuple[float, ...] = ()
    """``vehicles_density`` values (``vehicles_count`` scaled with them); empty: no density axis."""
    episodes: int = 3
    """Episodes per (env, agent, density)."""
    seed: int = 0
    """Sweep seed: every episode seed derives from it (:func:`episode_seed`)."""
    max_vehicles: int = 16
    """Non-ego slots M of the observation wrapper."""
    radius: float = 50.0
    """Sensing radius of the wrapper [m]."""
    ttc_threshold: float = 3.0
    """[s] threshold of ``ttc_below_frac``."""
    hard_brake: float = -4.0
    """[m/s²] threshold of ``hard_brakes``."""
    time_cap: float = 10.0
    """[s] cap of TTC and time headway (also their value when undefined)."""
    videos: tuple[int, ...] = ()
    """Episode indices recorded as GIFs (predictions drawn) in every cell."""
    name: str = "sweep"
    """A label for the sweep (output folder names, report title); not part of the hash."""
    episode_timeout: float | None = None
    """[s] wall-clock limit of one episode; past it the episode's worker is killed and its row
    fails (rerun it with ``--retry-failed``). None: ``max(MIN_EPISODE_TIMEOUT,
    TIMEOUT_PER_SIMULATED_S × the episode's simulated duration)``. Not part of the hash."""
    near_miss_ttc: float = 1.5
    """[s] TTC threshold of ``near_misses_per_km`` (a frame with TTC below it is a near miss)."""
    near_miss_headway: float = 0.5
    """[s] time-gap threshold of ``near_misses_per_km`` (gap / ego speed below it)."""
    power_width: float = 0.05
    """Power analysis (report only, not hashed): the target 95 % CI half-width of the paired
    difference of a rate or a fraction (``collided``, ``false_safe_rate``, …)."""
    power_widths: dict[str, float] = field(default_factory=dict)
    """Power analysis: metric → target 95 % CI half-width in that metric's unit (e.g.
    ``{mean_speed = 0.5, near_misses_per_km = 0.2}``); overrides the two rules here."""
    power_relative: float = 0.1
    """Power analysis: the target half-width of any other metric, as this fraction of the
    baseline agent's mean in the cell."""

    def __post_init__(self) -> None:
        envs, env_problems, setting_problems = _check_envs(self.envs, self._densities())
        object.__setattr__(self, "envs", envs)
        problems: list[str] = []
        agent_list = (self.agents,) if isinstance(self.agents, str) else tuple(self.agents)
        specs: list[str] = []
        for entry in agent_list:
            try:
                specs += _agent_entries(entry)
            except ValueError as error:
                problems.append(str(error))
        object.__setattr__(self, "agents", tuple(specs))
        if not self.agents or any(not a for a in self.agents):
            problems.append(f"agents must be non-empty names; got {list(self.agents)!r}")
        if len(set(self.agents)) != len(self.agents):
            problems.append(f"agents are listed twice: {list(self.agents)!r}")

        densities = self._densities()
        if densities is None:
            problems.append(f"densities must be numbers; got {self.densities!r}")
            densities = ()
        object.__setattr__(self, "densities", densities)
        if any(not math.isfinite(d) or d <= 0 for d in densities):
            problems.append(f"densities must be positive vehicles_density values; got {densities}")
        if len(set(densities)) != len(densities):
            problems.append(f"densities are listed twice: {list(densities)}")

        problems += self._check_numbers()
        videos = tuple(self.videos)
        if any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in videos):
            problems.append(f"videos must be episode indices (integers >= 0); got {list(videos)}")
        object.__setattr__(self, "videos", videos)
        timeout = self.episode_timeout
        if timeout is not None:
            if (
                isinstance(timeout, bool)
                or not isinstance(timeout, int | float)
                or not math.isfinite(timeout)
                or timeout <= 0
            ):
                problems.append(
                    f"episode_timeout must be a positive number of seconds; got {timeout!r}"
                )
            else:
                object.__setattr__(self, "episode_timeout", float(timeout))
        if not isinstance(self.name, str) or not self.name:
            problems.append(f"name must be a non-empty string; got {self.name!r}")
        problems = env_problems + problems + setting_problems  # the order they have always had
        if problems:
            raise ValueError("invalid sweep config: " + "; ".join(problems))

    def _densities(self) -> tuple[float, ...] | None:
        """``densities`` as floats, or None when they are not numbers."""
        try:
            return tuple(float(d) for d in self.densities)
        except (TypeError, ValueError):
            return None

    def _check_numbers(self) -> list[str]:
        """Check the integer and threshold fields (making the thresholds floats); the problems."""
        problems = []
        for name in ("episodes", "seed", "max_vehicles"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                problems.append(f"{name} must be an integer; got {value!r}")
        if isinstance(self.episodes, int) and self.episodes < 1:
            problems.append(f"episodes must be at least 1; got {self.episodes}")
        if isinstance(self.max_vehicles, int) and self.max_vehicles < 1:
            problems.append(f"max_vehicles must be at least 1; got {self.max_vehicles}")
        for name in (
            "radius",
            "ttc_threshold",
            "time_cap",
            "near_miss_ttc",
            "near_miss_headway",
            "power_width",
            "power_relative",
        ):
            value = getattr(self, name)
            if not isinstance(value, int | float) or isinstance(value, bool) or value <= 0:
                problems.append(f"{name} must be a positive number; got {value!r}")
            else:
                object.__setattr__(self, name, float(value))
        if (
            isinstance(self.ttc_threshold, float)
            and isinstance(self.time_cap, float)
            and self.ttc_threshold >= self.time_cap
        ):
            # frames without a closing leader count as time_cap: they would all fall below
            problems.append(
                f"ttc_threshold ({self.ttc_threshold} s) must be below time_cap "
                f"({self.time_cap} s), the TTC given to frames without a closing leader"
            )
        widths = self.power_widths
        if not isinstance(widths, dict) or any(
            not isinstance(v, int | float) or isinstance(v, bool) or not v > 0
            for v in widths.values()
        ):
            problems.append(
                f"power_widths must be a table of metric = positive width; got {widths!r}"
            )
        else:
            object.__setattr__(self, "power_widths", {str(k): float(v) for k, v in widths.items()})
        if not isinstance(self.hard_brake, int | float) or self.hard_brake >= 0:
            problems.append(
                f"hard_brake must be a negative acceleration [m/s²]; got {self.hard_brake!r}"
            )
        else:
            object.__setattr__(self, "hard_brake", float(self.hard_brake))
        return problems

    # ------------------------------------------------------------------ forms

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> SweepConfig:
        """A config from a plain dict (TOML/JSON form); unknown keys are an error.

        Args:
            data: the fields; ``envs`` may be a table, a list of ids or a single id.
            source: named in error messages (e.g. the file).
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            known = ", ".join(f"{k} ({v})" for k, v in _FIELD_DOCS.items())
            raise ValueError(f"{source}: unknown sweep setting(s) {unknown}; known: {known}")
        fields = dict(data)
        for name in ("agents", "densities", "videos"):
            if name in fields and not isinstance(fields[name], str):
                fields[name] = tuple(fields[name])
        try:
            return cls(**fields)
        except ValueError as error:
            raise ValueError(f"{source}: {error}") from None

    @classmethod
    def from_toml(cls, path: str | os.PathLike[str]) -> SweepConfig:
        """Load a sweep from a TOML file (keys are the field names; ``[envs."<id>"]`` tables).

        Raises:
            FileNotFoundError: no such file.
            ValueError: the file is not valid TOML or not a valid sweep.
        """
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no sweep config at {path}")
        try:
            data = _toml_loads(path.read_text())
        except Exception as error:  # tomllib.TOMLDecodeError, or tomli's
            raise ValueError(f"{path}: not valid TOML: {error}") from None
        data.setdefault("name", path.stem)
        return cls.from_dict(data, source=str(path))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict that :meth:`from_dict` turns back into an equal config."""
        data = dataclasses.asdict(self)
        for name in ("agents", "densities", "videos"):
            data[name] = list(data[name])
        return data

    def replace(self, **changes: Any) -> SweepConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @property
    def config_hash(self) -> str:
        """16 hex digits of SHA-256 over the canonical JSON of every field except ``name``."""
        data = self.to_dict()
        for name in _UNHASHED:
            data.pop(name)
        for name, default in _HASHED_IF_CHANGED.items():
            if data[name] == default:
                data.pop(name)
        text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def metric_params(self) -> MetricParams:
        """The thresholds the metrics use."""
        return MetricParams(
            self.ttc_threshold,
            self.hard_brake,
            self.time_cap,
            self.near_miss_ttc,
            self.near_miss_headway,
        )

    # ------------------------------------------------------------------ tasks

    def density_axis(self) -> tuple[float | None, ...]:
        """The densities of every env: ``densities``, or ``(None,)`` without a density axis."""
        return self.densities if self.densities else (None,)

    def cell_config(self, env: str, density: float | None) -> dict[str, Any]:
        """The highway-env config of one (env, density) cell (see the module docstring)."""
        config = copy.deepcopy(self.envs[env])
        if density is None:
            return config
        defaults = env_defaults(env) or {}
        count = config.get("vehicles_count", defaults.get("vehicles_count"))
        reference = float(config.get("vehicles_density", defaults.get("vehicles_density", 1.0)))
        config["vehicles_density"] = float(density)
        config["vehicles_count"] = max(1, round(int(count) * float(density) / reference))
        return config

    def timeout_s(self, env: str, config: dict[str, Any]) -> float:
        """The wall-clock limit [s] of an episode of ``env`` with the cell config ``config``."""
        if self.episode_timeout is not None:
            return self.episode_timeout
        duration = config.get("duration", (env_defaults(env) or {}).get("duration"))
        if not isinstance(duration, int | float) or isinstance(duration, bool) or duration <= 0:
            duration = _FALLBACK_DURATION
        return max(MIN_EPISODE_TIMEOUT, TIMEOUT_PER_SIMULATED_S * float(duration))

    def tasks(self) -> list[EpisodeTask]:
        """Every episode, ordered episode index first so partial sweeps stay paired."""
        cells = {
            (env, density): self.cell_config(env, density)
            for env in self.envs
            for density in self.density_axis()
        }
        out = []
        for episode in range(self.episodes):
            for env in self.envs:
                for density in self.density_axis():
                    seed = episode_seed(self.seed, env, density, episode)
                    for agent in self.agents:
                        out.append(
                            EpisodeTask(
                                env=env,
                                agent=agent,
                                density=density,
                                episode=episode,
                                seed=seed,
                                config=copy.deepcopy(cells[env, density]),
                                max_vehicles=self.max_vehicles,
                                radius=self.radius,
                                config_hash=self.config_hash,
                                video=episode in self.videos,
                                timeout_s=self.timeout_s(env, cells[env, density]),
                            )
                        )
        return out

    def differences(self, recorded: dict[str, Any], where: str) -> list[str]:
        """The hashed fields in which a recorded config differs: ``field: VALUE in WHERE, V now``.

        The fields left out of :attr:`config_hash` (``name``, ``episode_timeout``) are left out
        here too: they decide nothing about an episode's result.

        Args:
            recorded: a config's :meth:`to_dict`, e.g. the ``config`` of a sweep's
                ``config.json`` (a dict: it need not be valid under this version).
            where: names the recorded config in the messages (e.g. its file).
        """
        mine = self.to_dict()
        return [
            f"{k}: {json.dumps(recorded.get(k))} in {where}, {json.dumps(mine[k])} now"
            for k in mine
            if k not in _UNHASHED and recorded.get(k, _HASHED_IF_CHANGED.get(k)) != mine[k]
        ]
