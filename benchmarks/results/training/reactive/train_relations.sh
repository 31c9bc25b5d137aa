#!/bin/bash
# The relation lever (#14): the lane-slot diagnostic (train_slots.sh, no EGCN) reaches the probe's
# headroom with train_fresh.sh's recipe while every EGCN variant stays at 0.99x V-LSTM: eq. 8
# sends every neighbour through one W_gcn, so a target cannot tell its leader from its
# follower. ScaleNetConfig(neighbourhood="lanes", relations="lane_slots") (not in the paper) keeps
# eqs. 6-8 but gives each lane slot (and the self) its own W_gcn block, R-GCN style. Fresh EGCN on
# the reactive fine-tune's V-LSTM, train_fresh.sh's schedule and seed:
#   relations   the lane-slot relations;
#   relationsv  the same with node_velocity_change (a leader's braking over the last second);
#   relative    the lane-slot relations with relative messages ((H_j - H_i) W_r: gaps and closing
#               speeds, as the lane-slot diagnostic reads its neighbours);
#   unit        relative messages with eqs. 6-7 dropped (relation_attention false: every slot
#               message weighs 1), the ablation between the EGCN and the slot diagnostic.
# Usage: bash train_relations.sh VARIANT [VARIANT ...]  (one lane, one thread each; resumable);
# SEED=6 bash train_relations.sh unit  trains a second seed into <run>-s6.
. .venv/bin/activate
START=${START:-runs/reactive/ft}
OUT=${OUT:-runs/reactive}
DATA=${DATA:-data/reactive}
SEED=${SEED:-5}
COMMON="--data $DATA --epochs 12 --lr 5e-4 --epochs2 4 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --seed $SEED --no-progress --model scalenet --init-from $START/vlstm"
if [ "$SEED" = 5 ]; then TAG=; else TAG=-s$SEED; fi
run() {  # name, args
  local name=$1$TAG out=$OUT/$1$TAG; shift
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $COMMON "$@" $resume >> $OUT/$name.log 2>&1
  local rc=$?  # before the date substitution below, which would reset $? to 0
  echo "$(date -u +%FT%TZ) end $name rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
for variant in "$@"; do
  echo "$(date -u +%FT%TZ) start $variant seed $SEED" >> $OUT/queue.log
  case $variant in
    relations) run scalenet-fresh-relations --model-config '{"neighbourhood": "lanes", "relations": "lane_slots"}' ;;
    relationsv) run scalenet-fresh-relations-velocity --model-config '{"neighbourhood": "lanes", "relations": "lane_slots", "node_velocity_change": true}' ;;
    relative) run scalenet-fresh-relative --model-config '{"neighbourhood": "lanes", "relations": "lane_slots", "relative_messages": true}' ;;
    unit) run scalenet-fresh-relative-unit --model-config '{"neighbourhood": "lanes", "relations": "lane_slots", "relative_messages": true, "relation_attention": false}' ;;
    *) echo "unknown variant $variant (relations, relationsv, relative, unit)" >&2; exit 2 ;;
  esac
done
echo done
