r"""``episodes.csv``: one line per finished episode, appended atomically, read back for resuming.

Only the process that runs the sweep writes the file. Each row is formatted as one complete line
(tracebacks are stored with their newlines escaped as ``\\n``, so a row is always exactly one
line) and written with a single ``os.write`` on an ``O_APPEND`` descriptor, then ``fsync``-ed,
under a lock. A ``kill -9`` can therefore stop the file only between rows; should a line still be
cut short (a full disk, a crash of the machine), :meth:`EpisodeStore.open` cuts the partial line
off before resuming. An exclusive ``flock`` on ``DIR/.sweep.lock`` (:class:`FolderLock`) keeps two
sweeps from writing one folder at the same time.

Every row read back is validated (:func:`check_row`): the right number of fields, a key, a known
status, numbers where the columns hold numbers, and a key that no other row has. A damaged or
duplicated row is never counted: :meth:`EpisodeStore.open` moves it (with the reason) to
``episodes.rejected.csv`` beside the file, so that its episode is run again, and warns;
:func:`read_valid_episodes` (what the report reads) skips it and warns. Of a duplicated key
*every* copy is rejected — which one was right cannot be told — and the episode is rerun.
"""

from __future__ import annotations

import csv
import io
import math
import os
import threading
import warnings
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from scalenet_sim.evaluation.metrics import METRICS

__all__ = [
    "FIELD_COLUMNS",
    "KEY_COLUMNS",
    "STATUSES",
    "EpisodeStore",
    "FolderLock",
    "check_row",
    "episode_columns",
    "escape",
    "header_mismatch",
    "parse_row",
    "read_episodes",
    "read_numbered_episodes",
    "read_valid_episodes",
    "row_key",
    "unescape",
    "validate_rows",
]

#: The columns that identify an episode within a sweep.
KEY_COLUMNS = ("env", "agent", "density", "episode")
#: Row columns that are not metrics (after the key columns).
FIELD_COLUMNS = (
    "seed",
    "status",
    "predictor",
    "traffic",
    "warmup_redraws",
    "vehicles_count",
    "vehicles_density",
    "policy_frequency",
    "config_hash",
    "git_commit",
    "scalenet_sim_version",
    "highway_env_version",
    "gymnasium_version",
    "torch_version",
    "python_version",
    "host",
)
STATUSES = ("ok", "failed")
_TAIL_COLUMNS = ("wall_s", "error")
_INT_COLUMNS = ("episode", "seed", "warmup_redraws", "vehicles_count", "policy_frequency")
_FLOAT_COLUMNS = ("vehicles_density", "wall_s")
#: Columns every row must fill, whatever its status.
_REQUIRED = ("env", "agent", "episode", "seed", "status", "wall_s")


def episode_columns(metrics: Iterable[str] | None = None) -> list[str]:
    """The header of ``episodes.csv``: key, fields, every registered metric, wall time, error."""
    names = list(METRICS) if metrics is None else list(metrics)
    return [*KEY_COLUMNS, *FIELD_COLUMNS, *names, *_TAIL_COLUMNS]


def header_mismatch(path: Path, header: Sequence[str], columns: Sequence[str]) -> str:
    """Why a sweep cannot resume into ``path``, whose header is not the columns it writes.

    Resuming into such a file is refused rather than migrated: its rows were computed by
    another version of the evaluator (columns added since may come with changed definitions,
    e.g. the prediction scores that now leave crashed vehicles out), so mixing them with new
    rows would compare different things under one name.
    """
    missing = [c for c in columns if c not in header]
    extra = [c for c in header if c not in columns]
    return (
        f"{path} was written by another version of the evaluator: its header has other columns "
        f"than this sweep writes (missing {missing}, extra {extra}). Its rows are not mixed with "
        f"new ones: run the sweep into a new --out folder (the episodes are the same: seeds "
        f"depend only on the sweep config), or move {path.name} aside to rerun every episode "
        f"there; `scalenet-sim report {path.parent}` still rebuilds the old folder's report."
    )


def _is_numeric(column: str) -> bool:
    return column in _FLOAT_COLUMNS or (
        column in METRICS and METRICS[column].aggregate != "category"
    )


