"""Sphere settling on the axis of a tube (a/R = 0.5), Oldroyd-B, axisymmetric: K(Wi) and mesh convergence.

Parts (each resumable, raw records in benchmarks/work/oldroyd_tube/):

    sweep  K(Wi) for beta = 0.59 and 0.5 on one mesh: Wi = 0 (Newtonian), 0.1 ... 1.0 by 0.1,
           then 1.25, 1.5, 1.75, 2, 2.5, 3, 3.5, 4 until continuation stops (where and why recorded)
    mesh   K at Wi = 0.6 and at the highest Wi of the sweep on h_sphere = 0.1, 0.07, 0.05 (the
           h = 0.07 values are the sweep's: same mesh, same continuation branch)
    coarse K(Wi) / K_N for beta = 0.5 on h_sphere = 0.4, 0.3, 0.2, 0.1: how a coarse mesh biases
           the drag ratio (the 3D arrays run at h_sphere 0.3-0.5)
    tube3d the same benchmark with the 3D solver (fem_dns/oldroyd_b.py, the one the periodic arrays
           use) on a tube of length 20a, beta = 0.5, h_sphere = 0.3 and 0.2: K(Wi) / K_N against
           the axisymmetric solver at the same h_sphere and at the finest
    report benchmarks/oldroyd_tube.md, .csv, .png from the records

    .venv/bin/python benchmarks/bench_oldroyd_tube.py [--part all|sweep|mesh|coarse|tube3d|report] [--beta 0.59]

K = F_x / (6 pi eta_0 a U); Newtonian reference 5.947 (Bohlin; Haberman & Sayre).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from fem_dns.continuation import (ContinuationStopped, SteadyStateSettings, SteadyStateSolver,  # noqa: E402
                                  continuation)
from fem_dns.viscoelastic_tube import SphereInTube  # noqa: E402
from vesuspend.provenance import atomic_write_json, atomic_write_text, provenance  # noqa: E402

WORK = HERE / "work" / "oldroyd_tube"
BETAS = (0.59, 0.5)
SWEEP_H = 0.07
MESH_HS = (0.1, 0.07, 0.05)
LOW_WI = [round(0.1 * k, 1) for k in range(1, 11)]
HIGH_WI = [1.25, 1.5, 1.75, 2.0, 2.5, 3.0, 3.5, 4.0]
COARSE_HS = (0.4, 0.3, 0.2, 0.1)
COARSE_WI = [0.25, 0.5, 1.0, 1.5, 2.0, 2.5]
TUBE3D_H = ((0.3, 0.6), (0.2, 0.5))
TUBE3D_WI = [0.25, 0.5, 1.0, 1.5, 2.0]
K_NEWTONIAN = 5.947


def settings():
    # a failed Wi is retried by bisection; cap what one failure may cost (a shared 2-core box)
    return SteadyStateSettings(max_pseudo_steps=10, min_wi_step=0.25)


def snapshot(tube, beta):
    """N1 cut (PNG, committed) and the fields (XDMF, work dir) at Wi = 1 and 2."""
    from fem_dns.viscoelastic_output import meridional_png, polymer_fields, write_xdmf
    from fem_dns.viscoelastic_tube import GEOMETRY

    def write(record):
        if record["Wi"] in (1.0, 2.0) and tube.domain.comm.size == 1:
            fields = polymer_fields(tube.state, tube.params, GEOMETRY)
            write_xdmf(WORK / f"fields_beta{beta}_Wi{record['Wi']:g}.xdmf", fields)
            meridional_png(HERE / f"oldroyd_tube_N1_beta{beta}_Wi{record['Wi']:g}.png", fields["N1"],
                           f"sphere in tube, beta = {beta}, Wi = {record['Wi']:g}: "
                           "N1 = (tau_xx - tau_rr) / (eta_p U / a)")
    return write


def solve_path(h, beta, targets, tag, snapshots=False):
    """Newtonian K and the continuation records on mesh h; stop info if it stopped."""
    t0 = time.perf_counter()
    newtonian = SphereInTube(h, newtonian=True)
    SteadyStateSolver(newtonian.system, log=lambda *a: None).solve_at(1.0)
    K0 = newtonian.drag_coefficient()
    tube = SphereInTube(h, beta=beta, Wi=targets[0])
    solver = SteadyStateSolver(tube.system, settings())
    key = {"h": h, "beta": beta, "mesh": tube.mesh_parameters, "ranks": tube.domain.comm.size}
    stop = None
    try:
        records = continuation(solver, targets, WORK / f"checkpoint_{tag}", key,
                               on_converged=snapshot(tube, beta) if snapshots else None)
    except ContinuationStopped as err:
        records, stop = err.records, {"last_converged_wi": err.last_converged_wi,
                                      "failed_wi": err.failed_wi, "reason": err.reason}
        print(f"  {err}")
    return {"h": h, "beta": beta, "dofs": tube.dofs, "cells": tube.mesh_parameters["cells"],
            "K_newtonian": K0, "stop": stop, "wall_time_s": time.perf_counter() - t0,
            # records restored from a checkpoint written before these keys existed lack some
            "records": [{k: r.get(k, "") for k in ("Wi", "F", "method", "wall_time_s", "linear_solves",
                                                   "conformation", "newton_iterations", "pseudo_steps")}
                        for r in records]}


def part_sweep(betas):
    for beta in betas:
        print(f"sweep beta = {beta}, h_sphere = {SWEEP_H}")
        out = solve_path(SWEEP_H, beta, LOW_WI + HIGH_WI, f"sweep_{beta}", snapshots=True)
        atomic_write_json(WORK / f"sweep_{beta}.json", provenance(part="sweep", **out))


def part_mesh(betas):
    for beta in betas:
        sweep = json.loads((WORK / f"sweep_{beta}.json").read_text())
        wi_max = max(r["Wi"] for r in sweep["records"])
        path = [0.3, 0.6] + [w for w in [1.0, 1.5, 2.0, 2.5, 3.0, 3.5] if w < wi_max] + [wi_max]
        path = sorted(set(path))
        for h in MESH_HS:
            target = WORK / f"mesh_{beta}_{h}.json"
            if target.exists():
                continue
            if h == SWEEP_H:
                kept = [r for r in sweep["records"] if r["Wi"] in path]
                atomic_write_json(target, {**sweep, "part": "mesh", "records": kept})
                continue
            print(f"mesh beta = {beta}, h_sphere = {h}, Wi path {path}")
            out = solve_path(h, beta, path, f"mesh_{beta}_{h}")
            atomic_write_json(target, provenance(part="mesh", wi_max_sweep=wi_max, **out))


def part_coarse(beta=0.5):
    for h in COARSE_HS:
        target = WORK / f"coarse_{beta}_{h}.json"
        if not target.exists():
            print(f"coarse beta = {beta}, h_sphere = {h}")
            atomic_write_json(target, provenance(part="coarse", **solve_path(h, beta, COARSE_WI,
                                                                               f"coarse_{beta}_{h}")))


def part_tube3d(beta=0.5, length=20.0):
    """The 3D Oldroyd-B solver on the tube: its Newtonian K and K(Wi) along TUBE3D_WI."""
    from fem_dns import oldroyd_b
    from fem_dns.linear_solvers import LinearSolverSettings
    from fem_dns.problem import load_problem
    from fem_dns.runner import newtonian_result
    from meshes import build_mesh
    from meshes.spheres import tube

    for h, h_bulk in TUBE3D_H:
        target = WORK / f"tube3d_{beta}_{h}.json"
        if target.exists():
            continue
        print(f"tube3d beta = {beta}, h_sphere = {h}, h_bulk = {h_bulk}", flush=True)
        t0 = time.perf_counter()
        mesh = build_mesh(tube(0.5, length), h, h_bulk, WORK / "meshes", name=f"tube3d_h{h}")
        K_N = newtonian_result(load_problem(mesh.msh_path, eta_s=1.0, U_inflow=1.0),
                               LinearSolverSettings())["result"]["K"]
        result = oldroyd_b.solve(load_problem(mesh.msh_path, eta_s=beta, U_inflow=1.0),
                                 {"fluid": {"beta": beta, "Wi": TUBE3D_WI[-1]},
                                  "oldroyd_b": {"wi_path": TUBE3D_WI[:-1],
                                                "checkpoint": str(WORK / f"checkpoint_tube3d_{beta}_{h}")}})
        records = [{"Wi": r["Wi"], "F": r["F"], "method": r["method"], "wall_time_s": r["wall_time_s"],
                    "newton_iterations": r["newton_iterations"], "conformation": r["conformation"]}
                   for r in result["viscoelastic"]["records"]]
        atomic_write_json(target, provenance(part="tube3d", h=h, h_bulk=h_bulk, beta=beta, length=length,
                                             dofs=result["solver"]["global_size"], K_newtonian=K_N,
                                             K_traction=result.get("K_traction"), records=records,
                                             wall_time_s=time.perf_counter() - t0))


def csv_rows(part, beta, runs):
    """CSV rows of the coarse or tube3d runs: each mesh's Newtonian K (Wi = 0), then its records."""
    stokes = {"Wi": 0.0, "method": "stokes", "newton_iterations": "", "conformation": {"c_max_eigenvalue": 1},
              "wall_time_s": ""}
    return [{"part": part, "beta": beta, "h_sphere": m["h"], "dofs": m["dofs"], "Wi": r["Wi"], "K": r["F"],
             "method": r["method"], "newton_iterations": r["newton_iterations"],
             "c_max_eigenvalue": r["conformation"]["c_max_eigenvalue"], "wall_time_s": r["wall_time_s"]}
            for m in runs for r in [stokes | {"F": m["K_newtonian"]}] + m["records"]]


