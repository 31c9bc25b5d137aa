#!/bin/bash
# The neighbour-history lever (#14): benchmarks/egcn_probe.py --steps=-1,-3 finds that beyond a
# target's own motion CS-LSTM's social context holds its leader's closing-speed change over the
# last second (R2 +0.11) and no SCALE-Net layer holds any of it. SCALE-Net with
# node_velocity_change (each vehicle's velocity change over the last second added to the first
# EGCN layer's input) and a fresh EGCN, warm-started from the reactive fine-tune's V-LSTM with
# train_fresh.sh's schedule and seed, so it compares with runs/reactive/scalenet-fresh-difference.
# One lane, one thread; resumable.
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
echo "$(date -u +%FT%TZ) start velocity" >> $OUT/queue.log
run scalenet-fresh-velocity --model-config '{"node_velocity_change": true}'
echo done
