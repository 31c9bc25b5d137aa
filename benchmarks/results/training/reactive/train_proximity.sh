#!/bin/bash
# The edge-feature lever on reactive traffic (README, "Reactive drivers"): SCALE-Net with the
# "proximity" edges (ScaleNetConfig.edge_features) fine-tuned from the shipped SCALE-Net with
# train.sh's first schedule and seed, beside a second seed of train.sh's own SCALE-Net run (the
# paper's edges) for the fine-tune's seed-to-seed spread. Two lanes, one thread each; resumable.
. .venv/bin/activate
START=${START:-scalenet_sim/checkpoints}
OUT=${OUT:-runs/reactive}
DATA=${DATA:-data/reactive}
COMMON="--data $DATA --epochs 6 --lr 3e-4 --epochs2 2 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --no-progress --model scalenet --init-from $START/scalenet"
run() {  # name, args
  local name=$1 out=$OUT/$1; shift
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $COMMON "$@" $resume >> $OUT/$name.log 2>&1
  local rc=$?  # before the date substitution below, which would reset $? to 0
  echo "$(date -u +%FT%TZ) end $name rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
echo "$(date -u +%FT%TZ) start proximity" >> $OUT/queue.log
run scalenet-proximity --seed 3 --model-config '{"edge_features": "proximity"}' &
run scalenet-seed4 --seed 4 &
wait
echo done
