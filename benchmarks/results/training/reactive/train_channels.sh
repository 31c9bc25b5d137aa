#!/bin/bash
# The channel-sum lever (#14): eq. 8 sums the four edge channels into one weight per pair before
# its one W_gcn, so a signed edge's +dx and -dvx cancel (egcn_probe: signed edges held least).
# ScaleNetConfig.channel_aggregation "separate" (not in the paper) gives each channel its own
# W_gcn^k. Fresh EGCN on the reactive fine-tune's V-LSTM with train_fresh.sh's schedule and
# seed (compare with runs/reactive/scalenet-fresh-difference):
#   separate        the paper's edges, one W_gcn per channel;
#   signedseparate  signed edges, one W_gcn per channel (a car ahead and one behind reach a
#                   target with opposite x-channel weights).
# Usage: bash train_channels.sh VARIANT [VARIANT ...]  (one lane, one thread each; resumable)
. benchmarks/results/training/reactive/fresh_recipe.sh
for variant in "$@"; do
  echo "$(date -u +%FT%TZ) start $variant" >> $OUT/queue.log
  case $variant in
    separate) run scalenet-fresh-separate --model-config '{"channel_aggregation": "separate"}' ;;
    signedseparate) run scalenet-fresh-signed-separate --model-config '{"channel_aggregation": "separate", "edge_features": "signed"}' ;;
    *) echo "unknown variant $variant (separate, signedseparate)" >&2; exit 2 ;;
  esac
done
echo done