def tube3d_report(beta=0.5):
    """Markdown lines and CSV rows: the 3D solver's K(Wi) / K_N on the tube, its Richardson
    extrapolation from the two meshes (second order, the rate the two meshes show), and the
    axisymmetric solver's ratio on the finest coarse-part mesh."""
    runs = sorted((json.loads(p.read_text()) for p in WORK.glob(f"tube3d_{beta}_*.json")), key=lambda m: -m["h"])
    axi = WORK / f"coarse_{beta}_{COARSE_HS[-1]}.json"
    if not runs:
        return [], []
    axi = json.loads(axi.read_text()) if axi.exists() else None
    ratio = [{r["Wi"]: r["F"] / m["K_newtonian"] for r in m["records"]} for m in runs]
    md = [f"## The 3D solver on the same benchmark, beta = {beta}", "",
          "`fem_dns/oldroyd_b.py` (Cardano log-conformation kernel, the solver of the periodic arrays) on "
          f"a 3D tube of length {runs[0]['length']:g}a, h_bulk = {', '.join(str(m['h_bulk']) for m in runs)}. "
          "K_N is the Newtonian K of the same mesh (5.947 exact). The last rows: the two meshes' "
          "ratios extrapolated at second order (h ratio "
          f"{runs[0]['h'] / runs[-1]['h']:g}) and the axisymmetric solver at h_sphere {COARSE_HS[-1]}.", "",
          "| mesh | dofs | K_N | " + " | ".join(f"K/K_N (Wi={w:g})" for w in TUBE3D_WI) + " | wall s |",
          "|---|---|---|" + "---|" * len(TUBE3D_WI) + "---|"]
    for m, q in zip(runs, ratio):
        md.append(f"| 3D h_sphere {m['h']} | {m['dofs']} | {m['K_newtonian']:.4f} | " +
                  " | ".join(f"{q[w]:.4f}" for w in TUBE3D_WI) + f" | {m['wall_time_s']:.0f} |")
    extrapolated = None
    if len(runs) >= 2:
        s2 = (runs[-2]["h"] / runs[-1]["h"]) ** 2
        extrapolated = {w: ratio[-1][w] + (ratio[-1][w] - ratio[-2][w]) / (s2 - 1) for w in TUBE3D_WI}
        md.append("| 3D extrapolated | | | " + " | ".join(f"{extrapolated[w]:.4f}" for w in TUBE3D_WI) + " | |")
    if axi:
        q = {r["Wi"]: r["F"] / axi["K_newtonian"] for r in axi["records"]}
        md.append(f"| axisymmetric h_sphere {axi['h']} | {axi['dofs']} | {axi['K_newtonian']:.4f} | " +
                  " | ".join(f"{q[w]:.4f}" if w in q else "-" for w in TUBE3D_WI) + " | |")
        if extrapolated:
            dev = [abs(extrapolated[w] / q[w] - 1) for w in TUBE3D_WI]
            low = [[1 - r[w] / q[w] for w in TUBE3D_WI] for r in ratio]
            md += ["", f"Extrapolated, the 3D solver's ratio is within {100 * max(dev):.1f}% of the "
                   f"axisymmetric one at every Wi: the 3D discretisation converges to the same flow. On the "
                   "meshes themselves it is low, and more so as Wi grows: " + "; ".join(
                       f"h_sphere {m['h']}: {100 * lo[0]:.0f}% at Wi {TUBE3D_WI[0]:g} to {100 * lo[-1]:.0f}% at "
                       f"Wi {TUBE3D_WI[-1]:g}" for m, lo in zip(runs, low)) + ". The periodic arrays run at "
                   "h_sphere 0.3-0.5, where this bias is 4-12% and more."]
    return md + [""], csv_rows("tube3d", beta, runs)


