"""The relational SCALE-Net against the shipped CS-LSTM and SCALE-Net, per held-out set.

per_rollout.sh reports each predictor against V-LSTM; this reads its JSON and adds the pooled
ratio scalenet-r / CS-LSTM and scalenet-r / SCALE-Net at 4 s with the same bootstrap over
rollouts, written to against_shipped.json.

    python benchmarks/results/training/interactive-r/against_shipped.py [SEED]
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "popweights"))
from per_rollout import ratio  # noqa: E402


def main() -> None:
    seed = sys.argv[1] if len(sys.argv) > 1 else "2"
    relational = f"runs/interactive-r/scalenet-r-s{seed}/best"
    out = {}
    for part in ("interacting", "default"):
        document = json.loads((HERE / f"per_rollout_{part}.json").read_text())
        for name, entry in document["sets"].items():
            out[name] = {}
            for base in ("cslstm", "scalenet"):
                r = ratio(entry["rollouts"], base, relational)
                out[name][base] = r
                low, high = r["ci95"]
                print(f"{name}: scalenet-r / {base} = {r['ratio']:.3f} [{low:.3f}, {high:.3f}]")
    (HERE / "against_shipped.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
