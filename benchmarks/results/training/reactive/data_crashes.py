"""Where the vehicles of a generated dataset crash: the README's "Crashes in the data" bullet.

python benchmarks/results/training/reactive/data_crashes.py [DATASET_SPLIT_DIR ...] [--out F]

Per rollout of each split directory (default: data/reactive's train split): vehicles that crash,
split by whether their first crashed frame is in the first 2 s of the recording (a vehicle that
crashed during a ``--warmup-s`` warm-up counts at its first frame) and by congested / free-flow
rollouts, and the free-flow crash rate after 2 s per vehicle-hour (0.5 s frames). Writes
``--out`` (default data_crashes.json next to this script).
"""

from __future__ import annotations

import argparse
import json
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
        time = time - time[0]  # from the first recorded frame (the end of any warm-up)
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
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = [Path("data/reactive/rollouts/train")]
    parser.add_argument("dirs", nargs="*", type=Path, default=default)
    parser.add_argument("--out", type=Path, default=HERE / "data_crashes.json")
    args = parser.parse_args()
    missing = [str(d) for d in args.dirs if not d.is_dir()]
    if missing:
        parser.error(f"not a directory of rollouts: {missing}")
    report = {str(d): count(d) for d in args.dirs}
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
