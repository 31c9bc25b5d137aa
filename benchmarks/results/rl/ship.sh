#!/usr/bin/env bash
# Ship the ablation's runs (benchmarks/results/rl/train.sh) as named agents: each run's best
# evaluation (best/: the highest mean return on its 5 seeded training-time evaluation episodes,
# which are not the study's episodes; at 2·10⁴ steps the DQN curves oscillate, and the final
# model is whichever point of the oscillation the run stopped at), with its recipe (whose
# "checkpoint" and "timesteps" say which) and the run's whole learning curve. Training seed 0
# is the bare name (dqn-pred), seed k is <name>-s<k>. Nothing already shipped is replaced.
# SUFFIX names another budget's agents (SUFFIX=-50k: the 5·10⁴-step runs ship as dqn-pred-50k,
# dqn-pred-50k-s1, …, the names agents.rl_config.RL_AGENTS gives that budget).
# Usage: [SUFFIX=-50k] bash benchmarks/results/rl/ship.sh [RUNS_DIR]
set -eu
runs=${1:-runs/rl}
suffix=${SUFFIX:-}
for run in "$runs"/dqn-*-s[0-9]*/; do
  run=${run%/}
  [ -f "$run/config.json" ] || { echo "skip $run: not finished"; continue; }
  name=$(basename "$run")
  base=${name%-s*} seed=${name##*-s}
  dst=agents/checkpoints/$base$suffix-s$seed
  [ "$seed" = 0 ] && dst=agents/checkpoints/$base$suffix
  if [ -e "$dst" ]; then echo "skip $run: $dst exists"; continue; fi
  mkdir -p "$dst"
  cp "$run"/best/{config.json,policy.safetensors} "$dst"/
  cp "$run"/{curve.csv,curve.png,training_curve.png} "$dst"/
  echo "shipped $run -> $dst"
done
