#!/bin/bash
# The pooling levers (#14): benchmarks/egcn_probe.py finds the paper's third EGCN layer leaves a
# scene's targets 6-10 % of their variance (H1 56-70 %) and no layer singles out a target's
# leader. Two departures from the paper, each with a fresh EGCN warm-started from the reactive
# fine-tune's V-LSTM with train_fresh.sh's schedule and seed (so each compares with
# runs/reactive/scalenet-fresh-difference):
#   onelayer  one EGCN layer (gcn_features [32]) instead of three;
#   lanes     the graph restricted to each vehicle's lane neighbours (ScaleNetConfig.neighbourhood
#             "lanes": the nearest vehicle ahead and behind in its own and each adjacent lane);
#   lanes1    both.
# Usage: bash train_graph.sh VARIANT [VARIANT ...]  (one lane, one thread each; resumable)
. benchmarks/results/training/reactive/fresh_recipe.sh
for variant in "$@"; do
  echo "$(date -u +%FT%TZ) start $variant" >> $OUT/queue.log
  case $variant in
    onelayer) run scalenet-fresh-onelayer --model-config '{"gcn_features": [32], "attention_filters": [4]}' ;;
    lanes) run scalenet-fresh-lanes --model-config '{"neighbourhood": "lanes"}' ;;
    lanes1) run scalenet-fresh-lanes1 --model-config '{"neighbourhood": "lanes", "gcn_features": [32], "attention_filters": [4]}' ;;
    *) echo "unknown variant $variant (onelayer, lanes, lanes1)" >&2; exit 2 ;;
  esac
done
echo done
