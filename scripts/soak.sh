#!/usr/bin/env bash
# Soak test of kill -9 robustness (not run in CI: minutes of CPU). A 2-seed x 2-architecture
# `sbppo experiment` sweep is killed with SIGKILL at random instants, a few seconds apart, and
# restarted each time until it completes; its runs are then compared byte for byte
# (metrics.csv, checkpoint.bin, config.json) with an uninterrupted sweep of the same command.
# Prints how many kills the sweep survived and whether every run is identical; exits 0 only if
# they all are.
#
#   scripts/soak.sh [ITERATIONS] [MIN_SECONDS] [MAX_SECONDS]   (defaults: 200, 2, 6)
#
# Environment: SBPPO (the binary; default target/release/sbppo, built if absent), SOAK_DIR
# (work folder; default a fresh one under /tmp), SOAK_WORKERS (default 1), SOAK_SEED (the
# random kill times; default the process id), SOAK_ARGS (more options of the sweep),
# SOAK_REFERENCE (the folder of an uninterrupted
# sweep of the same command to compare with, instead of running one). The binary is copied
# first, so a rebuild during the soak does not change what runs.
set -euo pipefail
cd "$(dirname "$0")/.."
iterations=${1:-200}
min_s=${2:-2}
max_s=${3:-6}
workers=${SOAK_WORKERS:-1}
RANDOM=${SOAK_SEED:-$$}
bin=${SBPPO:-target/release/sbppo}
[ -x "$bin" ] || cargo build --release --quiet
work=${SOAK_DIR:-$(mktemp -d /tmp/sbppo-soak.XXXXXX)}
mkdir -p "$work"
cp "$bin" "$work/sbppo"
# The sweep's arguments after --out DIR. A checkpoint every 2 iterations, so that a run makes
# progress between kills a few seconds apart (the final bytes do not depend on it).
# SOAK_ARGS (split on spaces) adds options, e.g. a smaller scenario on a busy machine.
# shellcheck disable=SC2206
args=(--seeds 2 --arch gcn-shared,mlp-individual --iterations "$iterations"
    --workers "$workers" --checkpoint-every 2 --log-every 1000000 ${SOAK_ARGS:-})

start=$(date +%s)
kills=0
while :; do
    # The binary itself in the background (not a function or subshell), so that $! is the
    # process the SIGKILL must reach.
    "$work/sbppo" experiment --out "$work/killed" "${args[@]}" >"$work/last.log" 2>&1 &
    pid=$!
    # A random instant in [min_s, max_s) seconds, to the millisecond.
    wait_ms=$((min_s * 1000 + RANDOM % ((max_s - min_s) * 1000)))
    waited=0
    while [ "$waited" -lt "$wait_ms" ] && kill -0 "$pid" 2>/dev/null; do
        sleep 0.05
        waited=$((waited + 50))
    done
    if kill -KILL "$pid" 2>/dev/null; then
        wait "$pid" 2>/dev/null || true
        cat "$work/last.log" >>"$work/killed.log"
        kills=$((kills + 1))
        continue
    fi
    status=0
    wait "$pid" || status=$?
    cat "$work/last.log" >>"$work/killed.log"
    # The last start must have finished every run itself: none busy (a process that outlived
    # its kill) and none failed.
    if [ "$status" -ne 0 ] || ! grep -q '^busy: 0$' "$work/last.log" ||
        ! grep -q '^failed: 0$' "$work/last.log"; then
        echo "soak: the sweep's last start did not finish cleanly after $kills kills (see $work/killed.log)" >&2
        exit 1
    fi
    break
done
killed_s=$(($(date +%s) - start))

# SOAK_REFERENCE: an uninterrupted sweep of the same command made before, to compare with.
reference=${SOAK_REFERENCE:-$work/reference}
reference_s=reused
if [ -z "${SOAK_REFERENCE:-}" ]; then
    start=$(date +%s)
    "$work/sbppo" experiment --out "$reference" "${args[@]}" >"$work/reference.log" 2>&1
    reference_s="$(($(date +%s) - start)) s"
fi

runs=0
differ=0
while IFS= read -r run; do
    runs=$((runs + 1))
    for f in metrics.csv checkpoint.bin config.json; do
        if ! cmp -s "$reference/$run/$f" "$work/killed/$run/$f"; then
            echo "soak: $run/$f differs" >&2
            differ=$((differ + 1))
        fi
    done
    if ls -a "$work/killed/$run" | grep -q '\.tmp[0-9]*$'; then
        echo "soak: $run holds temp files after the last restart" >&2
    fi
done < <(cd "$reference" && find . -name checkpoint.bin -printf '%h\n' | sort)

echo "sweep: experiment ${args[*]}; runs: $runs"
echo "kills survived: $kills (a SIGKILL every ${min_s}-${max_s} s, then a restart); killed sweep ${killed_s} s, uninterrupted: ${reference_s}"
if [ "$differ" -eq 0 ] && [ "$runs" -eq 4 ]; then
    echo "identical: yes (metrics.csv, checkpoint.bin, config.json of all $runs runs)"
else
    echo "identical: no ($differ files differ, $runs runs found)"
    exit 1
fi
