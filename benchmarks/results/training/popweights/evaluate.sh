#!/bin/bash
# Scores the population-weighted fine-tunes (train.sh) against their control, the models they
# started from (runs/shipped-v2 = scalenet_sim/checkpoints/ at 85c5294) and the models shipped
# before the mixed-traffic retraining (runs/shipped-v1 = commit 0d36936's checkpoints), on the
# same 10 000 seeded windows of each set: the data/mixed200 test split and the held-out
# heterogeneous, aggressive and default-traffic sets. Two sets at a time, one thread each.
. .venv/bin/activate
OUT=${OUT:-benchmarks/results/training/popweights}
P=cv
for m in vlstm scalenet; do
  P=$P,runs/shipped-v1/$m,runs/shipped-v2/$m,runs/popw/control/$m/best,runs/popw/weighted/$m/best
done
one() {  # name, data, split
  OMP_NUM_THREADS=1 scalenet-sim evaluate-predictors --data $2 --split $3 --predictors $P \
    --max-windows 10000 --out $OUT/accuracy_$1.json > $OUT/accuracy_$1.log 2>&1
}
( one test data/mixed200 test; one heterogeneous data/heldout-heterogeneous all ) &
( one default data/heldout-default all; one aggressive data/heldout-aggressive all ) &
wait
