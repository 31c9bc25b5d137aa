#!/bin/bash
# Issue #14's lever for the default-traffic loss: fine-tune the shipped (mixed-traffic) SCALE-Net
# and V-LSTM on data/mixed200 with a per-population loss weight, against a control fine-tune with
# the same schedule and no weights. Weights ∝ 1 / the shipped SCALE-Net's mean squared error over
# all horizons in each population (0.574², 1.217², 1.822² m²: default traffic from
# accuracy_interactive_default.json, the held-out heterogeneous and aggressive sets from
# accuracy_interactive.json), heterogeneous traffic at 1. Two lanes, one thread each; resumable:
# rerun it, each run continues from its state.pt. START holds the checkpoints shipped before
# (default runs/shipped-v2, a copy of scalenet_sim/checkpoints/ at commit 85c5294).
. .venv/bin/activate
START=${START:-runs/shipped-v2}
OUT=${OUT:-runs/popw}
WEIGHTS='{"default": 4.5, "aggressive": 0.45}'
COMMON="--data data/mixed200 --epochs 6 --lr 3e-4 --epochs2 2 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --seed 3 --no-progress"
run() {  # name, model, extra args
  local name=$1 m=$2; shift 2
  local out=$OUT/$name/$m
  mkdir -p $OUT/$name
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out --model $m --init-from $START/$m $COMMON "$@" $resume >> $OUT/$name-$m.log 2>&1
  local rc=$?  # before the date substitution below, which would reset $? to 0
  echo "$(date -u +%FT%TZ) end $name $m rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
echo "$(date -u +%FT%TZ) start" >> $OUT/queue.log
( run weighted scalenet --population-weights "$WEIGHTS"; run weighted vlstm --population-weights "$WEIGHTS" ) &
( run control scalenet; run control vlstm ) &
wait
echo done
