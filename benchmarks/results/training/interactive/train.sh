#!/bin/bash
# Retraining of the three learned predictors on the mixed-population dataset (issue #14 item 5).
# Resumable: rerun this script; each run continues from runs/interactive/<model>/state.pt.
. .venv/bin/activate
COMMON="--data data/mixed200 --epochs 24 --lr 5e-4 --epochs2 8 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --seed 2 --no-progress"
CK=${PREV:-runs/shipped-v1}  # the checkpoints shipped before (commit 0d36936)
run() {  # model, extra args
  local m=$1; shift
  local out=runs/interactive/$m
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out --model $m $COMMON "$@" $resume > runs/interactive/$m.log 2>&1
}
mkdir -p runs/interactive
run scalenet --init-from $CK/scalenet --init-from $CK/vlstm &
run vlstm --init-from $CK/vlstm &
run cslstm --init-from $CK/cslstm &
wait
echo done
