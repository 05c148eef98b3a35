#!/bin/bash
# Issue 18, part 2: the Table 2 campaign (benchmarks/oldroyd_table2.md) on ONE core, by
# run_oldroyd_tasks.sh (how a configuration runs and resumes is said there). Items
# STEM:SEED[:LIMIT_S]. The brief's plan interleaved phi 0.2, 0.12, 0.04 seed by seed. The first
# configurations (session 13) measured ~8.5 min for phi 0.2 (48k unknowns) and ~10 min for phi 0.12
# (39-76k) on a loaded core. `fem-dns slurm` estimated phi 0.04's cell (side 7.5a) at ~287k
# unknowns, about an hour a configuration, so phi 0.04 went to the end; its seed 1 then had ~90k
# (the estimate is 3x pessimistic there) and seeds 2-3 were added. The default below is phi 0.2
# and 0.12 interleaved seed by seed,
# the mesh correction's h_sphere 0.3 seed 1 of phi 0.2 after the second round and of phi 0.12 after
# the third; then phi 0.2 seed 1 at h 0.22 before phi 0.12 at h 0.3, because phi 0.2's h 0.3
# correction came out non-monotone (up at Wi 0.5-1, down at Wi 2-4; issue 5's h 0.22 went up again
# at Wi 2), so the third mesh says more than a second h 0.3 point; phi 0.04 last.
# Session 14 added phi 0.2 seed 1 at h_sphere 0.16 (~210k unknowns, about an hour on one core),
# the fourth mesh of the correction, last.
# Time limits: 15 min (phi 0.2, 0.04), 25 min (phi 0.12), 40 min (h 0.3 phi 0.12); none at h 0.22
# and 0.16 (KILL_AT bounds them); each resumable.
#   STOP_LAUNCH_AT="10:05 UTC" KILL_AT="10:10 UTC" nohup bash benchmarks/run_oldroyd_table2.sh \
#       > results/fem_dns/oldroyd_table2/run.log 2>&1 &
ITEMS=("$@")
if [ ${#ITEMS[@]} -eq 0 ]; then
    for seed in 1 2; do ITEMS+=(oldroyd_table2_phi020:$seed:900 oldroyd_table2_phi012:$seed:1500); done
    ITEMS+=(oldroyd_table2_h03_phi020:1:1500 oldroyd_table2_phi020:3:900 oldroyd_table2_phi012:3:1500)
    ITEMS+=(oldroyd_table2_h022_phi020:1 oldroyd_table2_h03_phi012:1:2400)
    for seed in 1 2 3; do ITEMS+=(oldroyd_table2_phi004:$seed:900); done
    ITEMS+=(oldroyd_table2_h016_phi020:1)
fi
mkdir -p results/fem_dns/oldroyd_table2
OUT=results/fem_dns/oldroyd_table2 exec bash "$(dirname "$0")/run_oldroyd_tasks.sh" "${ITEMS[@]}"
