# Sourced by the fresh-EGCN scripts (train_fresh.sh, train_signed.sh, train_velocity.sh,
# train_graph.sh, train_channels.sh, train_slots.sh, train_relations.sh): the one recipe they
# share — SCALE-Net warm-started from the reactive fine-tune's V-LSTM (its encoder, decoder and
# MLP; the EGCN fresh), Adam 5e-4 for 12 epochs and 1e-4 for 4, 6 400 windows an epoch, seed
# $SEED (5 unless set) — and run NAME [ARGS...], one thread, resumable, its end in queue.log.
. .venv/bin/activate
START=${START:-runs/reactive/ft}
OUT=${OUT:-runs/reactive}
DATA=${DATA:-data/reactive}
SEED=${SEED:-5}
COMMON="--data $DATA --epochs 12 --lr 5e-4 --epochs2 4 --lr2 1e-4 --epoch-windows 6400 --balance none --truncate-history 0.5 --seed $SEED --no-progress --model scalenet --init-from $START/vlstm"
if [ "$SEED" = 5 ]; then TAG=; else TAG=-s$SEED; fi  # run directories of other seeds: <name>-s<seed>
run() {  # name, args
  local name=$1 out=$OUT/$1; shift
  if [ -f $out/state.pt ]; then resume=--resume; else resume=; fi
  OMP_NUM_THREADS=1 scalenet-sim train --out $out $COMMON "$@" $resume >> $OUT/$name.log 2>&1
  local rc=$?  # before the date substitution below, which would reset $? to 0
  echo "$(date -u +%FT%TZ) end $name rc $rc" >> $OUT/queue.log
}
mkdir -p $OUT
