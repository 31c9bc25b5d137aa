#!/bin/bash
# The relational departure (#14) on the mixed-population data: the reactive experiments
# (training/reactive/train_relations.sh) found SCALE-Net's eqs. 6-7 weighting the messages to be
# where the neighbours' information is lost, and the lane-slot relations with relative messages
# and unit weights (not in the paper) at 0.962x V-LSTM in dense held-out reactive scenes where
# the paper's EGCN stays at 0.99x. This trains that variant with the shipped models' own recipe
# (train.sh: data/mixed200, 24 epochs at 5e-4 and 8 at 1e-4, 6 400 windows an epoch, truncated
# histories) from the same start as the shipped V-LSTM (the previous V-LSTM's LSTMs and MLP;
# the EGCN fresh: its shape differs from the previous SCALE-Net's, which the shipped SCALE-Net
# warm-started from), so it is compared with the shipped V-LSTM and CS-LSTM on equal training.
# Usage: bash train_relational.sh [SEED ...]  (default 2, the shipped models' seed; one thread
# a run, all seeds side by side; resumable: rerun to continue from runs/interactive-r/<run>/state.pt)
. .venv/bin/activate
CK=${PREV:-runs/shipped-v1}  # the checkpoints shipped before (commit 0d36936)
OUT=${OUT:-runs/interactive-r}
COMMON="--data data/mixed200 --epochs 24 --lr 5e-4 --epochs2 8 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --no-progress --model scalenet --init-from $CK/vlstm"
RELATIONAL='{"neighbourhood": "lanes", "relations": "lane_slots", "relative_messages": true, "relation_attention": false}'
run() {  # seed
  local name=scalenet-r-s$1 out=$OUT/scalenet-r-s$1
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  echo "$(date -u +%FT%TZ) start $name" >> $OUT/queue.log
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $COMMON --seed $1 --model-config "$RELATIONAL" \
      $resume >> $OUT/$name.log 2>&1
  local rc=$?
  echo "$(date -u +%FT%TZ) end $name rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
for seed in ${@:-2}; do run $seed & done
wait
echo done
