"""Where the memory of the 3D Oldroyd-B solver goes (issue 18), and what cuts it.

The case is the random array of ``bench_oldroyd_arrays.py array --ns 4``: phi = 0.2, 4 spheres,
seed 1, h_bulk = 2 h_sphere, beta = 0.5, fieldsplit FGMRES. Parts, each one process writing one
JSON under benchmarks/work/oldroyd_memory/ (peak RSS is per process: one variant a process):

- ``breakdown``: the resident memory (VmRSS, /proc/self/status) after each stage of the set-up
  and of the first linear solves at Wi = 0.01 and 0.5: mesh and problem, mixed space, periodic
  constraint and forms, the Jacobian, the fieldsplit sub-matrices, each sub-preconditioner
  (BoomerAMG on the velocity block and on the Schur complement, Jacobi on G, ILU on Psi), the
  FGMRES basis; with the nonzeros of every matrix PETSc holds (``Mat.getInfo``) and the peak
  (VmHWM).
- ``run``: the continuation Wi = 0.01, 0.5, 1 (``--wi``) of one solver variant: K, Newton and
  Krylov iterations per Wi, wall time, peak RSS (VmHWM) and the RSS once the mesh is read (the
  baseline the solver adds to).
  Under ``mpirun -n N`` the memory figures are summed over the ranks (each rank's peak, so an
  upper bound of the peak the node sees) and the JSON is named ``..._npN``.
- ``table``: benchmarks/oldroyd_memory.csv (one rank) and oldroyd_memory_ranks.csv (N ranks),
  and the tables of benchmarks/oldroyd_memory.md; a table whose JSONs are absent is left as it is.

    .venv/bin/python benchmarks/bench_oldroyd_memory.py breakdown --h 0.4 0.8 [--variant V]
    .venv/bin/python benchmarks/bench_oldroyd_memory.py run --h 0.4 0.8 --variant V [--wi 0.01 0.5 1]
    mpirun -n 2 .venv/bin/python benchmarks/bench_oldroyd_memory.py run --h 0.4 0.8 --variant V
    .venv/bin/python benchmarks/bench_oldroyd_memory.py table

A variant (``VARIANTS`` below) chooses the Jacobian's pattern and PETSc options under the
Oldroyd-B KSP's prefix, applied on top of the project's configuration
(``fem_dns.linear_solvers.viscoelastic_ksp``); "before" is the solver before issue 18.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from vesuspend.provenance import atomic_write_json, provenance  # noqa: E402

WORK = HERE / "work" / "oldroyd_memory"
CSV_PATH = HERE / "oldroyd_memory.csv"
CSV_RANKS_PATH = HERE / "oldroyd_memory_ranks.csv"
MB = 1e6

# Solver variants: the Jacobian's pattern ("compact": fem_dns.sparsity, the default; "dolfinx":
# dolfinx_mpc's), the outer block Gauss-Seidel ("python": linear_solvers.BlockGaussSeidel, the
# default; "fieldsplit": PETSc's multiplicative PCFIELDSPLIT, same sweep, with its copy of A's row
# blocks) and PETSc options relative to the Oldroyd-B KSP's prefix, on top of the defaults.
# "before" is the solver as it was before issue 18; "full_pattern" the solver as it is with
# dolfinx_mpc's pattern (what runs on N ranks had until the compact pattern served them).
VARIANTS = {
    "before": {"pattern": "dolfinx", "pc": "fieldsplit", "petsc": {"ksp_gmres_restart": 200}},
    "full_pattern": {"pattern": "dolfinx", "pc": "python", "petsc": {}},
    "default": {"pattern": "compact", "pc": "python", "petsc": {}},
    "compact_restart30": {"pattern": "compact", "pc": "python", "petsc": {"ksp_gmres_restart": 30}},
    "compact_restart30_fieldsplit": {"pattern": "compact", "pc": "fieldsplit",
                                     "petsc": {"ksp_gmres_restart": 30}},
}


def status_kb(field: str) -> int:
    """A field of /proc/self/status in kB (VmRSS: resident now, VmHWM: peak resident)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise KeyError(field)


def summed_kb(field: str) -> int:
    """``status_kb(field)`` summed over the ranks of COMM_WORLD (collective)."""
    from mpi4py import MPI

    return MPI.COMM_WORLD.allreduce(status_kb(field))


