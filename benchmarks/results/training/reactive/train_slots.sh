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
. benchmarks/results/training/reactive/fresh_recipe.sh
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
