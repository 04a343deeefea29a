#!/usr/bin/env bash
# The perception chain in the process pipeline (`swarm bench`) and as a dora-rs dataflow
# (dataflow.yml), idle and under `stress-ng --cpu 2`, on the same simulated scans, with the same
# configuration (its stages' scheduling applied to the dora nodes too). Not part of CI
# (docs/benchmarks.md, "Beside dora-rs").
#
#   benches/dora/run.sh [SECONDS] [CONFIG] [ROUNDS]   # default: 10 s, built-in configuration, 3
#
# The two sides take turns: ROUNDS rounds of one SECONDS window each, the side that goes first
# alternating from round to round, idle rounds first, then stressed ones. A stall of the VM
# (seen: 24 ms tails in one side's window and not in the other's) so falls on either side alike,
# and the comparison pools every window's samples per side and load. Writes
# {swarm,dora}-{idle,stress}-R.json to $OUT (default target/dora-bench) and prints the
# comparison. Needs stress-ng; installs dora-cli 1.1.0 under target/dora-cli.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../.." && pwd)
seconds=${1:-10}
config=${2:-}
rounds=${3:-3}
out=${OUT:-$root/target/dora-bench}
warmup=3
mkdir -p "$out"
command -v stress-ng >/dev/null || { echo "needs stress-ng (apt-get install stress-ng)" >&2; exit 2; }

dora=$root/target/dora-cli/bin/dora
[ -x "$dora" ] || cargo install dora-cli --version 1.1.0 --locked --root "$root/target/dora-cli"
(cd "$root" && cargo build --release --bin swarm)
(cd "$here" && cargo build --release)
swarm=$root/target/release/swarm
nodes=$here/target/release/swarm-dora

config_args=()
if [ -n "$config" ]; then
    config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")
    config_args=(--config "$config")
    export SWARM_CONFIG=$config
fi

dora_run() { # $1: idle | stress, $2: round
    local stress_pid=""
    if [ "$1" = stress ]; then
        stress-ng --cpu 2 --timeout $((seconds + warmup + 20))s >/dev/null 2>&1 &
        stress_pid=$!
    fi
    # Simulation time 0 two seconds from now: the nodes are up when the first scans are due.
    local start=$(( $(date +%s%N) + 2000000000 ))
    (cd "$here" && SWARM_START_UNIX_NS=$start SWARM_DORA_SECONDS=$((seconds + warmup + 4)) \
        SWARM_DORA_WARMUP=$((warmup + 2)) SWARM_DORA_MEASURED=$seconds SWARM_DORA_OUT="$out/dora-$1-$2.json" \
        SWARM_DORA_SCHEDULING=1 "$dora" run dataflow.yml --log-level warn)
    [ -z "$stress_pid" ] || kill "$stress_pid" 2>/dev/null || true
    wait 2>/dev/null || true
}

swarm_run() { # $1: idle | stress, $2: round
    local stress=()
    [ "$1" = idle ] || stress=(--stress)
    "$swarm" bench --duration "$seconds" "${stress[@]}" "${config_args[@]}" --json "$out/swarm-$1-$2.json" >/dev/null
}

rm -f "$out"/swarm-*.json "$out"/dora-*.json
touch "$out/.started"
for load in idle stress; do
    for round in $(seq 1 "$rounds"); do
        if [ $((round % 2)) = 1 ]; then
            swarm_run $load $round
            dora_run $load $round
        else
            dora_run $load $round
            swarm_run $load $round
        fi
    done
done
"$nodes" compare "$out"
# dora's Zenoh shared memory, where a run left it behind (seen: one segment after a stressed run).
left=$(find /dev/shm -maxdepth 1 -name '*.zenoh' -newer "$out/.started" 2>/dev/null)
if [ -n "$left" ]; then
    echo "dora left shared memory behind, removed: $left"
    rm -f $left
fi