class Stages:
    """Resident memory after each named stage (MB, summed over the ranks: every rank marks the
    same stages) and its increase over the previous stage."""

    def __init__(self):
        from mpi4py import MPI

        self.rows = []
        self.last = summed_kb("VmRSS")
        self.rank, self.size = MPI.COMM_WORLD.rank, MPI.COMM_WORLD.size

    def mark(self, name, **extra):
        now = summed_kb("VmRSS")
        self.rows.append({"stage": name, "rss_mb": now * 1e3 / MB, "delta_mb": (now - self.last) * 1e3 / MB,
                          "peak_mb": summed_kb("VmHWM") * 1e3 / MB,
                          **extra})
        self.last = now
        if self.rank == 0:
            print(f"  {name:<40s} RSS {now / 1e3:8.1f} MB  (+{self.rows[-1]['delta_mb']:.1f})", flush=True)


def mat_nonzeros(mat) -> dict:
    """Rows, allocated nonzeros and their AIJ storage (8-byte values, 4-byte column indices)."""
    info = mat.getInfo()
    rows = mat.getSize()[0]
    nz = int(info["nz_allocated"])
    return {"rows": int(rows), "nonzeros": nz, "aij_mb": (12 * nz + 4 * rows) / MB}


def _mesh(h_sphere, h_bulk):
    """The ns = 4 array's mesh of bench_oldroyd_arrays (built once by rank 0, then reused)."""
    from mpi4py import MPI

    from meshes import build_mesh
    from meshes.spheres import random_periodic

    name = f"random_phi0.2_ns4_s1_h{h_sphere}"
    path = WORK / "meshes" / f"{name}.msh"
    if MPI.COMM_WORLD.rank == 0 and not path.is_file():
        build_mesh(random_periodic(phi=0.2, ns=4, seed=1), h_sphere, h_bulk, WORK / "meshes", name=name)
    MPI.COMM_WORLD.barrier()
    return path


def _json_name(kind, h_sphere, variant):
    """``<kind>_h<h>_<variant>[_np<N>].json`` under WORK (N ranks when more than one)."""
    from mpi4py import MPI

    size = MPI.COMM_WORLD.size
    return WORK / f"{kind}_h{h_sphere}_{variant}{f'_np{size}' if size > 1 else ''}.json"


def _install_variant(variant):
    """Apply a ``VARIANTS`` entry: dolfinx_mpc's pattern instead of the compact one, PETSc's
    PCFIELDSPLIT instead of BlockGaussSeidel, and PETSc options (relative to the Oldroyd-B KSP's
    prefix) on top of the project's configuration."""
    from petsc4py import PETSc

    import fem_dns.viscoelastic_newton as newton

    if variant["pattern"] == "dolfinx":
        newton.compact_matrix = lambda *args, **kwargs: None
    factory = newton.viscoelastic_ksp

    def ksp_with_variant(A, settings, fields=None):
        ksp = factory(A, settings, fields)
        if variant["pc"] == "fieldsplit":
            pc = ksp.getPC()
            splits = pc.getPythonContext().splits
            pc.setType("fieldsplit")
            pc.setFieldSplitType(PETSc.PC.CompositeType.MULTIPLICATIVE)
            pc.setFieldSplitIS(*splits)
        opts = PETSc.Options()
        for key, value in variant["petsc"].items():
            opts[f"{ksp.getOptionsPrefix()}{key}"] = value
        ksp.setFromOptions()
        return ksp

    newton.viscoelastic_ksp = ksp_with_variant


def _case(wi_path):
    return {"fluid": {"beta": 0.5, "Wi": wi_path[-1]},
            "oldroyd_b": {"wi_path": wi_path[:-1], "linear_solver": "fieldsplit",
                          "krylov_max_iterations": 1200}}


