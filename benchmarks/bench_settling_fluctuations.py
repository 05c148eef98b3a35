"""How much a coarse grid's porosity fluctuations raise the mean settling velocity of a randomly
placed suspension above the mean-field (Richardson-Zaki) law, against grid size and phi.

The set-up is the one of ``tests/test_dpm_coupling.py`` (``homogeneous_suspension``): a triply
periodic 4 mm box of d = 200 um spheres (rho_p / rho_f = 5, eta = 0.01 Pa s, U_Stokes = 8.7 mm/s,
tau_p = 1.1 ms), drag ``richardson_zaki``, the suspension's excess weight carried by the mean
pressure gradient, dt = 2 ms. For each number of cells per box side, phi and seed, the centres are
drawn uniformly at random and the mean settling velocity (zero-volume-flux frame) is compared with
U_Stokes (1 - phi)^4.65 at several times; a simple cubic lattice of the same spheres (uniform
porosity) is the control. The cells' porosity spread at t = 0 is recorded with each run.

Writes benchmarks/settling_fluctuations.{md,csv,png}; the CSV keeps every run (seed included) and a
re-run skips the runs already in it.

    .venv/bin/python benchmarks/bench_settling_fluctuations.py           # the full map (~20 min)
    .venv/bin/python benchmarks/bench_settling_fluctuations.py --report-only
"""
from __future__ import annotations

import argparse
import csv
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))   # the tests' set-up, not a copy of it

from test_dpm_coupling import homogeneous_suspension, settling_error  # noqa: E402

from dpm.simulation import Simulation  # noqa: E402

PHI = (0.05, 0.1, 0.2, 0.3)
TIMES = (0.02, 0.04, 0.08)     # s; the test runs 0.04 s
DT = 2e-3
#: cells per box side -> (seeds, phi): the test's grid (3) with the most seeds, for its bound; the
#: 8^3 grid (~1.5 s a step here) at two phi only
GRIDS = {2: (range(1, 6), PHI), 3: (range(1, 21), PHI), 4: (range(1, 6), PHI), 6: (range(1, 6), PHI),
         8: (range(1, 4), (0.05, 0.2))}
N_CELLS, TEST_GRID = tuple(GRIDS), 3
CSV = HERE / "settling_fluctuations.csv"
FIELDS = ["n_cells", "phi", "phi_box", "placement", "seed", "particles_per_cell", "eps_std0", "t", "error",
          "wall_s"]


def run_one(n_cells: int, phi: float, placement: str, seed: int) -> list[dict]:
    start = time.perf_counter()
    solver, state, phi_box = homogeneous_suspension(phi, n_cells=n_cells, seed=seed, placement=placement)
    eps_std0 = float(np.std(state.fluid.porosity))
    sim = Simulation(solver, state, DT)
    rows = []
    for t in TIMES:
        sim.run(t)
        rows.append({"n_cells": n_cells, "phi": phi, "phi_box": phi_box, "placement": placement, "seed": seed,
                     "particles_per_cell": state.particles.n / n_cells ** 3, "eps_std0": eps_std0, "t": t,
                     "error": settling_error(solver, state, phi_box)})
    for r in rows:
        r["wall_s"] = time.perf_counter() - start
    return rows


def plan() -> list[tuple]:
    runs = [(n, phi, "lattice", 0) for n, (_, phis) in GRIDS.items() for phi in phis]
    # seed-major: an interrupted run leaves every grid with similar numbers of seeds
    for s in range(1, max(len(seeds) for seeds, _ in GRIDS.values()) + 1):
        runs += [(n, phi, "random", s) for n, (seeds, phis) in GRIDS.items() if s in seeds for phi in phis]
    return runs


def load() -> list[dict]:
    if not CSV.is_file():
        return []
    with open(CSV) as fh:
        rows = list(csv.DictReader(fh))
    for r in rows:
        for k in ("n_cells", "seed"):
            r[k] = int(r[k])
        for k in ("phi", "phi_box", "particles_per_cell", "eps_std0", "t", "error", "wall_s"):
            r[k] = float(r[k])
    return rows


