"""Write the notebooks from the cell sources below and execute them, keeping their outputs.

    python notebooks/build.py            # all three
    python notebooks/build.py 01         # one

The sources live here so that reviews read plain Python; the committed ``.ipynb`` files carry
the outputs of one execution (small settings), so they read well on a code host. The test suite
(``tests/test_notebooks.py``) executes the committed notebooks again with ``SCALENET_SMALL=1``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent

QUICKSTART = [
    ("md", """# Quick start: predictions in a highway-env observation

`import scalenet_sim` registers `scalenet_sim/<id>` for every highway-env driving scenario: the
scenario wrapped by `envs.ScaleNetObservation`, which builds SCALE-Net's scene graph around the
ego at every step, predicts 4 s of every surrounding vehicle's future in one forward pass, and
adds both to the observation."""),
    ("code", """import os

os.environ.setdefault("SDL_AUDIODRIVER", "dummy")  # rendering off-screen: no sound device
import gymnasium as gym
import numpy as np

import agents
import scalenet_sim  # noqa: F401  (registers the scalenet_sim/<id> environments)

SMALL = os.environ.get("SCALENET_SMALL") == "1"
env = gym.make(
    "scalenet_sim/highway-v0",
    predictor="scalenet",  # the shipped checkpoint; also "cv", "vlstm", "cslstm", "oracle"
    config={"vehicles_count": 20, "vehicles_density": 1.5},
    render_mode="rgb_array",
)
obs, info = env.reset(seed=0)
{key: (value.shape, value.dtype) for key, value in obs.items()}"""),
    ("md", """Slot 0 is the ego; slots 1..M hold the nearest vehicles within 50 m. Everything is in
the ego's frame *now* (x ahead, y to the left). `predictions[j]` are slot j+1's positions at
+0.5 … +4.0 s."""),
    ("code", """obs, _, _, _, info = env.step(1)  # IDLE (the reset warmed torch up)
present = np.flatnonzero(obs["prediction_mask"])
print("vehicles in range:", info["vehicles_in_range"])
for slot in present[:3]:
    x, y, vx, vy, heading = obs["nodes"][slot + 1]
    end = obs["predictions"][slot, -1]
    print(f"slot {slot + 1}: now ({x:6.1f}, {y:5.1f}) m at {vx:4.1f} m/s "
          f"-> in 4 s ({end[0]:6.1f}, {end[1]:5.1f}) m")"""),
    ("md", """The scene graph is there too: node features X (eq. 1) in `nodes`, the normalised edge
features Ê (eqs. 2–5) in `edges`, with masks for empty slots."""),
    ("code", """edges = obs["edges"]
print("edge tensor", edges.shape, "- row sums of channel 0 over present slots:",
      np.round(edges[obs["node_mask"] == 1][:, obs["node_mask"] == 1, 0].sum(1), 3))"""),
    ("md", "`render()` draws the predictions (green, a dot every 0.5 s) and the history (grey):"),
    ("code", """%matplotlib inline
import matplotlib.pyplot as plt

frame = env.render()
plt.figure(figsize=(9, 2.5))
plt.imshow(frame)
plt.axis("off");"""),
    ("md", """## Run an agent for an episode

Agents follow one protocol (`attach`, `reset`, `act`) and declare the predictions they need.
`planner-scalenet` scores every meta-action against the SCALE-Net predictions; `idm` drives like
highway-env's own traffic."""),
    ("code", """agent = agents.load("planner-scalenet")
env = gym.make("scalenet_sim/highway-v0", predictor=agent.predictor,
               config={**agent.env_config, "vehicles_count": 20,
                       "duration": 8 if SMALL else 30})
agent.attach(env)
obs, info = env.reset(seed=1)
agent.reset(1)
speeds, done = [], False
while not done:
    obs, reward, terminated, truncated, info = env.step(agent.act(obs, info))
    speeds.append(env.unwrapped.vehicle.speed)
    done = terminated or truncated
print(f"{len(speeds)} steps, crashed: {env.unwrapped.vehicle.crashed}, "
      f"mean speed {np.mean(speeds):.1f} m/s")"""),
]