def breakdown(h_sphere, h_bulk, variant):
    """Resident memory by stage up to the first Newton iterations at Wi = 0.5 (see module doc)."""
    import fem_dns.oldroyd_b as oldroyd_b
    import fem_dns.viscoelastic_newton as newton
    from fem_dns.continuation import ContinuationStopped
    from fem_dns.problem import load_problem

    mesh_path = _mesh(h_sphere, h_bulk)
    stages = Stages()
    stages.mark("python, dolfinx, petsc4py imported")
    problem = load_problem(mesh_path, eta_s=0.5, G=1.0)
    stages.mark("mesh read, curved, problem")
    _install_variant(VARIANTS[variant])
    matrices = {}
    solves = []

    constrain = oldroyd_b.periodic_constraint

    def periodic_constraint(W, *args, **kwargs):
        stages.mark("mixed space, state functions, bcs")
        mpc = constrain(W, *args, **kwargs)
        stages.mark("periodic constraint (dolfinx_mpc)")
        return mpc

    oldroyd_b.periodic_constraint = periodic_constraint
    create = newton.MonolithicNewton._create_matrix

    def create_matrix(self):
        stages.mark("forms compiled (F, J, forces)")
        out = create(self)
        stages.mark("Jacobian created (sparsity)")
        matrices["Jacobian"] = mat_nonzeros(out)
        return out

    newton.MonolithicNewton._create_matrix = create_matrix
    checked = newton.checked_solve

    def checked_solve(ksp, b, x):
        if not solves:
            _set_up_by_parts(ksp, stages, matrices)
        info = checked(ksp, b, x)
        solves.append(info["iterations"])
        stages.mark(f"solve {len(solves)} ({info['iterations']} FGMRES its)", iterations=info["iterations"])
        if len(solves) == 14:  # the first Newton iterations at Wi 0.5 (Wi 0.01 takes 8 solves)
            raise _Enough
        return info

    newton.checked_solve = checked_solve
    t0 = time.perf_counter()
    try:
        oldroyd_b.solve(problem, _case([0.01, 0.5]), log=print)
    except (_Enough, ContinuationStopped):
        pass
    n = matrices["Jacobian"]["rows"]
    out = {"kind": "breakdown", "h_sphere": h_sphere, "h_bulk": h_bulk, "variant": variant,
           "options": VARIANTS[variant], "dofs": n, "ranks": stages.size, "stages": stages.rows,
           "matrices": matrices, "ksp_iterations": solves, "peak_rss_mb": summed_kb("VmHWM") * 1e3 / MB,
           "wall_s": time.perf_counter() - t0}
    if stages.rank != 0:
        return
    out["provenance"] = provenance(stage="bench_oldroyd_memory")
    atomic_write_json(_json_name("breakdown", h_sphere, variant), out)
    print(f"peak RSS {out['peak_rss_mb']:.0f} MB, {out['peak_rss_mb'] * MB / n / 1e3:.2f} kB an unknown "
          f"({n} unknowns)")


class _Enough(Exception):
    """Stops the breakdown run once the first solves at Wi = 0.5 are done."""


def _set_up_by_parts(ksp, stages, matrices):
    """Set up the fieldsplit preconditioner one part at a time, marking the memory of each."""
    ksp.setUp()
    stages.mark("outer split set up (sub-matrices)")
    pc = ksp.getPC()
    subs = dict(zip(("up", "G", "Psi"), pc.getFieldSplitSubKSP() if pc.getType() == "fieldsplit"
                    else pc.getPythonContext().ksps))
    up = subs["up"]
    up.setUp()
    stages.mark("(u, p) Schur split set up (A00, A01, A10, A11, S)")
    kspA, kspS = up.getPC().getFieldSplitSubKSP()
    for name, sub in (("velocity block BoomerAMG", kspA), ("Schur complement BoomerAMG", kspS),
                      ("G block Jacobi", subs["G"]), ("Psi block ILU", subs["Psi"])):
        sub.setUp()
        stages.mark(name)
    for name, sub in (("up block", up), ("velocity block A00", kspA), ("Schur selfp matrix", kspS),
                      ("G block", subs["G"]), ("Psi block", subs["Psi"])):
        matrices[name] = mat_nonzeros(sub.getOperators()[1])
    factor = subs["Psi"].getPC().getFactorMatrix() if subs["Psi"].getPC().getType() == "ilu" else None
    if factor is not None:
        matrices["Psi ILU factor"] = mat_nonzeros(factor)