def parse_row(row: dict[str, Any]) -> dict[str, Any]:
    """A row with numbers as numbers (metric columns as float, ``""`` as NaN), text as text."""
    out = dict(row)
    for column, value in row.items():
        if column in _INT_COLUMNS:
            out[column] = int(float(value)) if value not in ("", None) else None
        elif _is_numeric(column):
            out[column] = float(value) if value not in ("", None) else math.nan
    return out


def check_row(row: dict[str, Any]) -> str | None:
    """Why a row read from ``episodes.csv`` is damaged, or None when it is sound.

    A sound row has exactly the header's fields, its required columns filled, a status of
    :data:`STATUSES`, an integer where the column holds integers (the episode index ≥ 0), a
    number where it holds numbers, and — for an ``ok`` row — a number in every numeric metric
    column (NaN is written as ``nan``; an empty cell is a cut row).
    """
    if None in row:  # csv.DictReader's key for fields beyond the header
        return f"{len(row) - 1 + len(row[None])} fields, the header has {len(row) - 1}"
    short = [c for c, v in row.items() if v is None]
    if short:
        return (
            f"too few fields (nothing for {', '.join(short[:3])}{', …' if len(short) > 3 else ''})"
        )
    for column in _REQUIRED:
        if column in row and row[column] == "":
            return f"{column} is empty"
    if row.get("status") not in STATUSES:
        return f"status is {row.get('status')!r}, expected one of {list(STATUSES)}"
    ok = row["status"] == "ok"
    for column, value in row.items():
        if value == "" and not (ok and _is_numeric(column) and column in METRICS):
            continue
        try:
            if column == "episode":
                if not value.isdigit():
                    raise ValueError
            elif column in _INT_COLUMNS:
                if not float(value).is_integer():
                    raise ValueError
            elif _is_numeric(column):
                float(value)
        except ValueError:
            kind = "an integer" if column in _INT_COLUMNS else "a number"
            return f"{column} is {value!r}, not {kind}"
    return None


Check = Callable[[dict[str, Any]], "str | None"]


def validate_rows(
    numbered: Sequence[tuple[int, dict[str, Any]]], belongs: Check | None = None
) -> tuple[list[dict[str, Any]], list[tuple[int, str]]]:
    """Split rows into the sound ones and ``(line, reason)`` of the damaged or duplicated ones.

    Args:
        numbered: ``(file line, row)`` pairs as :func:`read_numbered_episodes` gives them.
        belongs: a further check of a sound row (e.g. that it is an episode of this sweep, with
            this sweep's seed and config hash): the reason it does not belong, or None.
    """
    reasons: dict[int, str] = {}
    for line, row in numbered:
        reason = check_row(row)
        if reason is None and belongs is not None:
            reason = belongs(row)
        if reason is not None:
            reasons[line] = reason
    counts = Counter(row_key(r) for n, r in numbered if n not in reasons)
    for line, row in numbered:
        key = row_key(row) if line not in reasons else None
        if key is not None and counts[key] > 1:
            reasons[line] = f"episode {key} has {counts[key]} rows: every copy is dropped"
    sound = [r for n, r in numbered if n not in reasons]
    return sound, sorted(reasons.items())


def _warn_rejected(path: Path, rejected: Sequence[tuple[int, str]], action: str) -> None:
    shown = "; ".join(f"line {line}: {reason}" for line, reason in rejected[:5])
    more = f"; and {len(rejected) - 5} more" if len(rejected) > 5 else ""
    warnings.warn(
        f"{path}: {len(rejected)} damaged or duplicated row(s) {action} ({shown}{more})",
        RuntimeWarning,
        stacklevel=3,
    )


def escape(text: str) -> str:
    r"""Backslashes doubled, newlines as ``\\n``, carriage returns as ``\\r``: one line of text."""
    return text.replace("\\", "\\\\").replace("\n", "\\n").replace("\r", "\\r")


