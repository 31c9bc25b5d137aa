r"""``episodes.csv``: one line per finished episode, appended atomically, read back for resuming.

Only the process that runs the sweep writes the file. Each row is formatted as one complete line
(tracebacks are stored with their newlines escaped as ``\\n``, so a row is always exactly one
line) and written with a single ``os.write`` on an ``O_APPEND`` descriptor, then ``fsync``-ed,
under a lock. A ``kill -9`` can therefore stop the file only between rows; should a line still be
cut short (a full disk, a crash of the machine), :meth:`EpisodeStore.open` cuts the partial line
off before resuming. An exclusive ``flock`` on ``DIR/.sweep.lock`` (:class:`FolderLock`) keeps two
sweeps from writing one folder at the same time.
"""

from __future__ import annotations

import csv
import io
import os
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "KEY_COLUMNS",
    "EpisodeStore",
    "FolderLock",
    "escape",
    "read_episodes",
    "row_key",
    "unescape",
]

#: The columns that identify an episode within a sweep.
KEY_COLUMNS = ("env", "agent", "density", "episode")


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


def read_episodes(path: str | os.PathLike[str], escaped: Sequence[str] = ("error",)) -> list[dict]:
    """Every complete row of an ``episodes.csv`` (a partial last line is ignored), as strings."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.DictReader(io.StringIO(text)))
    for row in rows:
        for column in escaped:
            if row.get(column):
                row[column] = unescape(row[column])
    return rows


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

    def open(self) -> dict[tuple[str, str, str, int], dict[str, str]]:
        """Repair a cut-off last line and return the rows already written, by key.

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
                missing = [c for c in self.columns if c not in header]
                extra = [c for c in header if c not in self.columns]
                raise ValueError(
                    f"{self.path} has other columns than this sweep writes (missing {missing}, "
                    f"extra {extra}): the metrics registered changed since it was written; "
                    "use another output folder"
                )
            for row in read_episodes(self.path, self.escaped):
                existing.setdefault(row_key(row), row)  # a duplicate cannot win over the first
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
            temporary = self.path.with_name(self.path.name + ".tmp")
            with temporary.open("w", encoding="utf-8", newline="") as handle:
                handle.write("".join(kept))
                handle.flush()
                os.fsync(handle.fileno())
            os.close(self._fd)
            os.replace(temporary, self.path)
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
