#!/bin/bash
# Runs configurations of fem-dns sweeps on ONE core, one at a time, in the order given as
# STEM:SEED[:LIMIT_S] (STEM = a case file fem_dns/cases/STEM.toml with a "mesh.configuration.seed"
# sweep). A configuration is its Newtonian case and its Oldroyd-B Wi path, each one `fem-dns task`
# of the sweep's manifest; the Wi path's cases share one checkpoint (a plain `fem-dns sweep` would
# rerun the path from Wi 0.01 for each case). Resumable: run it again after a kill; finished cases
# are kept, and an interrupted Wi path continues from its last converged Wi.
#   OUT=results/fem_dns/STUDY nohup bash benchmarks/run_oldroyd_tasks.sh STEM:SEED[:LIMIT_S] ... > LOG 2>&1 &
# Used by run_oldroyd_boxsize.sh and run_oldroyd_table2.sh, which give OUT and the default items.
# LIMIT_S stops each of that configuration's tasks after so many seconds (GNU timeout) and goes on
# with the next item; its records so far and its checkpoint at the last converged Wi are kept.
# Optional wall-clock bounds (anything `date -d` reads, e.g. "10:05 UTC"):
#   STOP_LAUNCH_AT  no task is started after it (the rest are listed as not started);
#   KILL_AT         a running task is stopped then (its time limit is cut to end there).
set -e
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1
PY=${PY:-/work/main/.venv/bin/python}
: "${OUT:?OUT (the folder of the manifests) is not set}"
[ $# -gt 0 ] || { echo "usage: OUT=DIR $0 STEM:SEED[:LIMIT_S] ..." >&2; exit 2; }
stop_launch=${STOP_LAUNCH_AT:+$(date -d "$STOP_LAUNCH_AT" +%s)}
kill_at=${KILL_AT:+$(date -d "$KILL_AT" +%s)}
fem() { "$PY" -m fem_dns.cli "$@"; }
declare -A MADE
for item in "$@"; do
    IFS=: read -r stem seed limit <<< "$item"
    manifest=$OUT/tasks_$stem/manifest.json
    if [ -z "${MADE[$stem]}" ]; then
        # the manifest is rewritten from the case file (records and checkpoints are kept)
        rm -f "$manifest"
        fem slurm "fem_dns/cases/$stem.toml" --partition local --time 3:00:00 --launcher mpirun \
            --out "$OUT/tasks_$stem" > /dev/null
        MADE[$stem]=1
    fi
    # the task indices of this seed's configuration (its Newtonian case first)
    for index in $("$PY" -c "import json, sys; tasks = json.load(open(sys.argv[1]))['tasks']
print(*[i for i, t in enumerate(tasks) if t['cases'][0].endswith('_seed=' + sys.argv[2])])" "$manifest" "$seed"); do
        now=$(date +%s)
        if [ -n "$stop_launch" ] && [ "$now" -ge "$stop_launch" ]; then
            echo "=== $(date -u +%FT%TZ) $stem seed $seed task $index not started (past STOP_LAUNCH_AT $STOP_LAUNCH_AT)"
            continue
        fi
        left=${limit:-0}
        if [ -n "$kill_at" ]; then
            to_kill=$((kill_at - now))
            [ "$to_kill" -gt 0 ] || to_kill=1
            if [ "$left" -eq 0 ] || [ "$to_kill" -lt "$left" ]; then left=$to_kill; fi
        fi
        echo "=== $(date -u +%FT%TZ) $stem seed $seed task $index, limit ${left}s (load: $(cut -d' ' -f1-3 /proc/loadavg))"
        /usr/bin/time -f "=== task wall %e s, peak RSS %M kB" timeout "$left" \
            "$PY" -m fem_dns.cli task "$manifest" --index "$index" \
            || echo "=== $(date -u +%FT%TZ) $stem seed $seed task $index stopped (time limit ${left}s or error): resumable"
    done
    fem gather "$manifest" || true  # refuses (exit 1) while cases are missing
done
echo "=== $(date -u +%FT%TZ) all done"
