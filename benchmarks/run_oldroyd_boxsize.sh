#!/bin/bash
# Issue 18 box-size study (benchmarks/oldroyd_boxsize.md) on ONE core. Runs configurations of the
# sweeps fem_dns/cases/oldroyd_boxsize_*.toml one at a time, in the order given as STEM:SEED
# (default below: h_sphere 0.4, ns 4 and ns 12 interleaved seed by seed so that a run stopped for
# time leaves both sizes with about equal nc, then more ns 4 seeds, then ns 4 at h_sphere 0.3).
# A configuration is its Newtonian case and its Oldroyd-B Wi path, each one `fem-dns task` of the
# sweep's manifest; the Wi path's cases share one checkpoint (a plain `fem-dns sweep` would rerun
# the path from Wi 0.01 for each case). Resumable: run it again after a kill; finished cases are
# kept, and an interrupted Wi path continues from its last converged Wi.
#   nohup bash benchmarks/run_oldroyd_boxsize.sh [STEM:SEED[:LIMIT_S] ...] > results/fem_dns/oldroyd_boxsize/run.log 2>&1 &
# LIMIT_S stops that configuration's Oldroyd-B task after so many seconds (GNU timeout) and goes on
# with the next item; its records so far and its checkpoint at the last converged Wi are kept.
set -e
cd "$(dirname "$0")/.."
export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 NUMBA_NUM_THREADS=1
PY=${PY:-/work/main/.venv/bin/python}
OUT=results/fem_dns/oldroyd_boxsize
ITEMS=("$@")
if [ ${#ITEMS[@]} -eq 0 ]; then
    for seed in 1 2 3 4 5 6; do ITEMS+=(oldroyd_boxsize_ns4:$seed oldroyd_boxsize_ns12:$seed); done
    for seed in 7 8 9; do ITEMS+=(oldroyd_boxsize_ns4:$seed); done
    for seed in 1 2 3; do ITEMS+=(oldroyd_boxsize_h03_ns4:$seed); done
fi
fem() { "$PY" -m fem_dns.cli "$@"; }
declare -A MADE
for item in "${ITEMS[@]}"; do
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
        echo "=== $(date -u +%FT%TZ) $stem seed $seed task $index (load: $(cut -d' ' -f1-3 /proc/loadavg))"
        /usr/bin/time -f "=== task wall %e s, peak RSS %M kB" timeout "${limit:-0}" \
            "$PY" -m fem_dns.cli task "$manifest" --index "$index" \
            || echo "=== $(date -u +%FT%TZ) $stem seed $seed task $index stopped (time limit ${limit}s or error): resumable"
    done
    fem gather "$manifest" || true  # refuses (exit 1) while cases are missing
done
echo "=== $(date -u +%FT%TZ) all done"
