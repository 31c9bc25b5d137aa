#!/bin/bash
# The equal-length control for levers.sh's "longer" run (#14): the shipped V-LSTM and CS-LSTM
# (scalenet_sim/checkpoints/, 32 epochs on data/mixed200) trained for the same 24 more epochs at
# 2.5e-4 and 8 at 5e-5, seed 2, side by side on one thread each, so the 64-epoch scalenet-r is
# compared with baselines of its own training length. Resumable: rerun to continue.
# Usage: bash levers_baselines.sh
. .venv/bin/activate
OUT=${OUT:-runs/interactive-r}
BASE="--data data/mixed200 --epoch-windows 6400 --balance none --truncate-history 0.5 --no-progress --seed 2 --epochs 24 --lr 2.5e-4 --epochs2 8 --lr2 5e-5"
run() {  # model
  local name=$1-s2-longer out=$OUT/$1-s2-longer
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  echo "$(date -u +%FT%TZ) start $name" >> $OUT/queue.log
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $BASE --model $1 \
      --init-from scalenet_sim/checkpoints/$1 $resume >> $OUT/$name.log 2>&1
  echo "$(date -u +%FT%TZ) end $name rc $?" >> $OUT/queue.log
}
mkdir -p $OUT
for m in vlstm cslstm; do run $m & done
wait
echo done