def unescape(text: str) -> str:
    """The inverse of :func:`escape`."""
    out, i = [], 0
    while i < len(text):
        char = text[i]
        if char == "\\" and i + 1 < len(text):
            nxt = text[i + 1]
            out.append({"n": "\n", "r": "\r", "\\": "\\"}.get(nxt, "\\" + nxt))
            i += 2
        else:
            out.append(char)
            i += 1
    return "".join(out)


def row_key(row: dict[str, Any]) -> tuple[str, str, str, int]:
    """``(env, agent, density, episode)`` of a row (CSV text or in-memory values)."""
    return (str(row["env"]), str(row["agent"]), str(row["density"]), int(row["episode"]))


def _format(value: Any) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float):
        return repr(value)  # shortest text that reads back as the same float
    return "" if value is None else str(value)


def _line(columns: Sequence[str], row: dict[str, Any], escaped: Sequence[str]) -> str:
    values = []
    for column in columns:
        text = _format(row.get(column, ""))
        if column in escaped:
            text = escape(text)
        elif "\n" in text or "\r" in text:
            raise ValueError(f"column {column!r} holds a line break: {text!r}")
        values.append(text)
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(values)
    return buffer.getvalue()


def read_numbered_episodes(
    path: str | os.PathLike[str], escaped: Sequence[str] = ("error",)
) -> list[tuple[int, dict[str, Any]]]:
    """``(file line, row of strings)`` of every line after the header; nothing validated.

    A partial last line (no newline) and blank lines are left out. As with
    :class:`csv.DictReader`, fields beyond the header are listed under the key None and missing
    ones are None.
    """
    text = Path(path).read_text(encoding="utf-8")
    lines = text.split("\n")[:-1]  # the last piece is "" or a partial line
    if not lines:
        return []
    header = next(csv.reader([lines[0]]))
    numbered = []
    for number, line in enumerate(lines[1:], 2):
        if not line:
            continue
        values = next(csv.reader([line]), [])
        row: dict[Any, Any] = dict(zip(header, values, strict=False))
        for column in header[len(values) :]:
            row[column] = None
        if len(values) > len(header):
            row[None] = values[len(header) :]
        for column in escaped:
            if row.get(column):
                row[column] = unescape(row[column])
        numbered.append((number, row))
    return numbered


def read_episodes(path: str | os.PathLike[str], escaped: Sequence[str] = ("error",)) -> list[dict]:
    """Every line of an ``episodes.csv`` as a row of strings (a partial last line is ignored).

    Rows are not validated here: :func:`read_valid_episodes` does.
    """
    return [row for _, row in read_numbered_episodes(path, escaped)]


def read_valid_episodes(
    path: str | os.PathLike[str],
    escaped: Sequence[str] = ("error",),
    belongs: Check | None = None,
) -> list[dict]:
    """The sound rows of an ``episodes.csv`` (:func:`validate_rows`); warns of the others."""
    sound, rejected = validate_rows(read_numbered_episodes(path, escaped), belongs)
    if rejected:
        _warn_rejected(Path(path), rejected, "skipped")
    return sound


