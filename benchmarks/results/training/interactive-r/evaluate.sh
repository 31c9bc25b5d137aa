#!/bin/bash
# Scores the unit-weight relational SCALE-Net trained with the shipped recipe
# (../interactive/train_relational.sh, runs/interactive-r/scalenet-r-s<seed>) against the shipped
# CV, V-LSTM, CS-LSTM and SCALE-Net on the same 10 000 seeded windows of each set: the
# data/mixed200 test split and the held-out heterogeneous, aggressive and default-traffic sets.
# Two sets at a time, one thread each.  Usage: bash evaluate.sh [SEED ...]  (default 2 3; a run
# name after "scalenet-r-s" also works, e.g. 2-longer; OUT=DIR writes the reports elsewhere;
# EXTRA=A,B adds predictors)
. .venv/bin/activate
OUT=${OUT:-benchmarks/results/training/interactive-r}
RUNS=${RUNS:-runs/interactive-r}
P=cv,vlstm,cslstm,scalenet
for seed in ${@:-2 3}; do P=$P,$RUNS/scalenet-r-s$seed/best; done
P=$P${EXTRA:+,$EXTRA}  # EXTRA=A,B: more predictors (names or checkpoint paths)
one() {  # name, data, split
  OMP_NUM_THREADS=1 scalenet-sim evaluate-predictors --data $2 --split $3 --predictors $P \
    --max-windows 10000 --out $OUT/accuracy_$1.json > $OUT/accuracy_$1.log 2>&1
}
( one test data/mixed200 test; one heterogeneous data/heldout-heterogeneous all ) &
( one default data/heldout-default all; one aggressive data/heldout-aggressive all ) &
wait
