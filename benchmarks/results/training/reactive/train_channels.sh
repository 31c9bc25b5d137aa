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
. .venv/bin/activate
START=${START:-runs/reactive/ft}
OUT=${OUT:-runs/reactive}
DATA=${DATA:-data/reactive}
COMMON="--data $DATA --epochs 12 --lr 5e-4 --epochs2 4 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --seed 5 --no-progress --model scalenet --init-from $START/vlstm"
run() {  # name, args
  local name=$1 out=$OUT/$1; shift
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $COMMON "$@" $resume >> $OUT/$name.log 2>&1
  local rc=$?  # before the date substitution below, which would reset $? to 0
  echo "$(date -u +%FT%TZ) end $name rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
for variant in "$@"; do
  echo "$(date -u +%FT%TZ) start $variant" >> $OUT/queue.log
  case $variant in
    separate) run scalenet-fresh-separate --model-config '{"channel_aggregation": "separate"}' ;;
    signedseparate) run scalenet-fresh-signed-separate --model-config '{"channel_aggregation": "separate", "edge_features": "signed"}' ;;
    *) echo "unknown variant $variant (separate, signedseparate)" >&2; exit 2 ;;
  esac
done
echo done