def run(h_sphere, h_bulk, variant, wi_path):
    """The continuation along ``wi_path`` with one variant: convergence, time, peak memory (on N
    ranks summed over them)."""
    from mpi4py import MPI

    import fem_dns.viscoelastic_newton as newton
    from bench_oldroyd_arrays import _records_summary
    from fem_dns import oldroyd_b
    from fem_dns.problem import load_problem

    comm = MPI.COMM_WORLD
    mesh_path = _mesh(h_sphere, h_bulk)
    problem = load_problem(mesh_path, eta_s=0.5, G=1.0)
    _install_variant(VARIANTS[variant])
    rss_before = status_kb("VmRSS")
    checked = newton.checked_solve
    first = {}

    def checked_solve(ksp, b, x):
        first.setdefault("rss_kb", status_kb("VmRSS"))  # space, forms and Jacobian in place
        return checked(ksp, b, x)

    newton.checked_solve = checked_solve
    t0 = time.perf_counter()
    result = oldroyd_b.solve(problem, _case(wi_path), log=print)
    wall = time.perf_counter() - t0
    n = result["solver"]["global_size"]
    peaks = comm.gather(status_kb("VmHWM") * 1e3 / MB)
    out = {"kind": "run", "h_sphere": h_sphere, "h_bulk": h_bulk, "variant": variant,
           "options": VARIANTS[variant], "dofs": n, "ranks": comm.size, "wall_s": wall,
           "rss_before_solver_mb": comm.allreduce(rss_before) * 1e3 / MB,
           "rss_first_solve_mb": comm.allreduce(first["rss_kb"]) * 1e3 / MB,
           "peak_rss_mb": summed_kb("VmHWM") * 1e3 / MB, "peak_rss_mb_per_rank": peaks,
           "peak_rusage_mb": comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1e3 / MB,
           "records": _records_summary(result)}
    if comm.rank != 0:
        return
    out["provenance"] = provenance(stage="bench_oldroyd_memory")
    atomic_write_json(_json_name("run", h_sphere, variant), out)
    print(f"{variant}: peak RSS {out['peak_rss_mb']:.0f} MB ({out['peak_rss_mb'] * MB / n / 1e3:.2f} kB an "
          f"unknown), wall {wall:.0f} s")


def table():
    """benchmarks/oldroyd_memory.csv and oldroyd_memory_ranks.csv (one row per run and Wi, one
    rank and N) and the tables of benchmarks/oldroyd_memory.md (between its ``<!-- breakdown -->``,
    ``<!-- runs -->``, ``<!-- ranks_breakdown -->`` and ``<!-- ranks -->`` markers), each from the
    JSONs present for it."""
    runs = [json.loads(f.read_text()) for f in sorted(WORK.glob("run_*.json"))]
    breakdowns = [json.loads(f.read_text()) for f in sorted(WORK.glob("breakdown_*.json"))]
    one_rank = [r for r in runs if r.get("ranks", 1) == 1]
    ranks = [r for r in runs if r.get("ranks", 1) > 1]
    md = HERE / "oldroyd_memory.md"
    text = md.read_text()
    for marker, found, body in (
            ("breakdown", [b for b in breakdowns if b.get("ranks", 1) == 1], _breakdown_table),
            ("runs", one_rank, _runs_table),
            ("ranks_breakdown", [b for b in breakdowns if b.get("ranks", 1) > 1], _breakdown_table),
            ("ranks", ranks, _runs_table)):
        if found:
            begin, end = f"<!-- {marker} -->", f"<!-- /{marker} -->"
            text = text[:text.index(begin) + len(begin)] + "\n" + body(found) + "\n" + text[text.index(end):]
    md.write_text(text)
    for path, found in ((CSV_PATH, one_rank), (CSV_RANKS_PATH, ranks)):
        if found:
            _write_runs_csv(path, found)
            print(path.read_text())


