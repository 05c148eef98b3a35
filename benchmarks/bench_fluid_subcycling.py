"""What fluid sub-cycling (``solver.fluid_every`` = k) costs in accuracy and gains in time, on the
seed's channel cut to 0.1 m (benchmarks/scenes/channel_reduced.toml, 200 x 4 x 10 cells, MPPIC,
phi_i = 0.05, to 200 s: the bed is steady).

Every run starts from the same scene; k = 1 is the reference. The injection seed is varied at
k = 1 to give the run-to-run spread that any change of round-off or of the parcels' paths causes
anyway: a k whose bed heights differ from k = 1 by no more than that spread costs nothing measurable.
Measured at the end: the flowing bed height h(x) (eps_bar = 1 - phi_i) and the settled-bed level
h0(x) (eps_bar = 0.5) over the stations of Eq. 20, the parcels in the channel, and the volume of
solids in it. Writes fluid_subcycling.md, .csv and .png next to this file. Wall times come from one
process on a machine that may be shared (the page says its load): compare ratios within the run.

    python benchmarks/bench_fluid_subcycling.py [--end 200] [--k 1 2 5 10] [--seeds 1 2 3]
"""
from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from dpm.diagnostics import bed_height_profile  # noqa: E402
from dpm.scene import build, load_scene  # noqa: E402
from dpm.simulation import Simulation  # noqa: E402

SCENE = HERE / "scenes" / "channel_reduced.toml"


def run(k: int, seed: int, end: float) -> dict:
    """One run of the reduced channel with fluid_every = k and injection seed ``seed``."""
    scene = load_scene(SCENE)
    scene["solver"]["fluid_every"] = k
    scene["injection"]["seed"] = seed
    runner = build(scene)
    sim = Simulation(runner.solver, runner.state, runner.dt)
    started = time.perf_counter()
    state = sim.run(end)
    wall = time.perf_counter() - started
    grid = runner.solver.problem.fluid.grid
    window = scene["output"]["bed_window"]
    phi_i = scene["injection"]["volume_fraction"]
    x, h = bed_height_profile(grid, state.fluid.porosity, 1.0 - phi_i, window)
    _, h0 = bed_height_profile(grid, state.fluid.porosity, 0.5, window)
    solids = float(state.particles.parcel_volume.sum())
    return {"k": k, "seed": seed, "wall_s": wall, "steps": state.step, "parcels": state.particles.n,
            "solids_m3": solids, "x": x, "h": h, "h0": h0}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--end", type=float, default=200.0, help="end time, s")
    parser.add_argument("--k", type=int, nargs="+", default=[1, 2, 5, 10], help="fluid_every values")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="injection seeds run at k = 1")
    args = parser.parse_args(argv)
    load = os.getloadavg()[0]
    run(1, args.seeds[0], 1.0)                       # compile the kernels outside the timings
    runs = [run(1, s, args.end) for s in args.seeds] + [run(k, args.seeds[0], args.end) for k in args.k if k != 1]
    ref = runs[0]

    def diff(r, key):
        return float(np.mean(np.abs(r[key] - ref[key]))) * 1e3, float(np.max(np.abs(r[key] - ref[key]))) * 1e3

    rows = []
    for r in runs:
        dh, dh_max = diff(r, "h")
        dh0, dh0_max = diff(r, "h0")
        rows.append({"k": r["k"], "seed": r["seed"], "wall_s": round(r["wall_s"], 1),
                     "speed-up": round(ref["wall_s"] / r["wall_s"], 2), "parcels": r["parcels"],
                     "solids change %": round(100 * (r["solids_m3"] / ref["solids_m3"] - 1), 3),
                     "mean h mm": round(float(np.mean(r["h"])) * 1e3, 4), "mean |dh| mm": round(dh, 4),
                     "max |dh| mm": round(dh_max, 4), "mean h0 mm": round(float(np.mean(r["h0"])) * 1e3, 4),
                     "mean |dh0| mm": round(dh0, 4), "max |dh0| mm": round(dh0_max, 4)})
    with open(HERE / "fluid_subcycling.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    spread = [r for r in rows if r["k"] == 1 and r["seed"] != ref["seed"]]
    lines = ["# Fluid sub-cycling on the reduced channel: bed heights and wall time against fluid_every", "",
             f"Produced by `benchmarks/bench_fluid_subcycling.py --end {args.end:g}` on "
             f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; load average {load:.1f} at "
             f"the start (other jobs shared the machine: compare the ratios, taken in one process). Scene: "
             f"`benchmarks/scenes/channel_reduced.toml` (the seed's channel cut to 0.1 m, 200 x 4 x 10 cells, "
             f"MPPIC, phi_i = 0.05), {ref['steps']} steps of 0.1 s. Differences are against k = 1, seed "
             f"{ref['seed']}: h(x) and h0(x) over the {len(ref['x'])} stations of Eq. 20 "
             f"(window {1e3 * 5e-3:g} mm). Rows with k = 1 and another seed give the run-to-run spread.", "",
             "| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(str(v) for v in r.values()) + " |" for r in rows]
    if spread:
        lines += ["", f"Run-to-run spread (k = 1, other seeds): mean |dh| {np.mean([r['mean |dh| mm'] for r in spread]):.4f}"
                  f" mm, mean |dh0| {np.mean([r['mean |dh0| mm'] for r in spread]):.4f} mm."]
    (HERE / "fluid_subcycling.md").write_text("\n".join(lines) + "\n")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5), sharey=True)
    for ax, key, label in zip(axes, ("h", "h0"), ("h (eps_bar = 1 - phi_i)", "h0 (eps_bar = 0.5)")):
        for r in runs:
            style = "-" if r["k"] == 1 else "--"
            ax.plot(r["x"] * 1e3, r[key] * 1e3, style, label=f"k = {r['k']}, seed {r['seed']}")
        ax.set_xlabel("x (mm)")
        ax.set_title(label)
    axes[0].set_ylabel("bed height (mm)")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(HERE / "fluid_subcycling.png", dpi=120)
    for r in rows:
        print(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