def run_all() -> None:
    done = {(r["n_cells"], r["phi"], r["placement"], r["seed"]) for r in load()}
    new = not CSV.is_file()
    with open(CSV, "a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS, lineterminator="\n")
        if new:
            writer.writeheader()
        for key in plan():
            if key in done:
                continue
            rows = run_one(*key)
            writer.writerows(rows)
            fh.flush()
            print(f"{key}: " + " ".join(f"{r['error']:+.4f}" for r in rows), flush=True)


def stats(rows, n_cells, phi, t, placement="random"):
    e = np.array([r["error"] for r in rows if (r["n_cells"], r["phi"], r["t"], r["placement"]) ==
                  (n_cells, phi, t, placement)])
    return e


def report() -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = load()
    lines = ["# Porosity fluctuations of a random placement raise the mean settling velocity", "",
             "Produced by `benchmarks/bench_settling_fluctuations.py`. The set-up of "
             "`tests/test_dpm_coupling.py::homogeneous_suspension`: a triply periodic 4 mm box (20 d) of d = 200 um "
             "spheres, rho_p/rho_f = 5, eta = 0.01 Pa s (U_Stokes = 8.72 mm/s, tau_p = 1.1 ms), drag "
             "`richardson_zaki`, dt = 2 ms, n_cells^3 cells. Error = mean settling velocity (zero-volume-flux frame) "
             "/ (U_Stokes (1 - phi)^4.65) - 1. Random placement: uniform centres from "
             "`np.random.default_rng(seed)`; lattice: m^3 spheres, m a multiple of n_cells (uniform porosity). "
             "eps std = standard deviation of the cells' porosity at t = 0.", ""]
    if rows:
        def m(n, phi, t):
            e = stats(rows, n, phi, t)
            return f"{e.mean():+.1%}" if e.size else "-"
        lines += ["**Result.** A random placement settles faster than the mean-field law, by more on finer grids "
                  "(fewer particles per cell, larger porosity spread) and at larger phi, and by more the longer "
                  "it runs (the convection is still growing at 0.08 s; the box's viscous time L^2 rho_f / eta is "
                  f"1.6 s). At phi 0.2 and t = {TIMES[1]:g} s the mean excess is " +
                  ", ".join(f"{m(n, 0.2, TIMES[1])} on {n}^3" for n in N_CELLS) +
                  f" cells ({m(TEST_GRID, 0.2, TIMES[-1])} on {TEST_GRID}^3 at {TIMES[-1]:g} s). The excess is "
                  "close to proportional to the standard deviation of the cells' porosity (slopes below). It "
                  "depends on the grid (it grows as cells shrink towards a few particles), so for scenes that "
                  "inject at random it is a resolution effect of the coupling to weigh against the cell size, "
                  "not a property of the drag law: a lattice of the same spheres gives the law to round-off.", ""]
    lat = [r for r in rows if r["placement"] == "lattice"]
    if lat:
        relaxed = max(abs(r["error"]) for r in lat if r["t"] >= TIMES[1])
        early = max(abs(r["error"]) for r in lat if r["t"] < TIMES[1])
        lines += [f"**Lattice control** ({len(lat) // len(TIMES)} runs, every grid and phi): largest |error| "
                  f"{relaxed:.1e} at t >= {TIMES[1]:g} s (round-off), {early:.1e} at t = {TIMES[0]:g} s (18 tau_p: "
                  "the start's relaxation is still there). The coupling gives the mean-field law exactly when "
                  "the porosity is uniform; the random placements' excess is the porosity fluctuations' doing.", ""]
    ran = [r for r in rows if r["placement"] == "random" and r["t"] == TIMES[1]]
    lines += ["## The porosity fluctuations of a random placement (t = 0, mean over seeds)", "",
              "| cells per side | particles per cell at phi 0.2 | " +
              " | ".join(f"eps std, phi {p:g}" for p in PHI) + " |", "|---|---|" + "---|" * len(PHI)]
    for n in N_CELLS:
        ppc = [r["particles_per_cell"] for r in ran if r["n_cells"] == n and r["phi"] == 0.2]
        eps = [[r["eps_std0"] for r in ran if r["n_cells"] == n and r["phi"] == phi] for phi in PHI]
        lines.append(f"| {n} | {ppc[0]:.0f} | " + " | ".join(f"{np.mean(e):.4f}" if e else "-" for e in eps) + " |")
    lines.append("")
    for t in (TIMES[1], TIMES[-1]):
        lines += [f"## Random placement, error at t = {t:g} s (mean +- std dev over seeds [min, max])", "",
                  "| cells per side | " + " | ".join(f"phi {p:g}" for p in PHI) + " |", "|---|" + "---|" * len(PHI)]
        for n in N_CELLS:
            cells = []
            for phi in PHI:
                e = stats(rows, n, phi, t)
                cells.append(f"{e.mean():+.1%} +- {e.std(ddof=1):.1%} [{e.min():+.1%}, {e.max():+.1%}] (n={e.size})"
                             if e.size > 1 else "-")
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
        lines.append("")
    # the excess is about proportional to the porosity spread: slope through 0, per phi
    lines += [f"## Error at t = {TIMES[1]:g} s against the porosity spread (every grid and seed)", "",
              "| phi | runs | slope d(error)/d(eps std) (least squares through 0) | rms misfit |", "|---|---|---|---|"]
    for phi in PHI:
        pts = np.array([(r["eps_std0"], r["error"]) for r in ran if r["phi"] == phi])
        k = pts[:, 0] @ pts[:, 1] / (pts[:, 0] @ pts[:, 0])
        lines.append(f"| {phi:g} | {len(pts)} | {k:.1f} | {np.sqrt(np.mean((pts[:, 1] - k * pts[:, 0]) ** 2)):.1%} |")
    lines.append("")
    # what the CI check uses: 5-seed means on the test's grid
    lines += [f"## The test's grid ({TEST_GRID}^3 cells), t = 0.04 s: single seeds and 5-seed means", "",
              "| phi | seeds | mean | std dev (one seed) | min | max | std dev of a 5-seed mean (sigma/sqrt 5) | "
              "fraction of single seeds with error > 10% |", "|---|---|---|---|---|---|---|---|"]
    for phi in PHI:
        e = stats(rows, TEST_GRID, phi, 0.04)
        if e.size > 1:
            lines.append(f"| {phi:g} | {e.size} | {e.mean():+.2%} | {e.std(ddof=1):.2%} | {e.min():+.2%} | "
                         f"{e.max():+.2%} | {e.std(ddof=1) / np.sqrt(5):.2%} | {np.mean(e > 0.10):.0%} |")
    lines += ["", "Seeds: " + "; ".join(f"{n}^3 cells: {min(s)}-{max(s)} at phi {', '.join(map(str, p))}"
                                      for n, (s, p) in GRIDS.items()) +
              " (the map's table shows what has run); every run is a row of `settling_fluctuations.csv`.", "",
              f"Machine: {platform.machine()}, {platform.node()}, CPython {platform.python_version()}, numpy "
              f"{np.__version__}, 1 thread, shared with other jobs; {time.strftime('%Y-%m-%d', time.gmtime())}.", ""]
    (HERE / "settling_fluctuations.md").write_text("\n".join(lines))

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(10, 4.2))
    for phi in PHI:
        for t, style in ((TIMES[1], "o-"), (TIMES[-1], "s--")):
            grids = [n for n in N_CELLS if stats(rows, n, phi, t).size > 1]
            m = [stats(rows, n, phi, t) for n in grids]
            ax.errorbar(grids, [100 * e.mean() for e in m], yerr=[100 * e.std(ddof=1) for e in m], fmt=style,
                        capsize=3, label=f"phi {phi:g}, t = {t:g} s", color=f"C{PHI.index(phi)}")
        r = [x for x in rows if x["placement"] == "random" and x["phi"] == phi and x["t"] == 0.04]
        bx.plot([x["eps_std0"] for x in r], [100 * x["error"] for x in r], ".", color=f"C{PHI.index(phi)}",
                label=f"phi {phi:g}")
    ax.axhline(0, color="k", lw=0.8)
    ax.set_xlabel("cells per box side (box = 20 d)")
    ax.set_ylabel("mean settling velocity / Richardson-Zaki - 1 (%)")
    ax.set_title("random placement, mean +- std over seeds")
    ax.legend(fontsize=7)
    bx.axhline(0, color="k", lw=0.8)
    bx.set_xlabel("std dev of the cells' porosity at t = 0")
    bx.set_ylabel("error at t = 0.04 s (%)")
    bx.set_title("every random run")
    bx.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(HERE / "settling_fluctuations.png", dpi=130)
    print("\n".join(lines))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args(argv)
    if not args.report_only:
        run_all()
    report()


if __name__ == "__main__":
    main()