TRAIN = [
    ("md", """# Train a predictor, and compare it with constant velocity

A small highway-env dataset, a short SCALE-Net training run, and the accuracy report in the
paper's Table II layout. The shipped checkpoints were trained the same way, longer (see the
README for their exact recipe)."""),
    ("code", """import os
import tempfile
from pathlib import Path

from scalenet_sim.accuracy import accuracy_report
from scalenet_sim.data.generate import GenerationConfig, generate_dataset
from scalenet_sim.training import TrainConfig, train

SMALL = os.environ.get("SCALENET_SMALL") == "1"
work = Path(tempfile.mkdtemp(prefix="scalenet-nb-"))
config = GenerationConfig(rollouts=10 if SMALL else 20, duration=15.0 if SMALL else 30.0,
                          vehicles_count=(15, 25), seed=7)
manifest = generate_dataset(config, work / "data", workers=2, progress=False)
{split: (info["rollouts"], info["windows"]) for split, info in manifest["splits"].items()}"""),
    ("md", "Train SCALE-Net briefly (the paper's two Adam phases, cut short):"),
    ("code", """run = train(
    TrainConfig(data=str(work / "data"), model="scalenet", epochs=(2, 1) if SMALL else (6, 2),
                epoch_windows=256 if SMALL else 2048, balance="none", seed=0),
    work / "run",
    progress=False,
)
run"""),
    ("md", "RMSE at 1–4 s on the held-out split, and the improvement over constant velocity:"),
    ("code", """report = accuracy_report(
    work / "data",
    ["cv", str(work / "run" / "best"), "scalenet"],  # CV, our short run, the shipped checkpoint
    split="test",
    baseline="cv",
)
print(f"{'predictor':>40s}  " + "  ".join(f"{h:>6s}" for h in ("1s", "2s", "3s", "4s")))
for name, values in report["results"].items():
    label = "this notebook's run" if name.endswith("best") else name
    print(f"{label:>40s}  " + "  ".join(f"{values['rmse'][h]:6.3f}" for h in values["rmse"]))
print(f"{'improvement over CV at 4 s':>40s}  "
      + "  ".join(f"{n.split('/')[-2] if '/' in n else n}: {v['improvement']['4s']:+.0%}"
                  for n, v in report["results"].items()))"""),
    ("md", "The shipped checkpoint and its provenance:"),
    ("code", """from scalenet_sim import load_predictor

shipped = load_predictor("scalenet")
meta = shipped.info.metadata
minutes = meta["training_wall_s"] / 60
print(type(shipped).__name__, shipped.name, f"- trained for {minutes:.0f} min")
rmse = meta["test_metrics"]["test"]["rmse"]
print("test RMSE at 1-4 s:", {h: round(v, 3) for h, v in rmse.items()})"""),
]

SWEEP = [
    ("md", """# A density sweep in closed loop

`scalenet_sim.evaluation.run_sweep` runs every agent on the same seeded episodes (paired), each on
an env made with the predictor it declares, at each traffic density; it writes `episodes.csv`
(one row per episode, appended atomically, resumable), `summary.csv`, `report.md` and plots."""),
    ("code", """import os
import tempfile
from pathlib import Path

from scalenet_sim.evaluation import SweepConfig, paired_differences, run_sweep, write_report

SMALL = os.environ.get("SCALENET_SMALL") == "1"
config = SweepConfig(
    name="notebook",
    envs={"highway-v0": {"vehicles_count": 10, "duration": 10 if SMALL else 20}},
    agents=("idm", "planner-cv", "planner-scalenet"),
    densities=(0.5, 2.0),
    episodes=2 if SMALL else 6,
    seed=0,
)
out = Path(tempfile.mkdtemp(prefix="scalenet-sweep-"))
results = run_sweep(config, out=out, workers=2, progress=False)
print(f"{len(results.episodes)} episodes in {results.wall_s:.0f} s, {results.failed} failed")"""),
    ("md", "The per-cell summary: means with 95 % bootstrap CIs, collision rate with a Wilson CI."),
    ("code", """from scalenet_sim.evaluation import summary_table

print(summary_table(results.summary))"""),
    ("md", "Plots and the report, rebuilt from `episodes.csv` (what `scalenet-sim report` does):"),
    ("code", """import matplotlib.pyplot as plt

written = write_report(out)  # draws with matplotlib's Agg backend
print(sorted(p.name for p in written.values()))
%matplotlib inline

png = next(p for p in written.values() if p.name.startswith("collision"))
plt.figure(figsize=(7, 4))
plt.imshow(plt.imread(png))
plt.axis("off");"""),
    ("md", "A paired comparison on common seeds: the planner with SCALE-Net minus with CV."),
    ("code", """diffs = paired_differences(results.episodes, metrics=["mean_speed", "min_ttc"],
                           pairs=[("planner-cv", "planner-scalenet")])
for d in diffs:
    print(f"density {d['density']}: {d['metric']:>10s}  n={d['n']}  "
          f"{d['mean_diff']:+.2f} [{d['ci_low']:+.2f}, {d['ci_high']:+.2f}]")"""),
    ("md", "`episodes.csv` reads straight into pandas:"),
    ("code", """import pandas as pd

frame = pd.read_csv(out / "episodes.csv")
frame.groupby(["agent", "density"])[["collided", "mean_speed", "measured_density"]].mean()"""),
]

NOTEBOOKS = {"01": ("01_quickstart.ipynb", QUICKSTART), "02": ("02_train_predictor.ipynb", TRAIN),
             "03": ("03_density_sweep.ipynb", SWEEP)}


def build(cells: list[tuple[str, str]]) -> nbformat.NotebookNode:
    """A notebook from (kind, source) cells."""
    notebook = nbformat.v4.new_notebook()
    notebook.cells = [
        nbformat.v4.new_markdown_cell(src) if kind == "md" else nbformat.v4.new_code_cell(src)
        for kind, src in cells
    ]
    notebook.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                       "language": "python"}
    return notebook


def main(keys: list[str]) -> None:
    """Write and execute the chosen notebooks."""
    for key in keys or sorted(NOTEBOOKS):
        name, cells = NOTEBOOKS[key]
        notebook = build(cells)
        NotebookClient(notebook, timeout=1200, kernel_name="python3",
                       resources={"metadata": {"path": str(HERE.parent)}}).execute()
        nbformat.write(notebook, HERE / name)
        print("wrote", HERE / name)


if __name__ == "__main__":
    main(sys.argv[1:])
