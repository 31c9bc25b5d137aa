#!/bin/bash
# The recipe check (#14): every EGCN variant trained with train_fresh.sh's recipe lands at
# 0.99x V-LSTM while the headroom probe finds 0.93-0.95x in the six lane neighbours' states.
# ScaleNetConfig(interaction="lane_slots") (a diagnostic, not SCALE-Net: no graph convolution)
# hands the encoder those neighbours in fixed slots at every history step, warm-started from the
# same V-LSTM with the same schedule and seed. If it gets the headroom, eqs. 6-8 are what loses
# it; if not, the recipe is. One lane, one thread; resumable.
. .venv/bin/activate
START=${START:-runs/reactive/ft}
OUT=${OUT:-runs/reactive}
DATA=${DATA:-data/reactive}
COMMON="--data $DATA --epochs 12 --lr 5e-4 --epochs2 4 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --seed 5 --no-progress --model scalenet --init-from $START/vlstm"
run() {  # name, args
  local name=$1 out=$OUT/$1; shift
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $COMMON "$@" $resume >> $OUT/$name.log 2>&1
  local rc=$?  # before the date substitution below, which would reset $? to 0
  echo "$(date -u +%FT%TZ) end $name rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
echo "$(date -u +%FT%TZ) start slots" >> $OUT/queue.log
run slots-fresh --model-config '{"interaction": "lane_slots"}'
echo done
