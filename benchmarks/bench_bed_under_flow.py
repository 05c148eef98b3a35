"""Why the channel's MPPIC bed stays loose: the periodic channel section (dpm/scenes/channel_section.toml)
settled with and without its mean flow, and with the variants that would point at other causes.

Each variant runs the section from its random suspension (phi 0.05, 5 mm high) to ``--end`` s
(150 s: a sphere falls H in 130 s) and reports, at the end:

- rms w: the root-mean-square vertical fluid velocity on the z-faces of each of the lowest
  levels (mm/s, and in units of U_Stokes = 38 um/s). Settling alone drives w of the order of
  U_Stokes; a flow diverted over obstacles a cell high drives w of the order of U h / L.
- theta by layer: the solid fraction of the lowest cell layers (mean over x and y), and of the
  bottom layer its spread along x (the y-means' min and max): a uniform bed has all its volume
  (phi H = 0.25 mm, half a cell) in the bottom layer at a uniform theta.
- h0: the settled-bed height of the seed (where eps_bar = 0.5, dpm.diagnostics), mean over x.

Variants: ``flow`` (session 13's section: Q = 100 cm3/h by its clear-duct pressure gradient,
parcel weight 10, dt 0.1 s, the limited packing stress, rigid_packing 0.55), ``no flow`` (no pressure gradient), ``weight 1``
(ten times the parcels, a third of the parcel noise), ``no rigid`` (rigid_packing off), ``dt 0.4``
(four times the step), and ``implicit`` (MPPIC's implicit packing, dpm.collisions.mppic step
5b) with and without the rigid skeleton, at dt 0.05 and 0.4 and with weight 1; ``implicit, no
rigid`` is the section as shipped since session 14. Writes bed_under_flow.md and .csv next
to this file (the variants run replace their rows, the others are kept); timings are wall times
on a shared machine.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from dpm.diagnostics import bed_height_profile  # noqa: E402
from dpm.scene import bed_window, build, load_scene, scene_directory, stokes_velocity  # noqa: E402
from bench_scenes import machine  # noqa: E402

LEVELS = 5      # z-levels reported

PACKING, RIGID = ("collisions", "parameters", "packing"), ("collisions", "parameters", "rigid_packing")
#: session 13's section: the limited stress with a rigid skeleton at random loose packing
LIMITED = {PACKING: "limited", RIGID: 0.55}
#: the implicit packing without a skeleton, as the channel scenes ship since session 14
IMPLICIT = {PACKING: "implicit", RIGID: 1.0}
VARIANTS = {
    "flow": LIMITED,
    "no flow": {**LIMITED, ("physics", "mean_pressure_gradient"): [0.0, 0.0, 0.0]},
    "weight 1": {**LIMITED, ("particles", "count"): 30640, ("particles", "parcel_weight"): 1.0},
    "no rigid": {**LIMITED, RIGID: 1.0},
    "dt 0.4": {**LIMITED, ("time", "dt"): 0.4},
    "implicit": {**IMPLICIT, RIGID: 0.55},
    "implicit, no rigid": IMPLICIT,
    "implicit, no rigid, dt 0.05": {**IMPLICIT, ("time", "dt"): 0.05},
    "implicit, no rigid, dt 0.4": {**IMPLICIT, ("time", "dt"): 0.4},
    "implicit, no rigid, weight 1": {**IMPLICIT, ("particles", "count"): 30640, ("particles", "parcel_weight"): 1.0},
}


def variant_scene(changes: dict):
    scene = load_scene(scene_directory() / "channel_section.toml")
    for keys, value in changes.items():
        table = scene
        for key in keys[:-1]:
            table = table[key]
        table[keys[-1]] = value
    return scene


def run_variant(name: str, end: float) -> dict:
    """One variant run from its start to ``end`` s; its row."""
    scene = variant_scene(VARIANTS[name])
    run = build(scene)
    state, grid = run.state, run.solver.problem.fluid.grid
    start = time.perf_counter()
    for _ in range(int(round(end / run.dt))):
        run.solver.step(state, run.dt)
    wall = time.perf_counter() - start
    nx, ny, nz = grid.shape
    w = state.fluid.velocity[2].reshape(nx, ny, nz + 1)
    theta = 1.0 - state.fluid.porosity.reshape(nx, ny, nz)
    _, h0 = bed_height_profile(grid, state.fluid.porosity, 0.5, bed_window(scene, grid))
    bottom = theta[:, :, 0].mean(axis=1)
    u_stokes = stokes_velocity(scene)
    row = {"variant": name, "t_s": round(state.time, 3), "parcels": state.particles.n, "dt_s": run.dt,
           "wall_s": round(wall, 1), "h0_mm": round(1e3 * float(np.mean(h0)), 4),
           "theta_bottom_min": round(float(bottom.min()), 3), "theta_bottom_max": round(float(bottom.max()), 3)}
    for k in range(LEVELS):
        row[f"rms_w_face{k + 1}_mm_s"] = round(1e3 * float(np.sqrt(np.mean(w[:, :, k + 1] ** 2))), 4)
        row[f"theta_layer{k}"] = round(float(theta[:, :, k].mean()), 4)
    row["rms_w_max_over_U_stokes"] = round(max(row[f"rms_w_face{k + 1}_mm_s"] for k in range(LEVELS)) * 1e-3
                                           / u_stokes, 2)
    return row


def write_csv(rows, setting):
    with open(HERE / "bed_under_flow.csv", "w", newline="") as fh:
        fh.write(f"# {setting}\n")
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def read_csv():
    with open(HERE / "bed_under_flow.csv") as fh:
        setting = fh.readline()[2:].strip()
        rows = [{k: v if k == "variant" else int(v) if k == "parcels" else float(v) for k, v in r.items()}
                for r in csv.DictReader(fh)]
    return rows, setting


def write_page(rows, setting, notes):
    head = ("| variant | parcels | dt (s) | rms w, z-faces 1-5 (mm/s) | max rms w / U_Stokes | theta, layers 0-4 "
            "| bottom layer theta along x (min-max) | h0 (mm) | wall (s) |")
    lines = [f"# {__doc__.splitlines()[0]}", "",
             f"Produced by `benchmarks/bench_bed_under_flow.py` (module docstring: what is measured). "
             f"{setting} (other jobs shared the cores). All at t = {rows[0]['t_s']:g} s.", "", head, "|" + "---|" * 9]
    for r in rows:
        w = " / ".join(f"{r[f'rms_w_face{k + 1}_mm_s']:.3f}" for k in range(LEVELS))
        th = " / ".join(f"{r[f'theta_layer{k}']:.3f}" for k in range(LEVELS))
        lines.append(f"| {r['variant']} | {r['parcels']} | {r['dt_s']:g} | {w} | {r['rms_w_max_over_U_stokes']:.1f} "
                     f"| {th} | {r['theta_bottom_min']:.2f}-{r['theta_bottom_max']:.2f} | {r['h0_mm']:.3f} "
                     f"| {r['wall_s']:.0f} |")
    (HERE / "bed_under_flow.md").write_text("\n".join(lines) + "\n" + "".join(f"\n{n}\n" for n in notes))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--end", type=float, default=150.0, help="end time, s")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--page", action="store_true", help="only rewrite the page from bed_under_flow.csv")
    parser.add_argument("--note", action="append", default=[], help="a paragraph for the page, after the table")
    args = parser.parse_args(argv)
    if args.page:
        rows, setting = read_csv()
    else:
        start = os.getloadavg()[0]
        # the variants run now replace their rows; the others' rows are kept
        rows = {r["variant"]: r for r in (read_csv()[0] if (HERE / "bed_under_flow.csv").exists() else [])}
        for name in args.variants:
            rows[name] = run_variant(name, args.end)
            print(rows[name], flush=True)
        rows = [rows[name] for name in VARIANTS if name in rows]
        setting = f"{machine()}; load average {start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end"
        write_csv(rows, setting)
    write_page(rows, setting, args.note)


if __name__ == "__main__":
    main()
