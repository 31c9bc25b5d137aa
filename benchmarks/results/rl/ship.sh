#!/usr/bin/env bash
# Ship the ablation's runs (benchmarks/results/rl/train.sh) as named agents: each run's best
# evaluation (best/: the highest mean return on its 5 seeded training-time evaluation episodes,
# which are not the study's episodes; at 2·10⁴ steps the DQN curves oscillate, and the final
# model is whichever point of the oscillation the run stopped at), with its recipe (whose
# "checkpoint" and "timesteps" say which) and the run's whole learning curve. Training seed 0
# is the bare name (dqn-pred), seed k is <name>-s<k>. Nothing already shipped is replaced.
# SUFFIX names another budget's agents (SUFFIX=-50k: the 5·10⁴-step runs ship as dqn-pred-50k,
# dqn-pred-50k-s1, …, the names agents.rl_config.RL_AGENTS gives that budget).
# CHECKPOINT=final ships each run's final model instead of its best evaluation (the 5·10⁴-step
# agents: chosen before their evaluation, so that no selection on 5 noisy episodes, which at
# 2·10⁴ steps favoured speed bought with risk, enters the comparison).
# CHECKPOINT=validated ships each run's validated/ snapshot (benchmarks/rl_validate.py: chosen on
# validation episodes of another sweep seed than the study's, by a rule fixed before the study).
# Usage: [SUFFIX=-50k] [CHECKPOINT=best|final|validated] bash benchmarks/results/rl/ship.sh [RUNS]
set -eu
runs=${1:-runs/rl}
suffix=${SUFFIX:-}
checkpoint=${CHECKPOINT:-best}
case $checkpoint in
  best) from=best ;;
  final) from=. ;;
  validated) from=validated ;;
  *) echo "CHECKPOINT must be best, final or validated; got '$checkpoint'" >&2; exit 2 ;;
esac
shopt -s nullglob
for run in "$runs"/dqn-*-s[0-9]*/ "$runs"/ppo-*-s[0-9]*/; do
  run=${run%/}
  case $run in *.claim) continue ;; esac  # train.sh's locks
  [ -f "$run/config.json" ] || { echo "skip $run: not finished"; continue; }
  [ -f "$run/$from/config.json" ] || { echo "skip $run: no $from/ (validate it first)"; continue; }
  name=$(basename "$run")
  base=${name%-s*} seed=${name##*-s}
  dst=agents/checkpoints/$base$suffix-s$seed
  [ "$seed" = 0 ] && dst=agents/checkpoints/$base$suffix
  if [ -e "$dst" ]; then echo "skip $run: $dst exists"; continue; fi
  mkdir -p "$dst"
  cp "$run/$from"/{config.json,policy.safetensors} "$dst"/
  cp "$run"/{curve.csv,curve.png,training_curve.png} "$dst"/
  echo "shipped $run -> $dst"
done
