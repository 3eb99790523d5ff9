#!/usr/bin/env bash
# The tuning study of docs/tuning.md: every run is one population of eight
# seeds (train.seed = 1..8, swept, so every configuration sees the same eight
# seeds) with 1024 envs per agent on the CPU backend. Usage:
#   bash docs/tuning-study.sh stage1|stage2|generators|width OUT_DIR [GRIDNAV]
# then `gridnav bench --learning --from OUT_DIR/NAME ...` reports on the runs.
set -euo pipefail
stage=$1
out=$2
gridnav=${3:-target/release/gridnav}
seeds="train.seed=1,2,3,4,5,6,7,8"
mkdir -p "$out"
# The study's baseline (8-8 networks, 4 minibatches, grad-norm clip 0.5,
# lambda 0.95) and stage 2's settings (8 minibatches, no clip, lambda 0.9),
# both with every setting the study varied named, so each stage reruns as it
# ran whatever the shipped defaults are.
before=(--set 'agent.hidden=[8,8]' --set train.minibatches=4 --set train.max_grad_norm=0.5 --set train.gae_lambda=0.95)
after=(--set 'agent.hidden=[8,8]' --set train.minibatches=8 --set train.max_grad_norm=0 --set train.gae_lambda=0.9)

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
    run ppo-lr "$u" 6 "${before[@]}" --sweep train.lr=0.003,0.01,0.03 --sweep train.anneal_lr=true,false
    run ppo-ent "$u" 2 "${before[@]}" --sweep train.ent_coef=0,0.03
    run ppo-lambda "$u" 2 "${before[@]}" --sweep train.gae_lambda=0.9,0.98
    run ppo-gradnorm "$u" 2 "${before[@]}" --sweep train.max_grad_norm=0,2.0
    run ppo-epochs2 "$u" 1 "${before[@]}" --set train.epochs=2
    run ppo-epochs8 "$u" 1 "${before[@]}" --set train.epochs=8
    run ppo-mb8 "$u" 1 "${before[@]}" --set train.minibatches=8
    # The same env steps in twice the updates of half the length.
    run ppo-T64 $((u * 2)) 1 "${before[@]}" --set train.rollout_len=64
    run a2c-lr "$u" 2 "${before[@]}" --set 'train.algo="a2c"' --sweep train.lr=0.003,0.01
    run ppo-h16 "$u" 1 "${before[@]}" --set 'agent.hidden=[16,16]'
    run ppo-noadvnorm "$u" 1 "${before[@]}" --set train.norm_adv=false
    ;;
stage2)
    # The baseline and the three changes that helped most together, annealed or not, to 40 updates (5.24 M env steps per agent).
    u=40
    run defaults-before "$u" 1 "${before[@]}"
    run mb8-noclip-lambda0.9 "$u" 2 "${after[@]}" --sweep train.anneal_lr=true,false
    ;;
generators)
    # The baseline and stage 2's settings on the other dynamics and
    # generators, at stage 1's budget; and stage 2's settings on random at
    # that budget.
    u=16
    run final-u16 "$u" 1 "${after[@]}"
    for g in turtlebot rooms maze; do
        case $g in
        turtlebot) env=(--set 'env.dynamics="turtlebot"') ;;
        *) env=(--set "env.map=\"$g\"") ;;
        esac
        run "$g-default" "$u" 1 "${before[@]}" "${env[@]}"
        run "$g-final" "$u" 1 "${after[@]}" "${env[@]}"
    done
    ;;
width)
    # Stage 2's settings with 8-8, 16-16 and 32-32 networks (the later --set
    # wins): on the default
    # random map to 80 updates (10.5 M env steps per agent), on turtlebot dynamics and the rooms and maze generators to 40
    # (5.24 M). 8-8 and 32-32 first, 16-16 last.
    for h in 8 32 16; do
        hid=(--set "agent.hidden=[$h,$h]")
        run "random-h$h-u80" 80 1 "${after[@]}" "${hid[@]}"
        for g in turtlebot rooms maze; do
            case $g in
            turtlebot) env=(--set 'env.dynamics="turtlebot"') ;;
            *) env=(--set "env.map=\"$g\"") ;;
            esac
            run "$g-h$h-u40" 40 1 "${after[@]}" "${hid[@]}" "${env[@]}"
        done
    done
    ;;
*)
    echo "unknown stage $stage" >&2
    exit 2
    ;;
esac
echo "$(date -u +%H:%M:%S) done" >>"$out/progress.log"