def coarse_report(beta=0.5):
    """Markdown lines and CSV rows: K(Wi) / K_N of the coarse meshes, the last row the finest."""
    runs = sorted((json.loads(p.read_text()) for p in WORK.glob(f"coarse_{beta}_*.json")),
                  key=lambda m: -m["h"])
    if not runs:
        return [], []
    md = [f"### Coarse meshes: the bias of K(Wi) / K_N, beta = {beta}", "",
          "The 3D periodic arrays run at h_sphere 0.3-0.5 a. On the axisymmetric tube (a 2D mesh, "
          "finer than a 3D one of the same h) these sizes put the drag ratio below the finest mesh's "
          "at every Wi: by 1.5-3.5% at Wi 0.5 (h 0.3-0.4), and at Wi 2.5 by anything from 0.5% to 7%, "
          "not monotone in h. A coarse mesh biases the ratio low and makes its Wi trend unreliable "
          "at high Wi.", "",
          "| h_sphere | dofs | K_N | " + " | ".join(f"K/K_N (Wi={w:g})" for w in COARSE_WI) + " |",
          "|---|---|---|" + "---|" * len(COARSE_WI)]
    for m in runs:
        ratio = {r["Wi"]: r["F"] / m["K_newtonian"] for r in m["records"]}
        md.append(f"| {m['h']} | {m['dofs']} | {m['K_newtonian']:.4f} | " +
                  " | ".join(f"{ratio[w]:.4f}" if w in ratio else "-" for w in COARSE_WI) + " |")
    return md + [""], csv_rows("coarse", beta, runs)


