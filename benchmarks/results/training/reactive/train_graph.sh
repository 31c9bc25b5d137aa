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
    onelayer) run scalenet-fresh-onelayer --model-config '{"gcn_features": [32], "attention_filters": [4]}' ;;
    lanes) run scalenet-fresh-lanes --model-config '{"neighbourhood": "lanes"}' ;;
    lanes1) run scalenet-fresh-lanes1 --model-config '{"neighbourhood": "lanes", "gcn_features": [32], "attention_filters": [4]}' ;;
    *) echo "unknown variant $variant (onelayer, lanes, lanes1)" >&2; exit 2 ;;
  esac
done
echo done
