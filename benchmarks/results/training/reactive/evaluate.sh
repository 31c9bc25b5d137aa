#!/bin/bash
# Scores the reactive fine-tunes (train.sh and its longer schedules; train_proximity.sh,
# train_fresh.sh, train_signed.sh, train_velocity.sh, train_graph.sh, train_channels.sh,
# train_slots.sh and train_relations.sh where they exist) and the shipped models they started
# from on the same 10 000 seeded windows of data/reactive's test split and of
# data/heldout-reactive (16 rollouts of seeds no model saw).
# Two sets at a time, one thread each. A later run can be scored alone on the same windows:
#   ONLY=runs/reactive/scalenet-fresh-velocity/best SUFFIX=_velocity bash $0
# writes accuracy_<set>_velocity.json (with CV), which table.py merges in.
. .venv/bin/activate
OUT=${OUT:-benchmarks/results/training/reactive}
RUNS=${RUNS:-runs/reactive}
P=cv
for m in vlstm cslstm scalenet; do P=$P,scalenet_sim/checkpoints/$m,$RUNS/$m/best; done
for run in ${RUNS}-long/vlstm ${RUNS}-long/cslstm ${RUNS}-long/scalenet \
    ${RUNS}-long-s6/vlstm ${RUNS}-long-s6/cslstm ${RUNS}-long-s6/scalenet $RUNS/scalenet-seed4 $RUNS/scalenet-proximity \
    $RUNS/scalenet-fresh-difference $RUNS/scalenet-fresh-proximity \
    ${RUNS}-48/vlstm ${RUNS}-48/cslstm ${RUNS}-48/scalenet $RUNS/scalenet-fresh-signed \
    $RUNS/scalenet-fresh-velocity $RUNS/scalenet-fresh-onelayer $RUNS/scalenet-fresh-lanes \
    $RUNS/scalenet-fresh-separate $RUNS/scalenet-fresh-signed-separate $RUNS/slots-fresh \
    $RUNS/scalenet-fresh-relations $RUNS/scalenet-fresh-relations-velocity \
    $RUNS/scalenet-fresh-relative $RUNS/scalenet-fresh-relative-unit \
    $RUNS/scalenet-fresh-difference-s6 $RUNS/slots-fresh-s6; do
  if [ -f $run/best/config.json ]; then P=$P,$run/best; fi
done
if [ -n "$ONLY" ]; then P=cv,$ONLY; fi
one() {  # name, data, split
  OMP_NUM_THREADS=1 scalenet-sim evaluate-predictors --data $2 --split $3 --predictors $P \
    --max-windows 10000 --out $OUT/accuracy_$1$SUFFIX.json > $OUT/accuracy_$1$SUFFIX.log 2>&1
}
( one test data/reactive test ) &
( one heldout data/heldout-reactive all ) &
wait
