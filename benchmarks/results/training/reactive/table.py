"""The README's table of the reactive-traffic fine-tune, from evaluate.sh's reports.

python benchmarks/results/training/reactive/table.py
"""

from __future__ import annotations

import json
from pathlib import Path

from scalenet_sim.accuracy import dense_rmse

HERE = Path(__file__).resolve().parent
SETS = {"test": "data/reactive test split", "heldout": "data/heldout-reactive"}
MODELS = {"vlstm": "V-LSTM", "cslstm": "CS-LSTM", "scalenet": "SCALE-Net"}


SHIPPED, EIGHT, LONG = "scalenet_sim/checkpoints", "runs/reactive", "runs/reactive-long"
#: run directory → (label, the V-LSTM of the same schedule that the ratio is taken against)
RUNS = {
    SHIPPED + "/{m}": ("{M}, shipped", SHIPPED + "/vlstm"),
    EIGHT + "/{m}/best": ("{M}, fine-tuned 8 epochs", EIGHT + "/vlstm/best"),
    LONG + "/{m}/best": ("{M}, fine-tuned 8 + 16 epochs", LONG + "/vlstm/best"),
    LONG + "-s6/{m}/best": ("{M}, fine-tuned 8 + 16 epochs, seed 6", LONG + "-s6/vlstm/best"),
    EIGHT + "/scalenet-seed4/best": ("SCALE-Net, 8 epochs, seed 4", EIGHT + "/vlstm/best"),
    EIGHT + "/scalenet-proximity/best": (
        "SCALE-Net, proximity edges, fine-tuned 8 epochs",
        EIGHT + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-difference/best": (
        "SCALE-Net, fresh EGCN on the 8-epoch V-LSTM, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-proximity/best": (
        "SCALE-Net, fresh EGCN with proximity edges, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-signed/best": (
        "SCALE-Net, fresh EGCN with signed edges, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-velocity/best": (
        "SCALE-Net, fresh EGCN with node velocity change, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-onelayer/best": (
        "SCALE-Net, fresh EGCN with one layer, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-lanes/best": (
        "SCALE-Net, fresh EGCN on lane neighbours, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-separate/best": (
        "SCALE-Net, fresh EGCN with one W_gcn per channel, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-signed-separate/best": (
        "SCALE-Net, fresh EGCN with signed edges and one W_gcn per channel, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-relations/best": (
        "SCALE-Net, fresh EGCN with lane-slot relations, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-relations-velocity/best": (
        "SCALE-Net, fresh EGCN with lane-slot relations and node velocity change, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-relative/best": (
        "SCALE-Net, fresh EGCN with lane-slot relations and relative messages, 16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-relative-unit/best": (
        "SCALE-Net, fresh EGCN with lane-slot relations, relative messages and no eqs. 6–7, "
        "16 epochs",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-relative-unit-s6/best": (
        "SCALE-Net, fresh EGCN with lane-slot relations, relative messages and no eqs. 6–7, "
        "16 epochs, seed 6",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/scalenet-fresh-difference-s6/best": (
        "SCALE-Net, fresh EGCN on the 8-epoch V-LSTM, 16 epochs, seed 6",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/slots-fresh-s6/best": (
        "Diagnostic, not SCALE-Net: six lane-neighbour slots instead of the EGCN, 16 epochs, "
        "seed 6",
        LONG + "/vlstm/best",
    ),
    EIGHT + "/slots-fresh/best": (
        "Diagnostic, not SCALE-Net: six lane-neighbour slots instead of the EGCN, 16 epochs",
        LONG + "/vlstm/best",
    ),
    "runs/reactive-48/{m}/best": (
        "{M}, fine-tuned 8 + 16 + 24 epochs",
        "runs/reactive-48/vlstm/best",
    ),
}


def describe(key: str) -> tuple[str, str | None]:
    """The row's label and its V-LSTM twin (None for CV)."""
    if key == "cv":
        return "CV", None
    for pattern, (text, twin) in RUNS.items():
        for m, pretty in MODELS.items():
            if key == pattern.format(m=m):
                return text.format(M=pretty), twin
    return key, None


def load(name: str) -> dict:
    """``accuracy_<name>.json`` and the predictors of any ``accuracy_<name>_<more>.json``.

    A ``<more>`` report is a later run scored alone on the same seeded windows; a predictor in
    both must agree.
    """
    report = json.loads((HERE / f"accuracy_{name}.json").read_text())
    for path in sorted(HERE.glob(f"accuracy_{name}_*.json")):
        more = json.loads(path.read_text())
        if (more["split"], more["windows"]) != (report["split"], report["windows"]):
            raise SystemExit(f"{path.name} scored other windows than accuracy_{name}.json")
        for key, values in more["results"].items():
            known = report["results"].setdefault(key, values)
            if known["rmse"] != values["rmse"]:
                raise SystemExit(f"{key} differs between {path.name} and accuracy_{name}.json")
    return report


def main() -> None:
    reports = {s: load(s) for s in SETS}
    head = [f"{t}: 1 / 2 / 3 / 4 s" for t in SETS.values()]
    head += [f"{t}: 4 s, ≥ 8 vehicles (× V-LSTM)" for t in SETS.values()]
    print("| predictor | " + " | ".join(head) + " |")
    print("|---|" + "---|" * (2 * len(SETS)))
    for key in reports["test"]["results"]:
        cells, dense_cells = [], []
        for s in SETS:
            results = reports[s]["results"]
            r = results[key]["rmse"]
            cells.append(" / ".join(f"{r[h]:.3f}" for h in ("1s", "2s", "3s", "4s")))
            twin = describe(key)[1]
            value = dense_rmse(results[key])
            ratio = value / dense_rmse(results[twin]) if twin in results else float("nan")
            dense_cells.append(f"{value:.3f}" + (f" ({ratio:.3f}×)" if ratio == ratio else ""))
        print(f"| {describe(key)[0]} | " + " | ".join(cells + dense_cells) + " |")
    print()
    print("| predictor (data/heldout-reactive, 4 s) | keeps lane | changes left | changes right |")
    print("|---|---|---|---|")
    held = reports["heldout"]["results"]
    for key in held:
        by = held[key]["by_maneuver"]
        cells = [f"{by[m]['4s']:.3f} ({by[m]['vehicles']})" for m in ("LK", "LCL", "LCR")]
        print(f"| {describe(key)[0]} | " + " | ".join(cells) + " |")
    print()
    for s in SETS:
        print(
            s, reports[s]["windows"], "windows,", reports[s]["results"]["cv"]["vehicles"], "targets"
        )


if __name__ == "__main__":
    main()
