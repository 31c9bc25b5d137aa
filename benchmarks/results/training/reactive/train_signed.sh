#!/bin/bash
# The sign lever (#14): the paper's edges are |X̄_j − X̄_i|, so a car 12 m ahead of a target and
# one 12 m behind it get the same edge weights, and a probe of the trained SCALE-Net's H^L finds
# almost nothing of the leader's relative speed in it (benchmarks/egcn_probe.py). SCALE-Net with
# edge_features "signed" (the same entries with the sign of X̄_j − X̄_i) and a fresh EGCN,
# warm-started from the reactive fine-tune's V-LSTM with train_fresh.sh's schedule and seed, so
# it compares with runs/reactive/scalenet-fresh-difference (the paper's edges, same recipe).
# One lane, one thread; resumable.
. benchmarks/results/training/reactive/fresh_recipe.sh
echo "$(date -u +%FT%TZ) start signed" >> $OUT/queue.log
run scalenet-fresh-signed --model-config '{"edge_features": "signed"}'
echo done
