"""Driver populations: heterogeneous, interacting NPCs whose IDM/MOBIL parameters are drawn per car.

highway-env's own traffic leaves prediction little to do: every NPC keeps its spawn speed as its
target, ``randomize_behavior`` draws only IDM's exponent, and MOBIL runs with politeness 0, a
2 m/s² imposed-braking cap and a 1 s decision delay, so after the start-up transient an NPC
changes lane about 0.04 times a minute. :class:`DriverPopulation` (a wrapper, like
:class:`envs.RandomDensity`) gives every NPC its own driver at each reset — drawn from the env's
seeded generator, so an episode is a function of its seed — and optionally makes a few of them
brake hard once (a *braking wave*: the disturbance real stop-and-go waves start from).

Parameters, per NPC (IDM: Treiber, Hennecke & Helbing 2000; MOBIL: Kesting, Treiber & Helbing
2007), each drawn uniformly from its preset's range:

====================  =========================  ==============================================
field                 highway-env attribute      meaning
====================  =========================  ==============================================
desired_speed [m/s]   ``target_speed``           IDM's v0 (highway-env clips it to the lane's
                                                 30 m/s limit)
time_gap [s]          ``TIME_WANTED``            IDM's safe time headway T
min_gap [m]           ``DISTANCE_WANTED``        IDM's jam distance s0 (highway-env measures
                                                 gaps centre to centre: s0 + length is stored)
comfort_acc [m/s²]    ``COMFORT_ACC_MAX``        IDM's maximum acceleration a
comfort_brake [m/s²]  ``−COMFORT_ACC_MIN``       IDM's comfortable deceleration b
politeness            ``POLITENESS``             MOBIL's p: 0 selfish … 1 altruistic
lane_change_gain      ``LANE_CHANGE_MIN_ACC_``   MOBIL's threshold Δa_th [m/s²]
                      ``GAIN``
lane_change_delay [s] ``LANE_CHANGE_DELAY``      time between two lane-change decisions
max_imposed_braking   ``LANE_CHANGE_MAX_``       MOBIL's safety criterion b_safe [m/s²]: the
[m/s²]                ``BRAKING_IMPOSED``        most braking a lane change may force on the
                                                 new follower (bounds cut-ins)
reaction_time [s]     (``REACTION_FRAMES``)      between computing and applying an acceleration
anticipation          (``ANTICIPATED_LEADERS``)  vehicles ahead IDM reacts to
emergency_braking     (``EMERGENCY_BRAKING``)    braking harder than this skips the delay
[m/s²]
====================  =========================  ==============================================

The presets (:data:`PRESETS`) and why their ranges are what they are:

- ``default`` — highway-env's own traffic, untouched (no draw at all: episodes are exactly
  highway-env's).
- ``heterogeneous`` — drivers as calibrations of real trajectories find them: different desired
  speeds and headways, mostly considerate. IDM's published highway parameters are
  T = 1.6 s, s0 = 2 m, a = 0.73 m/s², b = 1.67 m/s² (Treiber, Hennecke & Helbing 2000) and
  T = 1.0 s, s0 = 2 m, a = 1.0 m/s², b = 1.5 m/s² (Treiber & Kesting, *Traffic Flow Dynamics*,
  2013, table 11.2); the ranges below bracket both and spread around them, since a calibration
  per driver varies about that much. Desired speeds 16–30 m/s span a lane of trucks and cars up
  to the limit. MOBIL's paper uses a threshold Δa_th = 0.1 m/s² and b_safe = 4 m/s²; p is drawn
  from selfish (0) to considerate (0.5). The ranges are those of a scratch population measured
  on the earlier main (issue #14): ≈ 1.9 lane changes per NPC-minute, steady-state CV error at
  4 s ≈ 2 m; ``benchmarks/traffic.py`` measures them for every preset.
- ``aggressive`` — impolite, close-following drivers who cut in: short headways (0.8–1.4 s),
  p ≤ 0.1, a low threshold, and a tolerance of 3–6 m/s² braking imposed on the new follower —
  bounded by highway-env's ACC_MAX of 6 m/s², the hardest a follower can brake, so a cut-in never
  demands more than the follower has. A first version tolerated 4–8 m/s² with headways from
  0.6 s (the scratch population of issue #14): at density 2.5 it piled up, 17 NPC crashes per
  NPC-hour (``benchmarks/traffic.py``), so the ranges were narrowed to these.

- ``reactive`` — ``heterogeneous``'s drivers with the two human traits IDM leaves out, which the
  Human Driver Model adds to it (Treiber, Kesting & Helbing 2006, *Delays, inaccuracies and
  anticipation in microscopic traffic models*, Physica A 360): a **reaction time** (IDM's
  acceleration is applied 0.4–0.8 s after it was computed) and **anticipation** of the three
  vehicles ahead in the lane (see :func:`envs.highway.make_reactive_driver`; the blend is this
  project's, chosen to keep IDM's equilibrium, not HDM's formula). Why it matters for
  prediction: a driver's next 0.4–0.8 s are decided by what its leaders did before now, which
  is in the scene's history but not in the driver's own. The ranges: brake reaction times of
  drivers who expect to brake are about 0.7 s (Green 2000, *"How long does it take to stop?"*,
  Transportation Human Factors 2), ordinary ones longer; 0.4–0.8 s brackets the expecting
  driver's. Commands braking harder than 3–4 m/s² skip the delay (a hazard is braked for at
  once), and a held braking command stops a car rather than reverse it. The variants measured
  at density 2.5 (``benchmarks/traffic.py --reactive-variants``, 8 episodes, 4.4 NPC-hours each):
  NPC crashes per NPC-hour 1.6 (this preset), 0.9 (0.5–1.0 s), 2.3 (no emergency override),
  1.4 (no anticipation), 2.3 (neither): 4–10 crashes per variant, too few to rank them. A first
  version without the no-reversing rule piled up in a jam, held braking driving stopped cars
  backwards into their followers (2.6 NPC crashes per NPC-hour at density 1.5 in 8 episodes of
  ``benchmarks/traffic.py``, 0 with the rule; a scratch run of that version, not kept).

Braking waves: each NPC is, with probability ``braking_fraction``, a braker: once, at a time
drawn uniformly in ``braking_window`` (seconds after the reset), its target speed drops to
``braking_speed_factor`` × its speed for ``braking_duration`` seconds (IDM then brakes at up to
highway-env's 6 m/s² maximum), then comes back. ``info["traffic"]`` names the population, and
``info["braking_now"]`` counts the NPCs braking.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from envs.highway import frame_time, is_npc_driver, make_reactive_driver, on_frames

__all__ = ["PRESETS", "DriverPopulation", "Population", "population"]

Range = tuple[float, float]


@dataclass(frozen=True)
class Population:
    """The ranges NPC drivers are drawn from (see the module docstring for each field)."""

    name: str
    """Recorded in ``info["traffic"]`` and the manifests."""
    desired_speed: Range = (16.0, 30.0)
    """[m/s] IDM's v0."""
    time_gap: Range = (0.8, 2.0)
    """[s] IDM's T."""
    min_gap: Range = (1.5, 3.0)
    """[m] IDM's s0 (bumper to bumper)."""
    comfort_acc: Range = (0.8, 2.0)
    """[m/s²] IDM's a."""
    comfort_brake: Range = (1.5, 3.0)
    """[m/s²] IDM's b."""
    politeness: Range = (0.0, 0.5)
    """MOBIL's p."""
    lane_change_gain: Range = (0.05, 0.3)
    """[m/s²] MOBIL's Δa_th."""
    lane_change_delay: Range = (0.5, 2.0)
    """[s] between two lane-change decisions."""
    max_imposed_braking: Range = (2.0, 4.0)
    """[m/s²] MOBIL's b_safe."""
    braking_fraction: float = 0.05
    """Probability that an NPC brakes hard once in the episode (a braking wave)."""
    braking_window: Range = (5.0, 40.0)
    """[s] after the reset: when a braker brakes."""
    braking_duration: Range = (2.0, 4.0)
    """[s] how long it brakes."""
    braking_speed_factor: Range = (0.2, 0.5)
    """Its target speed while braking, as a fraction of its speed when it starts."""
    reaction_time: Range = (0.0, 0.0)
    """[s] between perceiving and acting: IDM's acceleration applied that much later (rounded
    to simulation frames; 0: IDM's instant reaction)."""
    anticipation: int = 1
    """Vehicles ahead in the lane IDM reacts to (1: IDM's own leader only)."""
    emergency_braking: Range = (6.0, 6.0)
    """[m/s²] with a reaction time: a command to brake harder than this is applied at once (a
    hazard is reacted to without the delay); 6 is highway-env's ACC_MAX, the hardest command,
    so never."""

    @property
    def reactive(self) -> bool:
        """Whether drivers get a reaction time or anticipation (:func:`make_reactive_driver`)."""
        return self.reaction_time[1] > 0 or self.anticipation > 1

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "name":
                if not isinstance(value, str) or not value:
                    raise ValueError(f"Population.name must be a non-empty string; got {value!r}")
            elif isinstance(value, tuple):
                low, high = value
                if not (np.isfinite(low) and np.isfinite(high) and 0 <= low <= high):
                    raise ValueError(
                        f"Population.{field.name} must be a range 0 <= lo <= hi; got {value}"
                    )
        if not 0.0 <= self.braking_fraction <= 1.0:
            raise ValueError(
                f"Population.braking_fraction must be in [0, 1]; got {self.braking_fraction}"
            )
        if isinstance(self.anticipation, bool) or not isinstance(self.anticipation, int):
            raise ValueError(
                f"Population.anticipation must be an integer >= 1; got {self.anticipation!r}"
            )
        if self.anticipation < 1:
            raise ValueError(f"Population.anticipation must be >= 1; got {self.anticipation}")
        if self.politeness[1] > 1.0:
            raise ValueError(f"Population.politeness must lie in [0, 1]; got {self.politeness}")


