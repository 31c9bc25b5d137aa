#!/bin/bash
# The edge-feature lever without the shipped EGCN's habits: SCALE-Net warm-started from the
# reactive fine-tune's V-LSTM (runs/reactive/ft/vlstm: its encoder, decoder and MLP; the
# encoder's EGCN columns start at zero, so training starts from that V-LSTM's predictions) with
# a freshly initialised EGCN, once with the paper's edges and once with the "proximity" edges,
# the same schedule and seed. Two lanes, one thread each; resumable.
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
echo "$(date -u +%FT%TZ) start fresh" >> $OUT/queue.log
run scalenet-fresh-difference &
run scalenet-fresh-proximity --model-config '{"edge_features": "proximity"}' &
wait
echo done
