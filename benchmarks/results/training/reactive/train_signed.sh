#!/bin/bash
# The sign lever (#14): the paper's edges are |X̄_j − X̄_i|, so a car 12 m ahead of a target and
# one 12 m behind it get the same edge weights, and a probe of the trained SCALE-Net's H^L finds
# almost nothing of the leader's relative speed in it (benchmarks/egcn_probe.py). SCALE-Net with
# edge_features "signed" (the same entries with the sign of X̄_j − X̄_i) and a fresh EGCN,
# warm-started from the reactive fine-tune's V-LSTM with train_fresh.sh's schedule and seed, so
# it compares with runs/reactive/scalenet-fresh-difference (the paper's edges, same recipe).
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
echo "$(date -u +%FT%TZ) start signed" >> $OUT/queue.log
run scalenet-fresh-signed --model-config '{"edge_features": "signed"}'
echo done
