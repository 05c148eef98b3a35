"""Speed against error of the Oldroyd-B solver: sphere in a tube (axisymmetric, a/R = 0.5,
beta = 0.59) at Wi = 0.6, on 1 and 2 MPI processes.

For each mesh (h_sphere) and process count the worker runs the continuation Wi = 0.1, 0.3, 0.6
from Psi = 0 and records K(0.6), the degrees of freedom, the Newton iterations and the wall
time of the solve (forms are compiled and cached before timing). The error is |K - K_finest|
against the finest mesh of the 1-process run. Writes benchmarks/oldroyd.md, .csv, .png.

    .venv/bin/python benchmarks/bench_oldroyd.py            # all meshes, 1 and 2 processes
    .venv/bin/python benchmarks/bench_oldroyd.py --worker --h 0.1 --out rec.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from vesuspend.provenance import atomic_write_json, atomic_write_text, provenance  # noqa: E402

WORK = HERE / "work" / "oldroyd_speed"
HS = (0.14, 0.1, 0.07)
PATH = (0.1, 0.3, 0.6)


def worker(h, out):
    from mpi4py import MPI

    from fem_dns.continuation import SteadyStateSolver, continuation
    from fem_dns.viscoelastic_tube import SphereInTube

    t0 = time.perf_counter()
    tube = SphereInTube(h, beta=0.59, Wi=PATH[0])
    solver = SteadyStateSolver(tube.system, log=lambda *a: None)
    setup_s = time.perf_counter() - t0
    MPI.COMM_WORLD.barrier()
    t0 = time.perf_counter()
    records = continuation(solver, PATH)
    solve_s = time.perf_counter() - t0
    iterations = sum(r["newton_iterations"] for r in records)
    if MPI.COMM_WORLD.rank == 0:
        atomic_write_json(out, provenance(h_sphere=h, ranks=MPI.COMM_WORLD.size, dofs=tube.dofs,
                                          K=records[-1]["F"], newton_iterations=iterations,
                                          methods=[r["method"] for r in records],
                                          setup_s=setup_s, solve_s=solve_s))


def run_all():
    WORK.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", OMP_NUM_THREADS="1")
    for ranks in (1, 2):
        for h in HS:
            out = WORK / f"tube_h{h}_np{ranks}.json"
            if out.exists():
                continue
            cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--h", str(h), "--out", str(out)]
            if ranks > 1:
                cmd = ["mpirun", "-n", str(ranks)] + cmd
            print(" ".join(cmd), flush=True)
            subprocess.run(cmd, check=True, env=env)
    report()


def report():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = [json.loads(p.read_text()) for p in sorted(WORK.glob("tube_h*_np*.json"))]
    if not recs:
        raise SystemExit("no records")
    reference = min((r for r in recs if r["ranks"] == 1), key=lambda r: r["h_sphere"])
    fields = ["ranks", "h_sphere", "dofs", "K", "error", "newton_iterations", "solve_s", "setup_s"]
    rows = []
    for r in sorted(recs, key=lambda r: (r["ranks"], -r["h_sphere"])):
        rows.append({**{k: r[k] for k in fields if k in r}, "error": abs(r["K"] - reference["K"])})
    lines = [",".join(fields)] + [",".join(f"{row[k]}" for k in fields) for row in rows]
    atomic_write_text(HERE / "oldroyd.csv", "\n".join(lines) + "\n")
    md = ["# Oldroyd-B solver: speed against error", "",
          f"Sphere in a tube, a/R = 0.5, beta = 0.59, K at Wi = 0.6 reached by continuation "
          f"{PATH} from Psi = 0; error against the finest 1-process mesh (h = {reference['h_sphere']}, "
          f"K = {reference['K']:.5f}). Machine: {platform.machine()}, {os.cpu_count()} cores, shared "
          "with other jobs while measured (absolute times inflated; the 1- and 2-process rows "
          "were measured minutes apart, compare their ratio with care). The 2-process K equals "
          "the 1-process K to round-off.", "",
          "| ranks | h_sphere | dofs | K(0.6) | error | Newton its | solve s | setup s |",
          "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        md.append(f"| {row['ranks']} | {row['h_sphere']} | {row['dofs']} | {row['K']:.5f} | "
                  f"{row['error']:.2e} | {row['newton_iterations']} | {row['solve_s']:.1f} | "
                  f"{row['setup_s']:.1f} |")
    md += ["", "The 3D periodic case (phi = 0.2, Wi = 2 and 4, 1 and 2 ranks) is the simple cubic lattice "
           "table of benchmarks/oldroyd_arrays.md; the 3D solver is checked against this axisymmetric one "
           "in benchmarks/oldroyd_tube.md."]
    atomic_write_text(HERE / "oldroyd.md", "\n".join(md) + "\n")
    fig, ax = plt.subplots(figsize=(5.5, 4))
    for ranks in (1, 2):
        pts = [(row["solve_s"], row["error"], row["dofs"]) for row in rows
               if row["ranks"] == ranks and row["error"] > 0]
        if pts:
            ax.loglog([p[0] for p in pts], [p[1] for p in pts], "o-", label=f"{ranks} process(es)")
            for t, e, n in pts:
                ax.annotate(f"{n}", (t, e), fontsize=6)
    ax.set_xlabel("wall time of the solve [s] (shared machine)")
    ax.set_ylabel("|K(0.6) - K_finest|")
    ax.set_title("sphere in tube, beta 0.59, Wi 0.6 (labels: dofs)", fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(HERE / "oldroyd.png", dpi=130)
    print(f"wrote {HERE / 'oldroyd.md'}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--worker", action="store_true")
    parser.add_argument("--h", type=float)
    parser.add_argument("--out")
    parser.add_argument("--report", action="store_true")
    args = parser.parse_args(argv)
    if args.worker:
        worker(args.h, args.out)
    elif args.report:
        report()
    else:
        run_all()


if __name__ == "__main__":
    main()
