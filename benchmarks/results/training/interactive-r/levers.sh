#!/bin/bash
# Two levers on scalenet-r (#14), side by side, one thread each, seed 2, data/mixed200:
#  longer — training length: the shipped scalenet-r (runs/interactive-r/scalenet-r-s2/best)
#           trained for another 24 epochs at 2.5e-4 and 8 at 5e-5 (64 epochs in all, twice the
#           windows the shipped models saw);
#  wide   — f_gcn: the relational layer 64 features wide instead of 32 (gcn_features 64,64,64),
#           otherwise train_relational.sh's recipe (from the previous V-LSTM, 32 epochs).
# Resumable: rerun to continue from runs/interactive-r/<run>/state.pt.  Usage: bash levers.sh
. .venv/bin/activate
OUT=${OUT:-runs/interactive-r}
CK=${PREV:-runs/shipped-v1}
BASE="--data data/mixed200 --epoch-windows 6400 --balance none --truncate-history 0.5 --no-progress --model scalenet --seed 2"
RELATIONAL='"neighbourhood": "lanes", "relations": "lane_slots", "relative_messages": true, "relation_attention": false'
run() {  # name, options...
  local name=$1 out=$OUT/$1; shift
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  echo "$(date -u +%FT%TZ) start $name" >> $OUT/queue.log
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $BASE "$@" $resume >> $OUT/$name.log 2>&1
  echo "$(date -u +%FT%TZ) end $name rc $?" >> $OUT/queue.log
}
mkdir -p $OUT
run scalenet-r-s2-longer --epochs 24 --lr 2.5e-4 --epochs2 8 --lr2 5e-5 \
    --model-config "{$RELATIONAL}" --init-from $OUT/scalenet-r-s2/best &
run scalenet-r-s2-wide --epochs 24 --lr 5e-4 --epochs2 8 --lr2 1e-4 \
    --model-config "{$RELATIONAL, \"gcn_features\": [64, 64, 64]}" --init-from $CK/vlstm &
wait
echo done
