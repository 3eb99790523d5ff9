#!/usr/bin/env bash
# Retakes every picture the README and docs/ show of a default run, from a
# real run: the learning curve, rendered episodes (paths, a GIF, rooms and
# mazes), a population's curves, the paper preset's curves and TensorBoard's scalars through headless Chromium. It also keeps
# the run's text output (train, eval, --generalization, an ASCII render) in
# docs/getting-started/ so the page quotes what the command printed.
#
#   bash scripts/screenshots.sh [RUNS]
#
# Under RUNS (default runs) it trains, on the CPU backend, `default` (the
# embedded default config), `population` (64 agents over two learning rates)
# and the paper preset's runs of docs/paper.md, each unless it already holds
# a finished run. Needs
# chromium (apt-get install chromium) and makes the TensorBoard venv of the
# tests (scripts/test-venv.sh). The CPU backend's results do not depend on the
# machine or its thread count, so a rerun redraws the same pictures.
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:-runs}"
run="$runs/default"
images=docs/images
text=docs/getting-started
mkdir -p "$images" "$text"

cargo build --release --bin gridnav
gridnav=./target/release/gridnav

if [ ! -f "$run/summary.json" ]; then
  echo "training the default config into $run (minutes on a CPU)"
  "$gridnav" train --backend cpu --out "$run" > "$text/train.txt" 2>&1
fi
cp "$run/curve.png" "$images/default-curve.png"

# The text the page quotes; stderr too, as a terminal shows it.
"$gridnav" eval --backend cpu --checkpoint "$run" > "$text/eval.txt" 2>&1
"$gridnav" eval --backend cpu --checkpoint "$run" --greedy > "$text/eval-greedy.txt" 2>&1
"$gridnav" eval --backend cpu --checkpoint "$run" --generalization > "$text/generalization.txt" 2>&1
"$gridnav" render --backend cpu --checkpoint "$run" --ascii --steps 60 > "$text/render-ascii.txt" 2>&1

"$gridnav" render --backend cpu --checkpoint "$run" --out "$images/default-paths.png" --episodes 3 --steps 300
"$gridnav" render --backend cpu --checkpoint "$run" --out "$images/default-robot.gif" --steps 300
"$gridnav" render --backend cpu --checkpoint "$run" --out "$images/rooms.png" --episodes 2 --steps 300 \
  --set 'env.map="rooms"'
"$gridnav" render --backend cpu --checkpoint "$run" --out "$images/maze.png" --episodes 2 --steps 300 \
  --set 'env.map="maze"' --set env.width=17 --set env.height=17

# A population of 64 agents over two learning rates (docs/populations.md).
pop="$runs/population"
if [ ! -f "$pop/summary.json" ]; then
  echo "training a population of 64 agents into $pop (minutes on a CPU)"
  "$gridnav" train --backend cpu --agents 64 --sweep lr=3e-4,1e-3 --out "$pop" > "$text/population.txt" 2>&1
fi
cp "$pop/curve.png" "$images/population-curve.png"

# The paper preset (docs/paper.md): seed 1, ten seeds as a population,
# turtlebot dynamics, and 4096 envs with the paper's four Adam steps.
paper() {
  local name=$1 image=$2
  shift 2
  if [ ! -f "$runs/$name/summary.json" ]; then
    "$gridnav" --quiet train --backend cpu --preset paper --out "$runs/$name" "$@"
  fi
  cp "$runs/$name/curve.png" "$images/$image"
}
paper paper paper-curve.png
paper paper-10-seeds paper-10-seeds-population.png --agents 10 --set train.num_envs=10
paper paper-turtlebot paper-turtlebot-curve.png --set 'env.dynamics="turtlebot"'
paper paper-4096 paper-4096-curve.png --set train.num_envs=4096 --set train.rollout_len=128 \
  --set train.minibatch_size=131072 --updates 100

# TensorBoard on the default run's event files, in Chromium, its Scalars
# dashboard filtered to six tags. The run is linked into a directory of its
# own so that TensorBoard names it.
py="$(bash scripts/test-venv.sh)"
logdir="$(mktemp -d)"
ln -s "$(realpath "$run")" "$logdir/default"
port=6116
"$py" -m tensorboard.main --logdir "$logdir" --port "$port" --host 127.0.0.1 > "$logdir.log" 2>&1 &
tb=$!
trap 'kill "$tb" 2>/dev/null || true; rm -rf "$logdir" "$logdir.log"' EXIT
for _ in $(seq 1 60); do
  if "$py" -c "import urllib.request; urllib.request.urlopen('http://127.0.0.1:$port/data/runs', timeout=1)" 2>/dev/null; then
    break
  fi
  sleep 1
done
tags='mean_return%7Ctargets_per%7Ccollisions_per%7Centropy%7Capprox_kl%7Cexplained'
chromium --headless=new --no-sandbox --hide-scrollbars --window-size=1600,780 \
  --virtual-time-budget=15000 --screenshot="$images/tensorboard.png" \
  "http://127.0.0.1:$port/#scalars&tagFilter=$tags" 2>/dev/null
echo "pictures in $images, text in $text"
