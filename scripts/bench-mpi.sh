#!/usr/bin/env bash
# SPS of one agent on R = 1 and R = 2 MPI ranks (train.shards = 2, one
# CPU-backend thread per rank), and each run's gradient exchange per
# minibatch, measured inside the run. Needs `cargo build --release --features
# mpi` (scripts/install-deps.sh --mpi). Loopback only. Prints one JSON line
# per run, then the medians over ROUNDS rounds (R = 1 and R = 2 alternate).
#   usage: scripts/bench-mpi.sh [ROUNDS] [extra gridnav train args...]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds="${1:-3}"
shift || true
bin=./target/release/gridnav
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
export OMPI_MCA_btl="${OMPI_MCA_btl:-self,vader,tcp}" OMPI_MCA_btl_tcp_if_include=lo OMPI_MCA_oob_tcp_if_include=lo
export OMPI_MCA_rmaps_base_oversubscribe=1 RAYON_NUM_THREADS=1
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
results="$tmp/results.jsonl"
for round in $(seq "$rounds"); do
  for ranks in 1 2; do
    out="$tmp/r$ranks-$round"
    mpirun -x RAYON_NUM_THREADS -n "$ranks" "$bin" train --preset default --backend cpu \
      --updates 5 --set train.shards=2 --set run.tensorboard=false --out "$out" "$@" \
      >/dev/null 2>"$out.err"
    python3 - "$out" "$ranks" "$out.err" >>"$results" <<'EOF'
import csv, json, re, statistics, sys
out, ranks, err = sys.argv[1], int(sys.argv[2]), open(sys.argv[3]).read()
rows = list(csv.DictReader(open(f"{out}/metrics.csv")))
# Update 1 also pays for pipeline and buffer set-up.
sps = statistics.median(float(r["sps"]) for r in rows[1:])
ex = re.search(r"gradient exchange ([0-9.]+) us per minibatch \(median of (\d+); ([0-9.]+) us back to back\), (\d+) bytes sent and (\d+) gathered", err)
print(json.dumps({"ranks": ranks, "sps": round(sps), "exchange_us_in_run": float(ex[1]),
                  "minibatches": int(ex[2]), "exchange_us_back_to_back": float(ex[3]),
                  "bytes_sent": int(ex[4]), "bytes_gathered": int(ex[5])}))
EOF
    tail -1 "$results"
  done
done
python3 - "$results" <<'EOF'
import json, statistics, sys
runs = [json.loads(l) for l in open(sys.argv[1])]
keys = ("sps", "exchange_us_in_run", "exchange_us_back_to_back")
med = {r: {k: statistics.median(x[k] for x in runs if x["ranks"] == r) for k in keys} for r in (1, 2)}
print(json.dumps({"median": med, "speedup_2_over_1": round(med[2]["sps"] / med[1]["sps"], 3)}))
EOF
