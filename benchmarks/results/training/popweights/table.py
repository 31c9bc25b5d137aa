"""The README's tables of the population-weighted fine-tune, from evaluate.sh's reports.

python benchmarks/results/training/popweights/table.py
"""

from __future__ import annotations

import json
from pathlib import Path

from scalenet_sim.accuracy import dense_rmse

HERE = Path(__file__).resolve().parent
SETS = ("test", "heterogeneous", "aggressive", "default")
NAMES = {
    "cv": "CV",
    "runs/shipped-v1/{m}": "{M}, before mixed traffic (0d36936)",
    "runs/shipped-v2/{m}": "{M}, shipped (mixed traffic)",
    "runs/popw/control/{m}/best": "{M}, fine-tuned, no weights (control)",
    "runs/popw/weighted/{m}/best": "{M}, fine-tuned, population-weighted",
}
MODELS = {"vlstm": "V-LSTM", "scalenet": "SCALE-Net"}


def label(key: str) -> str:
    for pattern, text in NAMES.items():
        for m, pretty in MODELS.items():
            if key == pattern.format(m=m):
                return text.format(M=pretty)
    return key


def main() -> None:
    reports = {s: json.loads((HERE / f"accuracy_{s}.json").read_text()) for s in SETS}
    print(
        "| predictor | "
        + " | ".join(f"{s}: 4 s (1 s)" for s in SETS)
        + " | aggressive, ≥ 8 vehicles |"
    )
    print("|---|" + "---|" * (len(SETS) + 1))
    for key in reports["test"]["results"]:
        cells = []
        for s in SETS:
            r = reports[s]["results"][key]["rmse"]
            cells.append(f"{r['4s']:.3f} ({r['1s']:.3f})")
        agg = dense_rmse(reports["aggressive"]["results"][key])
        print(f"| {label(key)} | " + " | ".join(cells) + f" | {agg:.3f} |")
    print()
    for s in SETS:
        print(
            s,
            reports[s]["windows"],
            "windows,",
            reports[s]["results"]["cv"]["vehicles"],
            "targets at 4 s",
        )


if __name__ == "__main__":
    main()