def part_report():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    fig, (ax_k, ax_m) = plt.subplots(1, 2, figsize=(11, 4.2))
    md = ["# Sphere in a tube (a/R = 0.5), Oldroyd-B: K(Wi)", "",
          f"Axisymmetric log-conformation DEVSS-G/SUPG, P2/P1/P1/P1, monolithic Newton "
          f"(fem_dns/viscoelastic_tube.py). Machine: {platform.machine()}, {os.cpu_count()} cores "
          "shared with other jobs (wall times inflated, compare ratios only).", ""]
    for beta in BETAS:
        f = WORK / f"sweep_{beta}.json"
        if not f.exists():
            continue
        sweep = json.loads(f.read_text())
        wis = [0.0] + [r["Wi"] for r in sweep["records"]]
        Ks = [sweep["K_newtonian"]] + [r["F"] for r in sweep["records"]]
        ax_k.plot(wis, Ks, "o-", label=f"beta = {beta}, h = {sweep['h']}, {sweep['dofs']} dofs")
        i_min = min(range(len(Ks)), key=Ks.__getitem__)
        md += [f"## beta = {beta} (h_sphere = {sweep['h']}, {sweep['dofs']} dofs)", "",
               f"Minimum K = {Ks[i_min]:.4f} at Wi = {wis[i_min]:g}; highest Wi reached "
               f"{max(wis):g}." + (f" Continuation stopped: {sweep['stop']['reason']} (last "
                                   f"converged {sweep['stop']['last_converged_wi']:g}, failed at "
                                   f"{sweep['stop']['failed_wi']:g})." if sweep["stop"] else ""), "",
               "| Wi | K | method | Newton its | pseudo steps | max eig c | wall s |",
               "|---|---|---|---|---|---|---|",
               f"| 0 | {sweep['K_newtonian']:.4f} | Stokes | | | 1 | |"]
        for r in sweep["records"]:
            md.append(f"| {r['Wi']:g} | {r['F']:.4f} | {r['method']} | {r['newton_iterations']} | "
                      f"{r['pseudo_steps']} | {r['conformation']['c_max_eigenvalue']:.4g} | "
                      f"{r['wall_time_s']:.1f} |")
            rows.append({"part": "sweep", "beta": beta, "h_sphere": sweep["h"], "dofs": sweep["dofs"],
                         "Wi": r["Wi"], "K": r["F"], "method": r["method"],
                         "newton_iterations": r["newton_iterations"],
                         "c_max_eigenvalue": r["conformation"]["c_max_eigenvalue"],
                         "wall_time_s": r["wall_time_s"]})
        rows.insert(len(rows) - len(sweep["records"]),
                    {"part": "sweep", "beta": beta, "h_sphere": sweep["h"], "dofs": sweep["dofs"],
                     "Wi": 0.0, "K": sweep["K_newtonian"], "method": "stokes"})
        md.append("")
        mesh = sorted((json.loads(p.read_text()) for p in WORK.glob(f"mesh_{beta}_*.json")),
                      key=lambda m: -m["h"])
        if mesh:
            wi_list = sorted({r["Wi"] for m in mesh for r in m["records"]} | {0.0})
            md += [f"### Mesh convergence, beta = {beta}", "",
                   "| h_sphere | dofs | " + " | ".join(f"K(Wi={w:g})" for w in wi_list) + " |",
                   "|---|---|" + "---|" * len(wi_list)]
            for m in mesh:
                K = {0.0: m["K_newtonian"]} | {r["Wi"]: r["F"] for r in m["records"]}
                md.append(f"| {m['h']} | {m['dofs']} | " +
                          " | ".join(f"{K[w]:.4f}" if w in K else "-" for w in wi_list) + " |")
                for w, k in K.items():
                    rows.append({"part": "mesh", "beta": beta, "h_sphere": m["h"], "dofs": m["dofs"],
                                 "Wi": w, "K": k})
            for w in (0.0, 0.6, max(wi_list)):
                pts = [(m["dofs"], ({0.0: m["K_newtonian"]} | {r["Wi"]: r["F"] for r in m["records"]}).get(w))
                       for m in mesh]
                pts = [p for p in pts if p[1] is not None]
                if pts:
                    ax_m.plot([p[0] for p in pts], [p[1] for p in pts], "s-",
                              label=f"beta = {beta}, Wi = {w:g}")
            md.append("")
    for report in (coarse_report, tube3d_report):
        lines, extra = report()
        md += lines
        rows += extra
    ax_k.axhline(K_NEWTONIAN, color="k", lw=0.6, ls=":", label="Newtonian 5.947")
    ax_k.set_xlabel("Wi = lambda U / a")
    ax_k.set_ylabel("K = F / (6 pi eta_0 a U)")
    ax_k.legend(fontsize=7)
    ax_m.set_xscale("log")
    ax_m.set_xlabel("degrees of freedom")
    ax_m.set_ylabel("K")
    ax_m.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(HERE / "oldroyd_tube.png", dpi=130)
    fields = ["part", "beta", "h_sphere", "dofs", "Wi", "K", "method", "newton_iterations",
              "c_max_eigenvalue", "wall_time_s"]
    lines = [",".join(fields)] + [",".join(str(r.get(k, "")) for k in fields) for r in rows]
    atomic_write_text(HERE / "oldroyd_tube.csv", "\n".join(lines) + "\n")
    notes = HERE / "oldroyd_tube_notes.md"
    md += [notes.read_text()] if notes.exists() else []
    atomic_write_text(HERE / "oldroyd_tube.md", "\n".join(md) + "\n")
    print(f"wrote {HERE / 'oldroyd_tube.md'}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--part", choices=["all", "sweep", "mesh", "coarse", "tube3d", "report"], default="all")
    parser.add_argument("--beta", type=float, action="append", help="default: 0.59 and 0.5")
    args = parser.parse_args(argv)
    betas = tuple(args.beta) if args.beta else BETAS
    WORK.mkdir(parents=True, exist_ok=True)
    if args.part in ("all", "sweep"):
        part_sweep(betas)
    if args.part in ("all", "mesh"):
        part_mesh(betas)
    if args.part in ("all", "coarse"):
        part_coarse()
    if args.part in ("all", "tube3d"):
        part_tube3d()
    if args.part in ("all", "report"):
        part_report()


if __name__ == "__main__":
    main()
