r"""Do two sweeps of the same config give the same rows? The guard of behaviour-keeping changes.

Compares two ``episodes.csv`` files episode by episode, in every column except the wall-clock
ones (``wall_s``, ``agent_ms``, ``env_steps_per_s``, the prediction latencies) and the host, and
writes what differs to a JSON file. Used for the restructuring of issue #13: the same sweeps run
with the code before (a ``git worktree`` of the earlier commit on ``PYTHONPATH``) and after::

    git worktree add /tmp/before <commit>
    (cd /tmp && PYTHONPATH=/tmp/before python -c "...run_sweep(config, out='/tmp/rows-before')")
    python -c "...run_sweep(config, out='/tmp/rows-after')"
    python benchmarks/same_rows.py /tmp/rows-before/episodes.csv /tmp/rows-after/episodes.csv \\
        --label quick --out benchmarks/results/same_rows.json
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

#: Columns that measure wall-clock time or name the machine: they differ between any two runs.
WALL_CLOCK = ("wall_s", "agent_ms", "env_steps_per_s", "pred_latency_median", "pred_latency_p95")
IGNORED = (*WALL_CLOCK, "host", "error")


def compare(before: Path, after: Path) -> dict:
    """Episodes, columns compared, and every (episode, column) whose text differs."""
    rows_a = list(csv.DictReader(before.open(newline="")))
    rows_b = list(csv.DictReader(after.open(newline="")))

    def by_key(rows: list[dict]) -> dict:
        return {(r["env"], r["agent"], r["density"], r["episode"]): r for r in rows}

    a, b = by_key(rows_a), by_key(rows_b)
    columns = [c for c in (rows_a[0] if rows_a else {}) if c not in IGNORED]
    differences = [
        {"episode": list(key), "column": column, "before": a[key][column], "after": b[key][column]}
        for key in sorted(set(a) & set(b))
        for column in columns
        if a[key][column] != b[key].get(column)
    ]
    return {
        "episodes_before": len(a),
        "episodes_after": len(b),
        "same_episodes": set(a) == set(b),
        "columns_compared": columns,
        "columns_ignored": list(IGNORED),
        "agents": sorted({key[1] for key in a}),
        "envs": sorted({key[0] for key in a}),
        "differences": differences,
        "identical": set(a) == set(b) and not differences,
    }


def main() -> None:
    """Compare and write (or extend) the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--label", required=True, help="name of this comparison in the JSON")
    parser.add_argument("--note", default="", help="how the two sweeps were run")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/same_rows.json"))
    args = parser.parse_args()
    result = {**compare(args.before, args.after), "note": args.note}
    existing = json.loads(args.out.read_text()) if args.out.exists() else {}
    existing[args.label] = result
    args.out.write_text(json.dumps(existing, indent=2) + "\n")
    verdict = "identical" if result["identical"] else f"{len(result['differences'])} differences"
    print(f"{args.label}: {result['episodes_after']} episodes, {verdict}")


if __name__ == "__main__":
    main()