class FolderLock:
    """An exclusive ``flock`` on ``DIR/.sweep.lock`` (released on close, or by the kernel on exit).

    Raises:
        FileExistsError: another process holds it.
    """

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.path = Path(folder) / ".sweep.lock"
        self._fd: int | None = None
        try:
            import fcntl
        except ImportError:  # pragma: no cover - not POSIX: no cross-process lock
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise FileExistsError(
                f"{self.path.parent} is being written by another sweep (it holds {self.path}); "
                "wait for it to finish or choose another output folder"
            ) from None
        self._fd = fd

    def close(self) -> None:
        """Release the lock."""
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EpisodeStore:
    """Append-only ``episodes.csv`` with resuming.

    Args:
        path: the CSV file.
        columns: its header (the first line of a new file; an existing file must have it).
        escaped: columns whose line breaks are escaped (the traceback).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        columns: Sequence[str],
        escaped: Sequence[str] = ("error",),
    ) -> None:
        self.path = Path(path)
        self.columns = list(columns)
        self.escaped = tuple(escaped)
        self._fd: int | None = None
        self._lock = threading.Lock()

    def open(self, belongs: Check | None = None) -> dict[tuple[str, str, str, int], dict[str, str]]:
        """Repair a cut-off last line and return the sound rows already written, by key.

        Damaged, duplicated and (with ``belongs``) foreign rows are moved to
        ``episodes.rejected.csv`` with their reasons, with a warning (:func:`validate_rows`).

        Raises:
            ValueError: the existing file's header is not this sweep's columns.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existing: dict[tuple[str, str, str, int], dict[str, str]] = {}
        if self.path.exists() and self.path.stat().st_size > 0:
            self._repair()
            with self.path.open(encoding="utf-8", newline="") as handle:
                header = next(csv.reader(handle), None)
            if header is not None and header != self.columns:
                raise ValueError(header_mismatch(self.path, header, self.columns))
            numbered = read_numbered_episodes(self.path, self.escaped)
            sound, rejected = validate_rows(numbered, belongs)
            if rejected:
                self._reject(rejected)
            existing = {row_key(row): row for row in sound}
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        if os.fstat(self._fd).st_size == 0:
            self._write(_line(self.columns, {c: c for c in self.columns}, ()))
        return existing

    def _repair(self) -> None:
        """Cut a partial last line (no trailing newline) off the file."""
        with self.path.open("rb+") as handle:
            data = handle.read()
            if data.endswith(b"\n"):
                return
            handle.truncate(data.rfind(b"\n") + 1)
            handle.flush()
            os.fsync(handle.fileno())

    def _reject(self, rejected: Sequence[tuple[int, str]]) -> None:
        """Move the rejected lines to ``episodes.rejected.csv`` (with reasons), atomically."""
        lines = self.path.read_text(encoding="utf-8").split("\n")
        header, numbers = lines[0], {line for line, _ in rejected}
        kept = [header, *(t for n, t in enumerate(lines[1:], 2) if n not in numbers and t)]
        archive = self.path.with_name(self.path.stem + ".rejected.csv")
        new_archive = not archive.exists()
        with archive.open("a", encoding="utf-8", newline="") as handle:
            if new_archive:
                handle.write("line,reason,text\n")
            for line, reason in rejected:
                text = lines[line - 1] if line - 1 < len(lines) else ""
                handle.write(
                    _line(
                        ("line", "reason", "text"),
                        {"line": line, "reason": reason, "text": text},
                        ("text",),
                    )
                )
            handle.flush()
            os.fsync(handle.fileno())
        self._replace("".join(t + "\n" for t in kept))
        _warn_rejected(
            self.path, rejected, f"moved to {archive.name}; their episodes will be run again"
        )

    def _replace(self, text: str) -> None:
        """Write ``text`` to a temporary file and rename it over the store (crash-safe)."""
        temporary = self.path.with_name(self.path.name + ".tmp")
        with temporary.open("w", encoding="utf-8", newline="") as handle:
            handle.write(text)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, self.path)

    def _write(self, line: str) -> None:
        assert self._fd is not None
        data = line.encode("utf-8")
        with self._lock:
            written = os.write(self._fd, data)
            if written != len(data):  # pragma: no cover - a full disk
                raise OSError(f"short write to {self.path}: {written} of {len(data)} bytes")
            os.fsync(self._fd)

    def drop(self, keys: set[tuple[str, str, str, int]]) -> None:
        """Rewrite the file without the rows of ``keys`` (atomically: a new file renamed over)."""
        assert self._fd is not None
        with self._lock:
            text = self.path.read_text(encoding="utf-8")
            header, _, body = text.partition("\n")
            kept = [header + "\n"]
            # rows end in "\n" only; str.splitlines would also split inside an escaped
            # traceback at characters such as \x0c or \u2028
            for line in (piece + "\n" for piece in body.split("\n") if piece):
                row = next(csv.DictReader(io.StringIO(header + "\n" + line)))
                if row_key(row) not in keys:
                    kept.append(line)
            os.close(self._fd)
            self._replace("".join(kept))
            self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)

    def append(self, row: dict[str, Any]) -> None:
        """Write one row as one line and make it durable before returning."""
        self._write(_line(self.columns, row, self.escaped))

    def close(self) -> None:
        """Close the file."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
