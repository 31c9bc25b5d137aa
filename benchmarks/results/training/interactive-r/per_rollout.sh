#!/bin/bash
# Intervals over rollouts for evaluate.sh's comparison: each rollout's RMSE at 4 s (500 seeded
# windows of it) for V-LSTM, CS-LSTM, the shipped SCALE-Net and the unit-weight relational
# SCALE-Net of seed 2, and each one's ratio to V-LSTM with a 95 % bootstrap interval over
# rollouts (../popweights/per_rollout.py). The held-out interacting sets in one process, the
# default-traffic set in another, one thread each.  Usage: bash per_rollout.sh [SEED]
. .venv/bin/activate
OUT=${OUT:-benchmarks/results/training/interactive-r}
RUNS=${RUNS:-runs/interactive-r}
P=vlstm,cslstm,scalenet,$RUNS/scalenet-r-s${1:-2}/best
PR=benchmarks/results/training/popweights/per_rollout.py
OMP_NUM_THREADS=1 python $PR --set heterogeneous=data/heldout-heterogeneous \
    --set aggressive=data/heldout-aggressive --predictors $P \
    --out $OUT/per_rollout_interacting.json > $OUT/per_rollout_interacting.log 2>&1 &
OMP_NUM_THREADS=1 python $PR --set default=data/heldout-default --predictors $P \
    --out $OUT/per_rollout_default.json > $OUT/per_rollout_default.log 2>&1 &
wait
