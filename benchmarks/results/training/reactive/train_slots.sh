#!/bin/bash
# The recipe check (#14): every EGCN variant trained with train_fresh.sh's recipe lands at
# 0.99x V-LSTM while the headroom probe finds 0.93-0.95x in the six lane neighbours' states.
# ScaleNetConfig(interaction="lane_slots") (a diagnostic, not SCALE-Net: no graph convolution)
# hands the encoder those neighbours in fixed slots at every history step, warm-started from the
# same V-LSTM with the same schedule and seed. If it gets the headroom, eqs. 6-8 are what loses
# it; if not, the recipe is. One lane, one thread; resumable.
#   bash train_slots.sh                    the diagnostic at train_fresh.sh's seed 5
#   SEED=6 bash train_slots.sh slots paper  a second seed: the diagnostic and the paper's EGCN
#                                           (train_fresh.sh's difference run) side by side
. .venv/bin/activate
START=${START:-runs/reactive/ft}
OUT=${OUT:-runs/reactive}
DATA=${DATA:-data/reactive}
SEED=${SEED:-5}
COMMON="--data $DATA --epochs 12 --lr 5e-4 --epochs2 4 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --seed $SEED --no-progress --model scalenet --init-from $START/vlstm"
if [ "$SEED" = 5 ]; then TAG=; else TAG=-s$SEED; fi
run() {  # name, args
  local name=$1 out=$OUT/$1; shift
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $COMMON "$@" $resume >> $OUT/$name.log 2>&1
  local rc=$?  # before the date substitution below, which would reset $? to 0
  echo "$(date -u +%FT%TZ) end $name rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
[ $# -gt 0 ] || set -- slots
for variant in "$@"; do
  echo "$(date -u +%FT%TZ) start $variant seed $SEED" >> $OUT/queue.log
  case $variant in
    slots) run slots-fresh$TAG --model-config '{"interaction": "lane_slots"}' & ;;
    paper) run scalenet-fresh-difference$TAG & ;;
    *) echo "unknown variant $variant (slots, paper)" >&2; exit 2 ;;
  esac
done
wait
echo done
