#!/bin/bash
# Issue 18 box-size study (benchmarks/oldroyd_boxsize.md) on ONE core, by run_oldroyd_tasks.sh
# (how a configuration runs and resumes is said there). Items STEM:SEED[:LIMIT_S]; the default
# below: h_sphere 0.4, ns 4 and ns 12 interleaved seed by seed so that a run stopped for time
# leaves both sizes with about equal nc, then more ns 4 seeds, then ns 4 at h_sphere 0.3.
#   nohup bash benchmarks/run_oldroyd_boxsize.sh [STEM:SEED[:LIMIT_S] ...] > results/fem_dns/oldroyd_boxsize/run.log 2>&1 &
ITEMS=("$@")
if [ ${#ITEMS[@]} -eq 0 ]; then
    for seed in 1 2 3 4 5 6; do ITEMS+=(oldroyd_boxsize_ns4:$seed oldroyd_boxsize_ns12:$seed); done
    for seed in 7 8 9; do ITEMS+=(oldroyd_boxsize_ns4:$seed); done
    for seed in 1 2 3; do ITEMS+=(oldroyd_boxsize_h03_ns4:$seed); done
fi
OUT=results/fem_dns/oldroyd_boxsize exec bash "$(dirname "$0")/run_oldroyd_tasks.sh" "${ITEMS[@]}"
