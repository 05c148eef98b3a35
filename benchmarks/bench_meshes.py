"""Meshing time, size and accuracy of meshes/ (writes benchmarks/meshes.{md,csv,png}).

Three studies:
1. random periodic arrays at phi = 0.2 with 24 and 100 spheres over 5 seeds in a row, at the
   default sizes (h_sphere = 0.2 a, h_bulk = 0.8 a): every seed must mesh; time and cell counts;
2. the seed's full duct (8a x 8a x 200a, 122 spheres at phi = 0.2 in the central 40a), with and
   without the wall exclusion, h_sphere = 0.2 a, h_bulk = 1 a;
3. a simple cubic cell (c = 0.216) at decreasing h: meshing time against the fluid-volume and
   sphere-area errors (the time-against-error plot).

Run: ``.venv/bin/python benchmarks/bench_meshes.py [--quick]`` (one process, one core for gmsh).
"""
from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from meshes import build_mesh, spheres  # noqa: E402
from vesuspend.provenance import atomic_write_text, project_version  # noqa: E402

FIELDS = ["study", "ns", "seed", "h_sphere", "h_bulk", "wall_time_s", "n_tetrahedra", "n_nodes",
          "V_fluid_rel_error", "sphere_area_rel_error_max", "quality_min", "quality_mean", "surface_algorithm"]


def _row(study, config, h_sphere, h_bulk, out_dir, repeats=1):
    """Mesh ``config`` ``repeats`` times; the time is the fastest (the least disturbed by load)."""
    if config.exclude_wall:
        study += "_excl"
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        rec = build_mesh(config, h_sphere, h_bulk, out_dir, f"{study}_{config.ns}_{config.seed}_{h_sphere}").record
        times.append(time.perf_counter() - start)
    row = {"study": study, "ns": config.ns, "seed": config.seed, "h_sphere": h_sphere, "h_bulk": h_bulk,
           "wall_time_s": min(times), "n_tetrahedra": rec["n_tetrahedra"], "n_nodes": rec["n_nodes"],
           "V_fluid_rel_error": rec["V_fluid_rel_error"], "sphere_area_rel_error_max": rec["sphere_area_rel_error_max"],
           "quality_min": rec["quality"]["min"], "quality_mean": rec["quality"]["mean"],
           "surface_algorithm": rec["size_field"]["surface_algorithm"]}
    print(f"{study:8s} ns={row['ns']:4d} seed={row['seed']} h={h_sphere:<5} {row['wall_time_s']:7.1f} s "
          f"{row['n_tetrahedra']:8d} tets  V err {row['V_fluid_rel_error']:+.2e}  area err "
          f"{row['sphere_area_rel_error_max']:.2e}  q_min {row['quality_min']:.3f}", flush=True)
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="2 seeds and 24 spheres only (a smoke run)")
    args = parser.parse_args(argv)
    seeds = range(2) if args.quick else range(5)
    sizes = (24,) if args.quick else (24, 100)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for ns in sizes:
            for seed in seeds:
                rows.append(_row("random", spheres.random_periodic(0.2, ns, seed=seed), 0.2, 0.8, tmp))
        if not args.quick:
            for exclude in (False, True):
                rows.append(_row("duct", spheres.duct(0.2, seed=0, exclude_wall=exclude), 0.2, 1.0, tmp))
        cell = spheres.lattice("sc", 0.216)
        for h in (0.4, 0.28, 0.2, 0.14, 0.1, 0.07):
            rows.append(_row("sc_h", cell, h, 2.5 * h, tmp, repeats=3))

    lines = [",".join(FIELDS)] + [",".join(f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]) for k in FIELDS)
                                  for r in rows]
    atomic_write_text(HERE / "meshes.csv", "\n".join(lines) + "\n")
    _plot([r for r in rows if r["study"] == "sc_h"], HERE / "meshes.png")
    atomic_write_text(HERE / "meshes.md", _table(rows))
    return 0


def _plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    t = [r["wall_time_s"] for r in rows]
    ax.loglog(t, [r["V_fluid_rel_error"] for r in rows], "o-", label="fluid volume")
    ax.loglog(t, [r["sphere_area_rel_error_max"] for r in rows], "s-", label="sphere area")
    for r in rows:
        ax.annotate(f"h={r['h_sphere']}", (r["wall_time_s"], r["V_fluid_rel_error"]), fontsize=7)
    ax.set_xlabel("meshing wall time, fastest of 3 (s)")
    ax.set_ylabel("relative error")
    ax.set_title("simple cubic cell, c = 0.216")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _table(rows) -> str:
    out = ["# meshes/ benchmark", "",
           f"Machine: {platform.machine()}, {os.cpu_count()} cores, {platform.python_implementation()} "
           f"{platform.python_version()}; gmsh single-threaded; version {project_version()}.",
           "Timings were taken while other jobs shared the 2 cores: compare ratios within this table.", "",
           "## Random periodic arrays, phi = 0.2, h_sphere = 0.2 a, h_bulk = 0.8 a", "",
           "| ns | seed | wall time (s) | tetrahedra | nodes | V_fluid error | max sphere-area error | min quality | 2D algorithm |",
           "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["study"] == "random":
            out.append(f"| {r['ns']} | {r['seed']} | {r['wall_time_s']:.1f} | {r['n_tetrahedra']} | {r['n_nodes']} | "
                       f"{r['V_fluid_rel_error']:.2e} | {r['sphere_area_rel_error_max']:.2e} | "
                       f"{r['quality_min']:.3f} | {r['surface_algorithm']} |")
    out += ["", "## The seed's duct, 8a x 8a x 200a, 122 spheres (phi = 0.2) in the central 40a, "
            "h_sphere = 0.2 a, h_bulk = 1 a", "",
            "| variant | wall time (s) | tetrahedra | nodes | max sphere-area error | min quality |", "|---|---|---|---|---|---|"]
    for r in rows:
        if r["study"].startswith("duct"):
            variant = "centroids >= a from the lateral faces" if r["study"].endswith("excl") else "no exclusion"
            out.append(f"| {variant} | {r['wall_time_s']:.1f} | {r['n_tetrahedra']} | {r['n_nodes']} | "
                       f"{r['sphere_area_rel_error_max']:.2e} | {r['quality_min']:.3f} |")
    out += ["", "## Simple cubic cell c = 0.216: time against error (meshes.png)", "",
            "| h_sphere | h_bulk | wall time (s) | tetrahedra | V_fluid error | sphere-area error | min quality |",
            "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["study"] == "sc_h":
            out.append(f"| {r['h_sphere']} | {r['h_bulk']:.3g} | {r['wall_time_s']:.2f} | {r['n_tetrahedra']} | "
                       f"{r['V_fluid_rel_error']:.2e} | {r['sphere_area_rel_error_max']:.2e} | {r['quality_min']:.3f} |")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    sys.exit(main())
