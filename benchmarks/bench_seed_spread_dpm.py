"""Seed spread of the dpm tests that draw a random configuration: the MPPIC beds and columns of
tests/test_dpm_mppic.py and the DEM poured bed of tests/test_dpm_dem.py.

Each test's measured quantities come from a helper in its test module that takes the placement
seed (and, for MPPIC, the isotropy model's seed); this runs the helpers for the tests' own seeds and
for seeds 1-5 (placement and model seed equal), and writes every quantity with the limit its test
asserts to benchmarks/seed_spread_dpm.{md,csv}. A re-run skips the (test, seeds) already in the CSV.

    .venv/bin/python benchmarks/bench_seed_spread_dpm.py [--seeds 1-5] [--only dem_poured_bed]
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
sys.path.insert(0, str(HERE.parent / "tests"))   # the tests' own set-ups

import test_dpm_dem as dem  # noqa: E402
import test_dpm_mppic as mppic  # noqa: E402
from vesuspend.seeds import seed_list  # noqa: E402

CSV = HERE / "seed_spread_dpm.csv"
FIELDS = ["test", "seed", "model_seed", "quantity", "value", "limit", "wall_s"]
U = mppic.U_STOKES


def _bed(seed, model_seed):
    b = mppic.settle_bed(seed, model_seed)
    bottom = b["bottom"]
    return [("peak theta", b["peak"], "< 0.6"), ("bottom theta", bottom[-1], "> 0.54"),
            ("max bottom / final bottom - 1", max(bottom) / bottom[-1] - 1, "< 0.005"),
            ("mean |v_z| / U_Stokes", b["mean_abs_vz"] / U, "< 0.02"),
            ("bottom theta / stress balance - 1", bottom[-1] / b["expected"] - 1, "|.| < 0.01"),
            ("conserved", float(b["conserved"]), "1")]


def _sheared(dt):
    def run(seed, model_seed):
        vz, top_rise, mean_rise = mppic.sheared_bed(dt, seed, model_seed)
        return [("max mean v_z / U_Stokes", vz / U, "< 0.02"),
                ("rise of the highest parcel / d", top_rise / mppic.D, "< 2"),
                ("rise of the mean height / d", mean_rise / mppic.D, "< 0")]
    return run


def _column(dt):
    def run(seed, model_seed):
        fastest, mean_up, centroid, mean_abs = mppic.settle_column(dt, seed, model_seed)
        packed = 0.15 * mppic.CHANNEL_H / 0.6 / 2
        return [("fastest up / U_Stokes", fastest / U, "< 0.02"), ("max mean v_z / U_Stokes", mean_up / U, "< 0.02"),
                ("centroid / packed centroid", centroid / packed, "in (0.8, 1.05)"),
                ("mean |v_z| / U_Stokes", mean_abs / U, "< 0.02")]
    return run


def _deep(seed, model_seed):
    b = mppic.deep_bed(seed, model_seed)
    return [("theta max", b["theta_max"], "< 0.611"), ("lower 12 cells theta", b["theta_lower"], "> 0.59"),
            ("mean |v_z| / U_Stokes", b["mean_abs_vz"] / U, "< 0.02"),
            ("conserved and inside", float(b["conserved"] and b["inside"]), "1")]


def _poured(seed, model_seed):
    energy, packing = dem.poured_bed(seed)
    return [("kinetic energy / (n m g d)", energy, "< 1e-3"), ("packing fraction", packing, "in [0.55, 0.64]")]


#: test name -> (measure(seed, model_seed), the test's own (seed, model_seed))
TESTS = {"mppic_packing_stress_bed": (_bed, (0, 1)),
         "mppic_sheared_bed_dt0.1": (_sheared(0.1), (2, 1)),
         "mppic_sheared_bed_dt0.25": (_sheared(0.25), (2, 1)),
         "mppic_column_dt0.1": (_column(0.1), (2, 1)),
         "mppic_column_dt0.25": (_column(0.25), (2, 1)),
         "mppic_deep_bed": (_deep, (2, 1)),
         "dem_poured_bed": (_poured, (11, 0))}


def load():
    if not CSV.is_file():
        return []
    with open(CSV) as fh:
        return list(csv.DictReader(fh))


def run(names, seeds) -> None:
    done = {(r["test"], int(r["seed"]), int(r["model_seed"])) for r in load()}
    new = not CSV.is_file()
    with open(CSV, "a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS, lineterminator="\n")
        if new:
            writer.writeheader()
        for name in names:
            measure, default = TESTS[name]
            model_seeds = [default[1]] if name.startswith("dem") else None
            for seed, model_seed in [default] + [(s, s if model_seeds is None else 0) for s in seeds]:
                if (name, seed, model_seed) in done:
                    continue
                start = time.perf_counter()
                rows = measure(seed, model_seed)
                wall = time.perf_counter() - start
                writer.writerows({"test": name, "seed": seed, "model_seed": model_seed, "quantity": q,
                                  "value": f"{v:.6g}", "limit": lim, "wall_s": f"{wall:.1f}"} for q, v, lim in rows)
                fh.flush()
                done.add((name, seed, model_seed))
                print(f"{name} seed {seed}/{model_seed} ({wall:.0f} s): " +
                      ", ".join(f"{q} {v:.4g}" for q, v, _ in rows), flush=True)


def _cell(text: str) -> str:
    return text.replace("|", "\\|")   # a literal bar inside a table cell


def report() -> None:
    rows = load()
    lines = ["# Seed spread of the dpm tests that draw a random configuration", "",
             "Produced by `benchmarks/bench_seed_spread_dpm.py` with the tests' own helpers "
             "(`tests/test_dpm_mppic.py`, `tests/test_dpm_dem.py`). Seed = the placement's "
             "`np.random.default_rng` seed / the MPPIC isotropy model's seed (the DEM bed has none). "
             "Every run is a row of `seed_spread_dpm.csv`.", ""]
    for name in TESTS:
        rs = [r for r in rows if r["test"] == name]
        if not rs:
            continue
        runs = list(dict.fromkeys((r["seed"], r["model_seed"]) for r in rs))
        quantities = list(dict.fromkeys(r["quantity"] for r in rs))
        wall = np.median([float(r["wall_s"]) for r in rs])
        others = sorted(int(s) for s, _ in runs[1:])
        lines += [f"## {name}: the test's seed {runs[0][0]}/{runs[0][1]} and {len(runs) - 1} others "
                  f"({others[0]}-{others[-1]}), median {wall:.0f} s a run", "",
                  "| quantity | test's limit | test's seed | mean | std dev | min | max |", "|---|---|---|---|---|---|---|"]
        for q in quantities:
            by = {(r["seed"], r["model_seed"]): float(r["value"]) for r in rs if r["quantity"] == q}
            v = np.array([by[k] for k in runs if k in by])
            limit = next(r["limit"] for r in rs if r["quantity"] == q)
            lines.append(f"| {_cell(q)} | {_cell(limit)} | {by.get(runs[0], float('nan')):.4g} | {v.mean():.4g} | "
                         f"{v.std(ddof=1):.2g} | {v.min():.4g} | {v.max():.4g} |")
        lines.append("")
    lines += [f"Machine: {platform.machine()}, {platform.node()}, CPython {platform.python_version()}, "
              f"numpy {np.__version__}, 1 thread, shared with other jobs; "
              f"{time.strftime('%Y-%m-%d', time.gmtime())}.", ""]
    (HERE / "seed_spread_dpm.md").write_text("\n".join(lines))
    print("\n".join(lines))



def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=seed_list, default=[1, 2, 3, 4, 5])
    parser.add_argument("--only", nargs="+", choices=sorted(TESTS), default=list(TESTS))
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args(argv)
    if not args.report_only:
        run(args.only, args.seeds)
    report()


if __name__ == "__main__":
    main()
