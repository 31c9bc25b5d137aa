#!/usr/bin/env bash
# The ablation's DQN runs (issue 16), as they were run: two lanes, each one training process on
# one thread, taking the next run of the queue below; a run that stopped resumes from its own
# checkpoint, a finished one is skipped. Usage: bash benchmarks/results/rl/train.sh [RUNS_DIR]
# (default runs/rl). TIMESTEPS overrides the budget of every run (default 20000); QUEUE, a
# comma-separated list of "<agent> <seed>" items, replaces the queue below (its order too);
# EXTRA adds train-agent arguments to every run (EXTRA="--gamma 0.95": the discount pilot;
# EXTRA="--collision-penalty 12": the collision-cost runs, shipped with SUFFIX=-50k-c12).
# The ppo-* names train PPO with its recipe's two envs (dummy: stepped in one process, one
# thread; the predictor batched across them); LANES sets how many runs train at once (default 2).
set -u
runs=${1:-runs/rl}
steps=${TIMESTEPS:-20000}
mkdir -p "$runs"
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
queue=(
  "dqn-pred 0" "dqn-graph 0" "dqn-kinematics 0"
  "dqn-pred 1" "dqn-graph 1" "dqn-kinematics 1"
  "dqn-pred 2" "dqn-graph 2" "dqn-kinematics 2"
  "dqn-pred-cv 0" "dqn-pred-cv 1" "dqn-pred-cv 2"
  "dqn-pred-oracle 0"
)
if [ -n "${QUEUE:-}" ]; then
  IFS=, read -r -a queue <<<"$QUEUE"
fi
declare -A args=(
  [dqn-kinematics]="--algo dqn --n-envs 1 --obs kinematics"
  [dqn-graph]="--algo dqn --n-envs 1 --obs graph"
  [dqn-pred]="--algo dqn --n-envs 1 --obs graph+predictions --predictor scalenet"
  [dqn-pred-cv]="--algo dqn --n-envs 1 --obs graph+predictions --predictor cv"
  [dqn-pred-oracle]="--algo dqn --n-envs 1 --obs graph+predictions --predictor oracle"
  [ppo-kinematics]="--algo ppo --n-envs 2 --obs kinematics"
  [ppo-graph]="--algo ppo --n-envs 2 --obs graph"
  [ppo-pred]="--algo ppo --n-envs 2 --obs graph+predictions --predictor scalenet"
)
lane() {
  for i in "${!queue[@]}"; do
    read -r name seed <<<"${queue[$i]}"
    out="$runs/$name-s$seed"
    # claim the run: the first lane to create its lock takes it
    mkdir "$out.claim" 2>/dev/null || continue
    [ -f "$out/config.json" ] && continue
    resume=""
    [ -f "$out/checkpoint.zip" ] && resume="--resume"
    echo "$(date -u +%FT%TZ) lane $1 start $name seed $seed $resume" >>"$runs/queue.log"
    # shellcheck disable=SC2086
    scalenet-sim train-agent --out "$out" ${args[$name]} --seed "$seed" \
      --timesteps "$steps" --vec-env dummy --no-progress $resume ${EXTRA:-} \
      >>"$runs/$name-s$seed.log" 2>&1
    rc=$? # before the date substitution below, which would reset $? to 0
    echo "$(date -u +%FT%TZ) lane $1 end $name seed $seed rc $rc" >>"$runs/queue.log"
  done
}
rm -rf "$runs"/*.claim
lanes=${LANES:-2} names=ABCDEFGH
for ((l = 0; l < lanes; l++)); do
  lane "${names:l:1}" &
  sleep 5
done
wait
rm -rf "$runs"/*.claim
