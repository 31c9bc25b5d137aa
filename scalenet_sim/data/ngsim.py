"""Read NGSIM vehicle-trajectory CSV files into rollouts on the 0.5 s grid.

The NGSIM (US-101, I-80) trajectory tables have one row per vehicle and 10 Hz frame, with columns
``Vehicle_ID, Frame_ID, Total_Frames, Global_Time, Local_X, Local_Y, Global_X, Global_Y,
v_Length, v_Width, v_Class, v_Vel, v_Acc, Lane_ID, Preceding, Following, Space_Headway,
Time_Headway``, in feet and feet per second. This reader needs ``Vehicle_ID``, ``Frame_ID``,
``Local_X``, ``Local_Y`` and ``Lane_ID``; other columns are ignored.

Conversion (so NGSIM scenes look like highway-env scenes):

- world x = ``Local_Y`` (along the road, direction of travel) and world y = ``Local_X`` (across
  the road, growing to the right — as lane ids and highway-env's y do), both × 0.3048 m/ft;
- velocity from positions by central differences on the 10 Hz frames (one-sided at a track's
  ends), heading = atan2(vy, vx) (held from the last frame faster than 0.5 m/s when slower);
- frames every 5th 10 Hz frame (0.5 s), counted from the file's first frame;
- the recording is cut into segments of ``segment`` seconds, each a :class:`Rollout` holding the
  vehicles present in it. Duplicate (vehicle, frame) rows keep their first occurrence.
"""

from __future__ import annotations

import csv
import itertools
import os
from pathlib import Path

import numpy as np

from scalenet_sim.data.rollout import GRID_DT, Rollout

__all__ = ["FEET", "REQUIRED_COLUMNS", "import_ngsim", "read_ngsim"]

FEET = 0.3048  # [m / ft]
REQUIRED_COLUMNS = ("Vehicle_ID", "Frame_ID", "Local_X", "Local_Y", "Lane_ID")
FRAME_DT = 0.1  # [s] NGSIM's 10 Hz


def _read_columns(path: Path) -> dict[str, np.ndarray]:
    with path.open(newline="") as handle:
        reader = csv.reader(handle)
        try:
            header = [name.strip() for name in next(reader)]
        except StopIteration:
            raise ValueError(f"{path}: empty file, expected an NGSIM CSV with a header") from None
        missing = [c for c in REQUIRED_COLUMNS if c not in header]
        if missing:
            raise ValueError(
                f"{path}: missing NGSIM column(s) {missing}; need {list(REQUIRED_COLUMNS)}, "
                f"found {header}"
            )
        index = {c: header.index(c) for c in REQUIRED_COLUMNS}
        values: dict[str, list[float]] = {c: [] for c in REQUIRED_COLUMNS}
        for line, row in enumerate(reader, start=2):
            if not row:
                continue
            for column, i in index.items():
                try:
                    values[column].append(float(row[i]))
                except (ValueError, IndexError):
                    cell = row[i] if i < len(row) else "<missing>"
                    raise ValueError(
                        f"{path}: line {line}, column {column!r}: expected a number, got {cell!r}"
                    ) from None
    if not values["Frame_ID"]:
        raise ValueError(f"{path}: no data rows")
    return {c: np.asarray(v) for c, v in values.items()}


