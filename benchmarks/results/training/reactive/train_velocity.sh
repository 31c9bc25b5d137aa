#!/bin/bash
# The neighbour-history lever (#14): benchmarks/egcn_probe.py --steps=-1,-3 finds that beyond a
# target's own motion CS-LSTM's social context holds its leader's closing-speed change over the
# last second (R2 +0.11) and no SCALE-Net layer holds any of it. SCALE-Net with
# node_velocity_change (each vehicle's velocity change over the last second added to the first
# EGCN layer's input) and a fresh EGCN, warm-started from the reactive fine-tune's V-LSTM with
# train_fresh.sh's schedule and seed, so it compares with runs/reactive/scalenet-fresh-difference.
# One lane, one thread; resumable.
. benchmarks/results/training/reactive/fresh_recipe.sh
echo "$(date -u +%FT%TZ) start velocity" >> $OUT/queue.log
run scalenet-fresh-velocity --model-config '{"node_velocity_change": true}'
echo done
