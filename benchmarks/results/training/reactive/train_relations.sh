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
. benchmarks/results/training/reactive/fresh_recipe.sh
for variant in "$@"; do
  echo "$(date -u +%FT%TZ) start $variant seed $SEED" >> $OUT/queue.log
  case $variant in
    relations) run scalenet-fresh-relations$TAG --model-config '{"neighbourhood": "lanes", "relations": "lane_slots"}' ;;
    relationsv) run scalenet-fresh-relations-velocity$TAG --model-config '{"neighbourhood": "lanes", "relations": "lane_slots", "node_velocity_change": true}' ;;
    relative) run scalenet-fresh-relative$TAG --model-config '{"neighbourhood": "lanes", "relations": "lane_slots", "relative_messages": true}' ;;
    unit) run scalenet-fresh-relative-unit$TAG --model-config '{"neighbourhood": "lanes", "relations": "lane_slots", "relative_messages": true, "relation_attention": false}' ;;
    *) echo "unknown variant $variant (relations, relationsv, relative, unit)" >&2; exit 2 ;;
  esac
done
echo done
