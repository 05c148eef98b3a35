#!/bin/bash
# Issue 18, part 2: the Table 2 campaign (benchmarks/oldroyd_table2.md) on ONE core, by
# run_oldroyd_tasks.sh (how a configuration runs and resumes is said there). Items
# STEM:SEED[:LIMIT_S]; the default below: h_sphere 0.4 seeds interleaved by phi (0.2, 0.12, 0.04
# for seed 1, then seed 2, ...) so that a stop leaves every phi with about equal nc, the mesh
# correction's h_sphere 0.3 seed 1 of phi 0.2 after the second round, then the third round, the
# other phi at h 0.3 and phi 0.2 at h 0.22 last. Every configuration's tasks have a 15 min limit.
#   STOP_LAUNCH_AT="10:05 UTC" KILL_AT="10:10 UTC" nohup bash benchmarks/run_oldroyd_table2.sh \
#       > results/fem_dns/oldroyd_table2/run.log 2>&1 &
ITEMS=("$@")
if [ ${#ITEMS[@]} -eq 0 ]; then
    L=900
    for seed in 1 2; do for phi in 020 012 004; do ITEMS+=(oldroyd_table2_phi$phi:$seed:$L); done; done
    ITEMS+=(oldroyd_table2_h03_phi020:1:$L)
    for phi in 020 012 004; do ITEMS+=(oldroyd_table2_phi$phi:3:$L); done
    ITEMS+=(oldroyd_table2_h03_phi012:1:$L oldroyd_table2_h03_phi004:1:$L oldroyd_table2_h022_phi020:1:2400)
fi
mkdir -p results/fem_dns/oldroyd_table2
OUT=results/fem_dns/oldroyd_table2 exec bash "$(dirname "$0")/run_oldroyd_tasks.sh" "${ITEMS[@]}"
