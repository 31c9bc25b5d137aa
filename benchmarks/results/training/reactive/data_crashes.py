"""Where the vehicles of a generated dataset crash: the README's "Crashes in the data" bullet.

python benchmarks/results/training/reactive/data_crashes.py [DATASET_SPLIT_DIR ...]

Per rollout of each split directory (default: data/reactive's train split): vehicles that crash,
split by whether their first crashed frame is in the first 2 s and by congested / free-flow
rollouts, and the free-flow crash rate after 2 s per vehicle-hour (0.5 s frames). Writes
data_crashes.json next to this script.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from scalenet_sim.data.rollout import load_rollout

HERE = Path(__file__).resolve().parent
EARLY = 2.0  # [s]


def count(directory: Path) -> dict:
    out = {"rollouts": {"congested": 0, "free": 0}, "crashed_vehicles": 0,
           "early": {"congested": 0, "free": 0}, "later": {"congested": 0, "free": 0},
           "free_vehicle_hours_after_early": 0.0}  # fmt: skip
    for path in sorted(directory.glob("*.npz")):
        rollout = load_rollout(path)
        crashed, time = np.asarray(rollout.crashed), np.asarray(rollout.time)
        regime = "congested" if rollout.source["traffic"].get("congested") else "free"
        out["rollouts"][regime] += 1
        first = time[crashed.argmax(axis=0)[crashed.any(axis=0)]]
        out["crashed_vehicles"] += len(first)
        out["early"][regime] += int((first <= EARLY).sum())
        out["later"][regime] += int((first > EARLY).sum())
        if regime == "free":
            valid = np.asarray(rollout.valid)[time > EARLY]
            out["free_vehicle_hours_after_early"] += float(valid.sum()) * 0.5 / 3600.0
    hours = out["free_vehicle_hours_after_early"]
    rate = out["later"]["free"] / hours if hours else None
    out["free_crashes_per_vehicle_hour_after_early"] = rate
    return out


def main() -> None:
    dirs = [Path(a) for a in sys.argv[1:]] or [Path("data/reactive/rollouts/train")]
    report = {str(d): count(d) for d in dirs}
    (HERE / "data_crashes.json").write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
