#!/usr/bin/env bash
# The tuning study of docs/tuning.md: every run is one population of eight
# seeds (train.seed = 1..8, swept, so every configuration sees the same eight
# seeds) with 1024 envs per agent on the CPU backend. Usage:
#   bash docs/tuning-study.sh stage1|stage2|generators OUT_DIR [GRIDNAV]
set -euo pipefail
stage=$1
out=$2
gridnav=${3:-target/release/gridnav}
seeds="train.seed=1,2,3,4,5,6,7,8"
mkdir -p "$out"

# run NAME UPDATES COMBOS [gridnav train flags...]: one population of COMBOS x 8 agents.
run() {
    local name=$1 updates=$2 combos=$3
    shift 3
    if [ -f "$out/$name/summary.json" ]; then
        return
    fi
    echo "$(date -u +%H:%M:%S) $name" >>"$out/progress.log"
    "$gridnav" --backend cpu --quiet train --updates "$updates" \
        --set train.num_envs=$((combos * 8 * 1024)) \
        --set run.tensorboard=false --set run.checkpoint_every=0 \
        --sweep "$seeds" --out "$out/$name" "$@" >"$out/$name.log" 2>&1
}

case $stage in
stage1)
    # Screen one factor at a time around the defaults: 16 updates (2.1 M env
    # steps per agent) at N = 1024, T = 128, eight seeds per point.
    u=16
    run ppo-lr "$u" 6 --sweep train.lr=0.003,0.01,0.03 --sweep train.anneal_lr=true,false
    run ppo-ent "$u" 2 --sweep train.ent_coef=0,0.03
    run ppo-lambda "$u" 2 --sweep train.gae_lambda=0.9,0.98
    run ppo-gradnorm "$u" 2 --sweep train.max_grad_norm=0,2.0
    run ppo-epochs2 "$u" 1 --set train.epochs=2
    run ppo-epochs8 "$u" 1 --set train.epochs=8
    run ppo-mb8 "$u" 1 --set train.minibatches=8
    # The same env steps in twice the updates of half the length.
    run ppo-T64 $((u * 2)) 1 --set train.rollout_len=64
    run ppo-noadvnorm "$u" 1 --set train.norm_adv=false
    run ppo-h16 "$u" 1 --set 'agent.hidden=[16,16]'
    run ppo-h32 "$u" 1 --set 'agent.hidden=[32,32]'
    run a2c-lr "$u" 2 --set 'train.algo="a2c"' --sweep train.lr=0.003,0.01
    ;;
*)
    echo "unknown stage $stage" >&2
    exit 2
    ;;
esac
echo "$(date -u +%H:%M:%S) done" >>"$out/progress.log"
