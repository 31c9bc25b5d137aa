#!/bin/bash
# Issue #14's traffic lever: do drivers with a reaction time and anticipation of several leaders
# (envs.traffic's "reactive" preset) give SCALE-Net's interaction features something V-LSTM's
# own history cannot see? The shipped (mixed-traffic) V-LSTM, CS-LSTM and SCALE-Net fine-tuned
# on data/reactive with one schedule (the popweights control's: 6 epochs at 3e-4, 2 at 1e-4,
# 6 400 windows an epoch, histories truncated as in training, seed 3). Two lanes, one thread
# each; resumable: rerun it, each run continues from its state.pt. START holds the models
# started from (default: the shipped scalenet_sim/checkpoints). The longer schedule, 16 more
# epochs from the first fine-tune's best models:
#   START=runs/reactive/ft OUT=runs/reactive-long SEED=4 \
#     SCHEDULE="--epochs 12 --lr 3e-4 --epochs2 4 --lr2 1e-4" bash $0
# (runs/reactive/ft/<model> -> runs/reactive/<model>/best); its second seed the same with
# OUT=runs/reactive-long-s6 SEED=6. The training-length lever, 24 epochs more from the longer
# schedule's best models (48 in all; runs/reactive-long/ft/<model> -> ../<model>/best):
#   START=runs/reactive-long/ft OUT=runs/reactive-48 SEED=7 \
#     SCHEDULE="--epochs 12 --lr 3e-4 --epochs2 12 --lr2 1e-4" bash $0
. .venv/bin/activate
START=${START:-scalenet_sim/checkpoints}
OUT=${OUT:-runs/reactive}
DATA=${DATA:-data/reactive}
SCHEDULE=${SCHEDULE:-"--epochs 6 --lr 3e-4 --epochs2 2 --lr2 1e-4"}
SEED=${SEED:-3}
COMMON="--data $DATA $SCHEDULE --epoch-windows 6400 --balance none --truncate-history 0.5 --seed $SEED --no-progress"
run() {  # model
  local m=$1 out=$OUT/$1
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out --model $m --init-from $START/$m $COMMON $resume >> $OUT/$m.log 2>&1
  local rc=$?  # before the date substitution below, which would reset $? to 0
  echo "$(date -u +%FT%TZ) end $m rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
echo "$(date -u +%FT%TZ) start" >> $OUT/queue.log
run scalenet &
( run vlstm; run cslstm ) &
wait
echo done