#: The named populations; ``default`` is None: highway-env's own traffic, untouched.
PRESETS: dict[str, Population | None] = {
    "default": None,
    "heterogeneous": Population("heterogeneous"),
    "aggressive": Population(
        "aggressive",
        desired_speed=(20.0, 30.0),
        time_gap=(0.8, 1.4),
        min_gap=(1.0, 2.0),
        comfort_acc=(1.5, 3.0),
        comfort_brake=(2.0, 4.0),
        politeness=(0.0, 0.1),
        lane_change_gain=(0.0, 0.1),
        lane_change_delay=(0.5, 1.0),
        max_imposed_braking=(3.0, 6.0),
        braking_fraction=0.05,
    ),
    "reactive": Population(
        "reactive",
        reaction_time=(0.4, 0.8),
        anticipation=3,
        emergency_braking=(3.0, 4.0),
    ),
}


def population(spec: str | Population | dict | None) -> Population | None:
    """A population from a preset name, a :class:`Population`, or a dict of its fields.

    Raises:
        ValueError: an unknown preset or field (naming the known ones).
    """
    if spec is None or isinstance(spec, Population):
        return spec
    if isinstance(spec, str):
        if spec not in PRESETS:
            raise ValueError(f"traffic must be one of {sorted(PRESETS)} or a table; got {spec!r}")
        return PRESETS[spec]
    if isinstance(spec, dict):
        names = {f.name for f in dataclasses.fields(Population)}
        unknown = sorted(set(spec) - names)
        if unknown:
            raise ValueError(f"unknown traffic field(s) {unknown}; known: {sorted(names)}")
        fields = {k: tuple(v) if isinstance(v, list) else v for k, v in spec.items()}
        fields.setdefault("name", "custom")
        return Population(**fields)
    raise ValueError(f"traffic must be a preset name, a Population or a dict; got {spec!r}")


