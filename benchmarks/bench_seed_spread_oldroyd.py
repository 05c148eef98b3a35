"""Seed spread of the random cell of tests/test_oldroyd_arrays.py (phi = 0.04, 2 spheres,
h_sphere 0.6a, Oldroyd-B beta = 0.5 continued to Wi = 4).

Runs the test's own ``solved_cell`` on the same cell for other RSA seeds and records what
``test_continuation_reaches_wi_4_by_steady_newton`` and
``test_force_balance_with_polymer_stress_and_imposed_flux`` assert, to
benchmarks/seed_spread_oldroyd.{md,csv}. About 100-250 s a seed on one core.

    .venv/bin/python benchmarks/bench_seed_spread_oldroyd.py --seeds 1-5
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
sys.path.insert(0, str(HERE.parent / "tests"))   # the test's own set-up

import test_oldroyd_arrays as ob  # noqa: E402
from fem_dns.forces import fluid_volume  # noqa: E402
from meshes.spheres import random_periodic  # noqa: E402

CSV = HERE / "seed_spread_oldroyd.csv"
FIELDS = ["seed", "all_steady_newton", "quadratic_tail", "last_residual_max", "ksp_converged", "spd",
          "eig_increasing", "c_max_eigenvalue", "force_balance_rel", "U_error", "K_newtonian", "F_wi4", "wall_s"]


def measure(seed: int, work: Path) -> dict:
    name = f"random_phi0.04_ns2_seed{seed}"
    _, h_sphere, h_bulk = ob.CELLS["random_phi0.04_ns2"]
    ob.CELLS[name] = (lambda: random_periodic(phi=0.04, ns=2, seed=seed), h_sphere, h_bulk)
    start = time.perf_counter()
    _, problem, newtonian, result = ob.solved_cell(name, work)
    records = result["viscoelastic"]["records"]
    tails = []
    for r in records:
        res = [h for h in r["history"] if h["kind"] == "steady_newton"][-1]["residuals"]
        tails.append((res[-1], any(b < a ** 1.5 for a, b in zip(res, res[1:]) if a < 0.1)))
    eig = [r["conformation"]["c_max_eigenvalue"] for r in records]
    volume_error = fluid_volume(problem) - (problem.V_box - problem.n_spheres * problem.sphere_volume)
    total = sum(f[0] for f in result["forces"])
    return {"seed": seed,
            "all_steady_newton": all(r["converged"] and r["method"] == "steady_newton" for r in records),
            "quadratic_tail": all(q for _, q in tails), "last_residual_max": max(t for t, _ in tails),
            "ksp_converged": all(r["ksp_reasons"] and all(n.startswith("CONVERGED") for n in r["ksp_reasons"])
                                 for r in records),
            "spd": all(r["conformation"]["spd"] for r in records),
            "eig_increasing": all(b > a for a, b in zip(eig, eig[1:])), "c_max_eigenvalue": eig[-1],
            "force_balance_rel": abs(total / (result["G"] * (problem.V_box + volume_error)) - 1),
            "U_error": abs(result["U"] - 1), "K_newtonian": newtonian["K"], "F_wi4": records[-1]["F"],
            "wall_s": time.perf_counter() - start}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="1-5")
    parser.add_argument("--work", type=Path, default=HERE / "work" / "seed_spread_oldroyd")
    args = parser.parse_args(argv)
    lo, _, hi = args.seeds.partition("-")
    args.work.mkdir(parents=True, exist_ok=True)
    done = {int(r["seed"]) for r in csv.DictReader(open(CSV))} if CSV.is_file() else set()
    with open(CSV, "a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS, lineterminator="\n")
        if not done:
            writer.writeheader()
        for seed in range(int(lo), int(hi or lo) + 1):
            if seed not in done:
                row = measure(seed, args.work)
                writer.writerow(row)
                fh.flush()
                print(row, flush=True)
    rows = list(csv.DictReader(open(CSV)))
    lines = ["# Seed spread of the random Oldroyd-B cell of tests/test_oldroyd_arrays.py", "",
             "Produced by `benchmarks/bench_seed_spread_oldroyd.py`: phi = 0.04, 2 spheres (RSA seed below), "
             "h_sphere 0.6a, h_bulk 1.2a, beta = 0.5, steady Newton along Wi = 0.01, 0.5, 1, 2, 4. Test limits: "
             "every Wi by steady Newton with a quadratic tail and last residual < 1e-9, every Krylov solve "
             "converged, c SPD, max eigenvalue of c increasing with Wi and > 10 at Wi 4, force balance to 1e-8, "
             "U = 1 to 1e-10.", "",
             "| seed | steady Newton | quadratic tail | last residual (max) | Krylov converged | SPD | eig increasing "
             "| max eig c at Wi 4 | force balance | U error | K Newtonian | <F> at Wi 4 | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['all_steady_newton']} | {r['quadratic_tail']} | "
                     f"{float(r['last_residual_max']):.1e} | {r['ksp_converged']} | {r['spd']} | {r['eig_increasing']} | "
                     f"{float(r['c_max_eigenvalue']):.0f} | {float(r['force_balance_rel']):.1e} | "
                     f"{float(r['U_error']):.1e} | {float(r['K_newtonian']):.4f} | {float(r['F_wi4']):.4f} | "
                     f"{float(r['wall_s']):.0f} |")
    lines += ["", f"Machine: {platform.machine()}, {platform.node()}, CPython {platform.python_version()}, 1 rank, "
              f"shared with other jobs; {time.strftime('%Y-%m-%d', time.gmtime())}.", ""]
    (HERE / "seed_spread_oldroyd.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