def read_ngsim(path: str | os.PathLike[str], segment: float = 60.0) -> list[Rollout]:
    """Read an NGSIM trajectory CSV into rollouts of ``segment`` seconds (see the module doc).

    Raises:
        ValueError: naming the file, and the column or line, when the table is not NGSIM-shaped.
    """
    path = Path(path)
    if segment < 8.0:
        raise ValueError(f"segment must be >= 8 s (one 16-frame window); got {segment}")
    columns = _read_columns(path)
    vehicle = columns["Vehicle_ID"].astype(np.int64)
    frame = columns["Frame_ID"].astype(np.int64)
    # Sort by (vehicle, frame) and drop duplicate rows.
    order = np.lexsort((frame, vehicle))
    vehicle, frame = vehicle[order], frame[order]
    keep = np.ones(len(order), dtype=bool)
    keep[1:] = (vehicle[1:] != vehicle[:-1]) | (frame[1:] != frame[:-1])
    order, vehicle, frame = order[keep], vehicle[keep], frame[keep]
    x = columns["Local_Y"][order] * FEET
    y = columns["Local_X"][order] * FEET
    lane = columns["Lane_ID"][order].astype(np.int16)
    vx, vy = np.zeros_like(x), np.zeros_like(y)
    heading = np.zeros_like(x)
    ids, first = np.unique(vehicle, return_index=True)
    bounds = np.append(first, len(vehicle))
    for a, b in itertools.pairwise(bounds):
        t = frame[a:b] * FRAME_DT
        if b - a >= 2:
            vx[a:b] = np.gradient(x[a:b], t)
            vy[a:b] = np.gradient(y[a:b], t)
        angle = np.arctan2(vy[a:b], vx[a:b])
        moving = np.hypot(vx[a:b], vy[a:b]) > 0.5
        # Hold the heading of the last moving frame while (nearly) stopped.
        last_index = np.maximum.accumulate(np.where(moving, np.arange(b - a), 0))
        heading[a:b] = np.where(moving[last_index], angle[last_index], 0.0)
    step = round(GRID_DT / FRAME_DT)
    frame0 = int(frame.min())
    on_grid = (frame - frame0) % step == 0
    grid_index = (frame - frame0) // step
    per_segment = round(segment / GRID_DT)
    n_grid = int(grid_index.max()) + 1
    rollouts = []
    for seg_start in range(0, n_grid, per_segment):
        in_segment = on_grid & (grid_index >= seg_start) & (grid_index < seg_start + per_segment)
        if not in_segment.any():
            continue
        seg_vehicles, slot = np.unique(vehicle[in_segment], return_inverse=True)
        t_local = grid_index[in_segment] - seg_start
        n_frames = int(min(per_segment, n_grid - seg_start))
        states = np.zeros((n_frames, len(seg_vehicles), 5), dtype=np.float32)
        valid = np.zeros((n_frames, len(seg_vehicles)), dtype=bool)
        lanes = np.full((n_frames, len(seg_vehicles)), -1, dtype=np.int16)
        states[t_local, slot] = np.stack(
            (x[in_segment], y[in_segment], vx[in_segment], vy[in_segment], heading[in_segment]),
            axis=-1,
        )
        valid[t_local, slot] = True
        lanes[t_local, slot] = lane[in_segment]
        rollouts.append(Rollout(
            states=states, valid=valid, lane=lanes,
            crashed=np.zeros_like(valid),
            time=(seg_start + np.arange(n_frames)) * GRID_DT,
            seed=seg_start,
            source={"ngsim_file": str(path), "segment_start_s": seg_start * GRID_DT,
                    "vehicle_ids": seg_vehicles.tolist(), "n_vehicles_in_file": len(ids)},
        ))
    return rollouts


def import_ngsim(
    paths: list[str | os.PathLike[str]],
    directory: str | os.PathLike[str],
    split: str,
    segment: float = 60.0,
) -> list[Path]:
    """Convert NGSIM CSV files into rollouts of a dataset directory's ``split``.

    The paper tests on the third I-80 recording and trains on the others: import each file into
    the split it belongs to. Files already imported are refused (rollouts are never overwritten).

    Returns:
        The rollout files written.
    """
    from scalenet_sim.data.rollout import save_rollout

    if split not in ("train", "val", "test"):
        raise ValueError(f"split must be train, val or test; got {split!r}")
    written = []
    for path in paths:
        for rollout in read_ngsim(path, segment=segment):
            name = f"ngsim-{Path(path).stem}-{int(rollout.time[0]):06d}.npz"
            written.append(save_rollout(rollout, Path(directory) / "rollouts" / split / name))
    return written
