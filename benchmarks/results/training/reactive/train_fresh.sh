#!/bin/bash
# The edge-feature lever without the shipped EGCN's habits: SCALE-Net warm-started from the
# reactive fine-tune's V-LSTM (runs/reactive/ft/vlstm: its encoder, decoder and MLP; the
# encoder's EGCN columns start at zero, so training starts from that V-LSTM's predictions) with
# a freshly initialised EGCN, once with the paper's edges and once with the "proximity" edges,
# the same schedule and seed. Two lanes, one thread each; resumable.
. benchmarks/results/training/reactive/fresh_recipe.sh
echo "$(date -u +%FT%TZ) start fresh" >> $OUT/queue.log
run scalenet-fresh-difference &
run scalenet-fresh-proximity --model-config '{"edge_features": "proximity"}' &
wait
echo done