def _write_runs_csv(path, runs):
    """One row per run and Wi: K, iterations, wall time and the run's peak memory."""
    rows = []
    for r in runs:
        for rec in r["records"]:
            rows.append({"variant": r["variant"], "h_sphere": r["h_sphere"], "dofs": r["dofs"],
                         "ranks": r.get("ranks", 1),
                         "Wi": rec["Wi"], "K": rec["K"], "newton_iterations": rec["newton_iterations"],
                         "ksp_iterations": sum(rec["ksp_iterations"]),
                         "ksp_iterations_max": max(rec["ksp_iterations"], default=0),
                         "wall_s": rec["wall_s"], "peak_rss_mb": r["peak_rss_mb"],
                         "peak_kb_per_unknown": r["peak_rss_mb"] * MB / r["dofs"] / 1e3,
                         "solver_kb_per_unknown": (r["peak_rss_mb"] - r["rss_before_solver_mb"]) * MB / r["dofs"] / 1e3})
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def _breakdown_table(breakdowns):
    """Markdown: the RSS increase of each stage (MB and kB an unknown), one column pair a run."""
    names = list(dict.fromkeys(row["stage"] for b in breakdowns for row in b["stages"]
                               if not row["stage"].startswith("solve ")))
    heads = [f"{b['variant']}, h {b['h_sphere']:g} ({b['dofs']} unknowns"
             f"{f', {r} ranks' if (r := b.get('ranks', 1)) > 1 else ''})" for b in breakdowns]
    lines = ["| stage | " + " | ".join(f"{h}: MB | kB/unknown" for h in heads) + " |",
             "|---|" + "---|---|" * len(breakdowns)]
    for name in names + ["FGMRES solves (basis, work vectors)", "peak RSS (VmHWM)"]:
        cells = []
        for b in breakdowns:
            if name == "peak RSS (VmHWM)":
                mb = b["peak_rss_mb"]
            elif name.startswith("FGMRES"):
                mb = sum(row["delta_mb"] for row in b["stages"] if row["stage"].startswith("solve "))
            else:
                mb = next((row["delta_mb"] for row in b["stages"] if row["stage"] == name), None)
            cells.append("- | -" if mb is None else f"{mb:.0f} | {mb * MB / b['dofs'] / 1e3:.2f}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    for key in ("Jacobian", "up block", "velocity block A00", "Schur selfp matrix", "G block", "Psi block",
                "Psi ILU factor"):
        cells = []
        for b in breakdowns:
            m = b["matrices"].get(key)
            cells.append("- | -" if m is None else f"{m['aij_mb']:.0f} | {m['nonzeros'] / m['rows']:.0f} a row")
        lines.append(f"| matrix {key} (AIJ storage) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _runs_table(runs):
    """Markdown: one row per run: peak memory, and per Wi K, Newton and Krylov iterations, wall."""
    wis = sorted({rec["Wi"] for r in runs for rec in r["records"]})
    lines = ["| variant | h_sphere | unknowns | ranks | peak RSS MB | kB/unknown (peak) | kB/unknown (solver) | " +
             " | ".join(f"Wi {w:g}: K / Newton / Krylov (max) / wall s" for w in wis) + " | wall s |",
             "|---|---|---|---|---|---|---|" + "---|" * len(wis) + "---|"]
    for r in sorted(runs, key=lambda r: (-r["h_sphere"], r.get("ranks", 1), r["variant"])):
        recs = {rec["Wi"]: rec for rec in r["records"]}
        cells = []
        for w in wis:
            rec = recs.get(w)
            cells.append("-" if rec is None else
                         f"{rec['K']:.5f} / {rec['newton_iterations']} / {sum(rec['ksp_iterations'])} "
                         f"({max(rec['ksp_iterations'], default=0)}) / {rec['wall_s']:.0f}")
        lines.append(f"| {r['variant']} | {r['h_sphere']:g} | {r['dofs']} | {r.get('ranks', 1)} | {r['peak_rss_mb']:.0f} | "
                     f"{r['peak_rss_mb'] * MB / r['dofs'] / 1e3:.2f} | "
                     f"{(r['peak_rss_mb'] - r['rss_before_solver_mb']) * MB / r['dofs'] / 1e3:.2f} | " +
                     " | ".join(cells) + f" | {r['wall_s']:.0f} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("part", choices=("breakdown", "run", "table"))
    parser.add_argument("--h", nargs=2, type=float, default=(0.4, 0.8), metavar=("H_SPHERE", "H_BULK"))
    parser.add_argument("--variant", choices=sorted(VARIANTS), default="default")
    parser.add_argument("--wi", nargs="+", type=float, default=[0.01, 0.5, 1.0])
    args = parser.parse_args(argv)
    WORK.mkdir(parents=True, exist_ok=True)
    if args.part == "breakdown":
        breakdown(*args.h, args.variant)
    elif args.part == "run":
        run(*args.h, args.variant, args.wi)
    else:
        table()


if __name__ == "__main__":
    main()