class DriverPopulation(gym.Wrapper):
    """Give every NPC of a highway-env env its own driver at each reset (see the module doc).

    Args:
        env: a highway-env environment (or a wrapper of one).
        traffic: a preset name (:data:`PRESETS`), a :class:`Population`, or a dict of its fields.
    """

    def __init__(self, env: gym.Env, traffic: str | Population | dict | None = "heterogeneous"):
        super().__init__(env)
        self.population = population(traffic)
        self.name = "default" if self.population is None else self.population.name
        self._brakers: list[tuple[Any, float, float, float]] = []  # vehicle, start, end, factor
        self._saved: dict[int, float] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        """Reset, then draw every NPC's driver from the env's generator."""
        obs, info = self.env.reset(seed=seed, options=options)
        self._brakers, self._saved = [], {}
        if self.population is not None:
            self._draw(self.env.unwrapped)
        return obs, self._info(info)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        """Step; ``info`` names the population."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._info(info)

    def _info(self, info: dict) -> dict:
        info = dict(info)
        info["traffic"] = self.name
        info["braking_now"] = len(self._saved)
        return info

    def _draw(self, base: Any) -> None:
        p = self.population
        assert p is not None
        rng = base.np_random
        for vehicle in base.road.vehicles:
            if vehicle is base.vehicle or not is_npc_driver(vehicle):
                continue

            def draw(bounds: Range) -> float:
                return float(rng.uniform(*bounds))

            vehicle.target_speed = draw(p.desired_speed)
            vehicle.TIME_WANTED = draw(p.time_gap)
            vehicle.DISTANCE_WANTED = draw(p.min_gap) + vehicle.LENGTH
            vehicle.COMFORT_ACC_MAX = draw(p.comfort_acc)
            vehicle.COMFORT_ACC_MIN = -draw(p.comfort_brake)
            vehicle.POLITENESS = draw(p.politeness)
            vehicle.LANE_CHANGE_MIN_ACC_GAIN = draw(p.lane_change_gain)
            vehicle.LANE_CHANGE_DELAY = draw(p.lane_change_delay)
            vehicle.LANE_CHANGE_MAX_BRAKING_IMPOSED = draw(p.max_imposed_braking)
            if rng.uniform() < p.braking_fraction:
                start = frame_time(base) + draw(p.braking_window)
                end = start + draw(p.braking_duration)
                self._brakers.append((vehicle, start, end, draw(p.braking_speed_factor)))
            if p.reactive:
                frequency = base.config["simulation_frequency"]
                make_reactive_driver(
                    vehicle,
                    round(draw(p.reaction_time) * frequency),
                    p.anticipation,
                    draw(p.emergency_braking),
                    1.0 / frequency,
                )
        if self._brakers:
            on_frames(base, self._brake)

    def _brake(self, now: float) -> None:
        """Frame subscriber: start and end the drawn braking manoeuvres."""
        for vehicle, start, end, factor in self._brakers:
            key = id(vehicle)
            if start <= now < end and key not in self._saved:
                self._saved[key] = float(vehicle.target_speed)
                vehicle.target_speed = factor * float(vehicle.speed)
            elif now >= end and key in self._saved:
                vehicle.target_speed = self._saved.pop(key)
