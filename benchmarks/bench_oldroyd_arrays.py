"""Oldroyd-B (beta = 0.5) through periodic sphere arrays: the 3D solver's linear solvers and the
drag against Wi.

Parts, each a worker run writing one JSON under benchmarks/work/oldroyd_arrays/:

- ``solvers``: simple cubic cell, c = 0.2, coarse mesh; the same continuation (Wi = 0.01, 0.5)
  with MUMPS and with the fieldsplit FGMRES solver (fem_dns.linear_solvers.viscoelastic_ksp):
  K, Newton residual histories, Krylov iterations, wall time per Wi.
- ``lattice``: the simple cubic cell, c = 0.2, at one h_sphere (h_bulk = 2 h_sphere) along
  Wi = 0.01, 0.5, 1, 2, 4 with the fieldsplit solver: the mesh convergence of K(Wi) / K_N and its
  cost (error against the finest mesh, wall time, iterations, dofs), on 1 or 2 ranks.
- ``array``: a random periodic array (ns = 24 by default, phi = 0.2 or 0.04, seed 1) at one
  h_sphere along Wi = 0.01, 0.5, 1, 2, 4 (or up to ``--wi-max``) with the fieldsplit solver:
  <F>(Wi) = (1 - phi) K against the seed's Table 2 and the closure F0(Wi) (1 - phi)^2 (1 + k1
  phi^k2), the force balance and the largest eigenvalue of c, and the cost (dofs, Newton
  iterations, Krylov iterations, wall time). Run at several h_sphere (a small ns makes that
  affordable), it is the random array's mesh convergence and speed against error.

    .venv/bin/python benchmarks/bench_oldroyd_arrays.py solvers [--h 0.4 0.8]
    [mpirun -n 2] .venv/bin/python benchmarks/bench_oldroyd_arrays.py lattice --h 0.2 0.4
    [mpirun -n 2] .venv/bin/python benchmarks/bench_oldroyd_arrays.py array --phi 0.2 [--h 0.5 1.0]
        [--ns 24] [--wi-max 4]
    .venv/bin/python benchmarks/bench_oldroyd_arrays.py table      # CSV, plot, refinement tables

Runs of one family (the same cell, several h_sphere) make a refinement table on the page,
between the markers ``<!-- refinement FAMILY -->`` and ``<!-- /refinement FAMILY -->``.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from vesuspend import DATA  # noqa: E402
from vesuspend.provenance import atomic_write_json, provenance  # noqa: E402

WORK = HERE / "work" / "oldroyd_arrays"
WI_PATH = [0.01, 0.5, 1.0, 2.0, 4.0]
CSV_PATH = HERE / "oldroyd_arrays.csv"


def _records_summary(result):
    rows = []
    for r in result["viscoelastic"]["records"]:
        # a Wi restored from a checkpoint keeps its counts but not its history
        newton = [h for h in r.get("history", []) if h["kind"] == "steady_newton"]
        rows.append({"Wi": r["Wi"], "K": r["F"], "method": r["method"],
                     "newton_iterations": r["newton_iterations"], "pseudo_steps": r["pseudo_steps"],
                     "linear_solves": r["linear_solves"], "ksp_iterations": r["ksp_iterations"],
                     "ksp_reasons": r["ksp_reasons"], "wall_s": r["wall_time_s"],
                     "residuals": newton[-1]["residuals"] if newton else [],
                     "G": r.get("constraint_value"),
                     "c_max_eigenvalue": r["conformation"]["c_max_eigenvalue"],
                     "c_min_eigenvalue": r["conformation"]["c_min_eigenvalue"],
                     "spd": r["conformation"]["spd"]})
    return rows


def _solve(mesh_path, path, linear_solver, checkpoint=None):
    from fem_dns import oldroyd_b
    from fem_dns.problem import load_problem

    problem = load_problem(mesh_path, eta_s=0.5, G=1.0)
    # the Krylov iterations grow with Wi and 1/h (271 at Wi 4 on h_sphere 0.3): room for finer meshes
    options = {"wi_path": path[:-1], "linear_solver": linear_solver, "krylov_max_iterations": 1200}
    if checkpoint:
        options["checkpoint"] = str(checkpoint)
    t0 = time.perf_counter()
    result = oldroyd_b.solve(problem, {"fluid": {"beta": 0.5, "Wi": path[-1]}, "oldroyd_b": options})
    wall = time.perf_counter() - t0
    keep = ("U", "G", "K", "F", "K_traction", "force_balance_rel_diff",
            "force_balance_rel_diff_consistent", "F_per_sphere")
    return {"result": {k: result[k] for k in keep if k in result}, "wall_s": wall,
            "dofs": result["solver"]["global_size"], "records": _records_summary(result)}


def _newtonian(mesh_path):
    """K and <F> of the Newtonian flow on the same mesh (the project's default linear solver)."""
    from fem_dns.linear_solvers import LinearSolverSettings
    from fem_dns.problem import load_problem
    from fem_dns.runner import newtonian_result

    res = newtonian_result(load_problem(mesh_path, eta_s=1.0, G=1.0), LinearSolverSettings(),
                           U_target=1.0)["result"]
    return {"K": res["K"], "F": res["F"]}


def solvers(h_sphere, h_bulk):
    from meshes import build_mesh
    from meshes.spheres import lattice

    mesh = build_mesh(lattice("simple_cubic", 0.2), h_sphere, h_bulk, WORK / "meshes",
                      name=f"sc_0.2_{h_sphere}")
    out = {"kind": "solvers", "c": 0.2, "h_sphere": h_sphere, "h_bulk": h_bulk,
           "newtonian": _newtonian(mesh.msh_path), "runs": {}}
    path = [0.01, 0.5]
    _solve(mesh.msh_path, [0.01], "fieldsplit")  # compile and cache the forms before timing
    for method in ("fieldsplit", "mumps"):
        out["runs"][method] = _solve(mesh.msh_path, path, method)
        print(method, out["runs"][method]["wall_s"], flush=True)
    out["provenance"] = provenance(stage="bench_oldroyd_arrays")
    atomic_write_json(WORK / f"solvers_h{h_sphere}.json", out)


def _continuation_run(spheres, name, h_sphere, h_bulk, header, wi_path=WI_PATH):
    """Mesh ``spheres`` (rank 0), solve the Newtonian flow and the continuation along ``wi_path``
    with a checkpoint, and write WORK/<name>_np<ranks>.json (first as a partial header)."""
    from mpi4py import MPI

    from meshes import build_mesh

    comm = MPI.COMM_WORLD
    mesh_path = None
    if comm.rank == 0:
        mesh_path = str(build_mesh(spheres, h_sphere, h_bulk, WORK / "meshes", name=name).msh_path)
    mesh_path = comm.bcast(mesh_path, root=0)
    out = {**header, "h_sphere": h_sphere, "h_bulk": h_bulk, "ranks": comm.size,
           "newtonian": _newtonian(mesh_path)}
    if comm.rank == 0:  # the run's header: an unfinished run is read from its checkpoint
        atomic_write_json(WORK / f"{name}_np{comm.size}.json", out | {"kind": f"{out['kind']}_partial"})
    out.update(_solve(mesh_path, wi_path, "fieldsplit",
                      checkpoint=WORK / f"checkpoint_{name}_np{comm.size}"))
    out["provenance"] = provenance(stage="bench_oldroyd_arrays", n_ranks=comm.size)
    if comm.rank == 0:
        atomic_write_json(WORK / f"{name}_np{comm.size}.json", out)


def lattice(h_sphere, h_bulk):
    from meshes.spheres import lattice as sphere_lattice

    _continuation_run(sphere_lattice("simple_cubic", 0.2), f"lattice_sc_c0.2_h{h_sphere}", h_sphere,
                      h_bulk, {"kind": "lattice", "phi": 0.2, "lattice": "simple_cubic"})


def array(phi, ns, h_sphere, h_bulk, seed, wi_max):
    from meshes.spheres import random_periodic

    _continuation_run(random_periodic(phi=phi, ns=ns, seed=seed), f"random_phi{phi}_ns{ns}_s{seed}_h{h_sphere}",
                      h_sphere, h_bulk, {"kind": "array", "phi": phi, "ns": ns, "seed": seed},
                      wi_path=[w for w in WI_PATH if w <= wi_max])


def table():
    """benchmarks/oldroyd_arrays.csv: one row per (run, Wi), with seed Table 2 and Eq. 15."""
    from closure.laws import seed_eq15, single_sphere_oldroyd_b

    ref_file = DATA / "seed_table2_oldroydb.csv"
    with open(ref_file) as fh:
        seed = {(float(r["Wi"]), float(r["phi"])): float(r["F"])
                for r in csv.DictReader(line for line in fh if not line.startswith("#"))}
    rows = []
    for f in sorted(WORK.glob("[!c]*.json")):  # not the checkpoints
        data = json.loads(f.read_text())
        if data.get("kind") == "solvers":
            for method, run in data["runs"].items():
                for r in run["records"]:
                    rows.append({"case": f"sc_c0.2_h{data['h_sphere']}", "solver": method, "ranks": 1,
                                 "phi": 0.2, "Wi": r["Wi"], "K": r["K"], "F": 0.8 * r["K"],
                                 "K_newtonian": data["newtonian"]["K"], "dofs": run["dofs"],
                                 "newton_iterations": r["newton_iterations"],
                                 "ksp_iterations": sum(r["ksp_iterations"]), "wall_s": r["wall_s"],
                                 "c_max_eigenvalue": r["c_max_eigenvalue"]})
        elif data.get("kind", "").removesuffix("_partial") in ("array", "lattice"):
            phi = data["phi"]
            records = data.get("records")
            if records is None:  # unfinished: the converged Wi of its checkpoint
                checkpoint = WORK / f"checkpoint_{f.stem}.json"
                if not checkpoint.is_file():
                    continue
                saved = json.loads(checkpoint.read_text())
                records = [r | {"K": r["F"], "c_max_eigenvalue": r["conformation"]["c_max_eigenvalue"]}
                           for r in saved["records"]]
                data["dofs"] = saved["key"]["dofs"]
            for r in records:
                Wi = r["Wi"]
                rows.append({"case": f.stem.rsplit("_np", 1)[0], "series": data["kind"].removesuffix("_partial"),
                             "h_sphere": data["h_sphere"],
                             "solver": "fieldsplit", "ranks": data["ranks"], "phi": phi, "Wi": Wi,
                             "K": r["K"], "F": (1 - phi) * r["K"],
                             "K_newtonian": data["newtonian"]["K"], "dofs": data["dofs"],
                             "newton_iterations": r["newton_iterations"],
                             "ksp_iterations": sum(r["ksp_iterations"]),
                             "wall_s": r.get("wall_s", r.get("wall_time_s")),
                             "c_max_eigenvalue": r["c_max_eigenvalue"],
                             "seed_table2_F": seed.get((Wi, phi), float("nan")),
                             "eq15_F": float(seed_eq15(phi, Wi)),
                             "F0": float(single_sphere_oldroyd_b(phi, Wi)),
                             "F_over_F_newtonian": r["K"] / data["newtonian"]["K"]})
    keys = sorted({k for r in rows for k in r}, key=lambda k: list(rows[0]).index(k)
                  if k in rows[0] else 99)
    with open(CSV_PATH, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    print(CSV_PATH.read_text())
    plot(rows, seed)
    refinement_tables(rows)


def refinement_tables(rows):
    """The refinement table of each family of runs (one cell at several h_sphere: mesh
    convergence, and speed against error at Wi = 2 and 4), written between the family's markers
    in benchmarks/oldroyd_arrays.md. The error of K is against the finest 1-rank mesh that has
    reached that Wi."""
    md_path = HERE / "oldroyd_arrays.md"
    text = md_path.read_text()
    families = {}
    for r in rows:
        if r.get("series") in ("lattice", "array"):
            family = families.setdefault(r["case"].rsplit("_h", 1)[0], {})
            family.setdefault((r["ranks"], r["h_sphere"]), {})[r["Wi"]] = r
    for name, sel in families.items():
        begin, end = f"<!-- refinement {name} -->", f"<!-- /refinement {name} -->"
        if begin in text:
            text = text[:text.index(begin) + len(begin)] + "\n" + _refinement_table(sel) + "\n" + text[text.index(end):]
    md_path.write_text(text)


def _refinement_table(sel):
    """Markdown rows of one family: ``sel[(ranks, h_sphere)][Wi]`` is a CSV row of table()."""
    ref = {w: sel[(1, min(h for ranks, h in sel if ranks == 1 and w in sel[(ranks, h)]))][w]
           for w in (2.0, 4.0) if any(ranks == 1 and w in recs for (ranks, _), recs in sel.items())}
    lines = ["| ranks | h_sphere | dofs | K_N | " + " | ".join(f"K/K_N (Wi={w:g})" for w in WI_PATH) +
             " | error K(2) | error K(4) | Newton its to Wi=2 / 4 | Krylov its to Wi=2 / 4 | wall s to Wi=2 / 4 |",
             "|---|---|---|---|" + "---|" * len(WI_PATH) + "---|---|---|---|---|"]
    for key in sorted(sel, key=lambda k: (k[0], -k[1])):
        recs = sel[key]
        first = next(iter(recs.values()))

        def upto(field, wi):
            done = [recs[w][field] for w in WI_PATH if w <= wi and w in recs]
            return f"{sum(done):.0f}" if len(done) == WI_PATH.index(wi) + 1 else "-"

        def error(wi):
            if wi not in recs or wi not in ref:
                return "-"
            return "ref" if recs[wi] is ref[wi] else f"{abs(recs[wi]['K'] / ref[wi]['K'] - 1):.2e}"

        lines.append(f"| {key[0]} | {key[1]:g} | {first['dofs']} | {first['K_newtonian']:.4f} | " +
                     " | ".join(f"{recs[w]['F_over_F_newtonian']:.4f}" if w in recs else "-" for w in WI_PATH) +
                     f" | {error(2.0)} | {error(4.0)} | " +
                     " | ".join(f"{upto(f, 2.0)} / {upto(f, 4.0)}" for f in ("newton_iterations", "ksp_iterations", "wall_s")) +
                     " |")
    return "\n".join(lines)


def plot(rows, seed):
    """benchmarks/oldroyd_arrays.png: <F>(Wi) / <F>(0) of each run against the seed's Table 2
    (normalised by its Eq. 15 at Wi = 0, the seed's Newtonian fit) and F0(Wi) (seed Eq. 14)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from closure.laws import seed_eq15, single_sphere_oldroyd_b

    fig, ax = plt.subplots(figsize=(9, 4.5))
    wi = np.linspace(0, 4, 81)
    ax.plot(wi, single_sphere_oldroyd_b(0.0, wi), "k-", label="F0(Wi), seed Eq. 14")
    for phi, marker in ((0.2, "s"), (0.04, "o")):
        pts = sorted((w, f / float(seed_eq15(phi, 0.0))) for (w, p), f in seed.items() if p == phi)
        ax.plot(*zip(*pts), marker, mfc="none", color="gray", label=f"seed Table 2, phi = {phi}")
    cases = sorted({(r["case"], r["solver"], r["ranks"]) for r in rows})
    for case, solver, ranks in cases:
        sel = sorted((r["Wi"], r["K"] / r["K_newtonian"]) for r in rows
                     if (r["case"], r["solver"], r["ranks"]) == (case, solver, ranks))
        if solver == "mumps" or ranks > 1:
            continue  # identical to the fieldsplit run on one rank
        ax.plot(*zip(*sel), "-x", label=case)
    ax.set_xlabel("Wi = lambda U / a")
    ax.set_ylabel("<F>(Wi) / <F>(Wi = 0)")
    ax.set_title("Oldroyd-B, beta = 0.5: drag relative to Newtonian")
    ax.legend(fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    fig.savefig(HERE / "oldroyd_arrays.png", dpi=120)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", choices=("solvers", "lattice", "array", "table"))
    parser.add_argument("--h", nargs=2, type=float, default=None, metavar=("H_SPHERE", "H_BULK"))
    parser.add_argument("--phi", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--ns", type=int, default=24, help="spheres in the random array's cube")
    parser.add_argument("--wi-max", type=float, default=WI_PATH[-1], choices=WI_PATH[1:],
                        help="last Wi of the continuation")
    args = parser.parse_args(argv)
    WORK.mkdir(parents=True, exist_ok=True)
    if args.part == "solvers":
        solvers(*(args.h or (0.4, 0.8)))
    elif args.part == "lattice":
        lattice(*(args.h or (0.3, 0.6)))
    elif args.part == "array":
        array(args.phi, args.ns, *(args.h or (0.5, 1.0)), args.seed, args.wi_max)
    else:
        table()


if __name__ == "__main__":
    main()
