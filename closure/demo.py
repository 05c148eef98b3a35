"""Demo of the closure stage on the seed's published DNS means (what ``make demo`` runs for now).

    python -m closure.demo --out results/closure [--reference DIR]

Fits Eq. 15 and two richer forms to the 30 published means (seed Table 1 without the wall-region
variant, plus Table 2), prints the fit table, exports the published closure and the richer one
(CSV grid + JSON for dpm/), draws Figs. 2 and 5, and prints where each output is.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from vesuspend import DATA
from vesuspend.provenance import atomic_write_json, provenance

from .cli import exit_status
from .export import export
from .fit import fit_law, format_fit_table
from .plot import plot_newtonian, plot_oldroyd_b
from .study import fit_study, format_study, study_as_dict
from .table import read_drag_table, seed_fit_table

RICHER = ["seed_eq15_cross", "seed_eq15_wi_exponent"]
PHI_GRID = np.linspace(0.01, 0.2, 20)
WI_GRID = np.linspace(0.0, 4.0, 17)


def run(out: Path, reference: Path = DATA) -> dict:
    """Run the demo into ``out``; returns {output name: path}."""
    start = time.perf_counter()
    table = seed_fit_table(reference)
    wall_variant = read_drag_table(reference / "seed_table1_newtonian.csv")
    wall_variant = wall_variant.select(wall_variant.extra["wall_region"] == "included",
                                       "seed Table 1, centroids allowed near the walls")
    study = fit_study(table, "seed_eq15", richer=RICHER)
    weighted = fit_law(table, "seed_eq15", weighted=True)
    print(format_study(study), end="\n\n")
    print(format_fit_table([("seed_eq15, LM fit (weighted 1/std_err)", weighted.coefficients,
                             weighted.std_errors, weighted.goodness)]))
    outputs = {"fit record": out / "fit.json"}
    atomic_write_json(outputs["fit record"], {**study_as_dict(study), "weighted_fit": weighted.as_dict(),
                                              "provenance": provenance(command="python -m closure.demo",
                                                                       reference=str(reference),
                                                                       solver="scipy least_squares(method='lm')",
                                                                       wall_time_s=time.perf_counter() - start)})
    cross = study["richer"][0].fit
    for name, law, coefficients, fitted_to in (
            ("closure", "seed_eq15", None, "published by the seed (150 runs)"),
            ("closure_cross", cross.law, cross.coefficients, f"LM fit to {table.label}")):
        summary = export(law, coefficients, PHI_GRID, WI_GRID, out / f"{name}_grid.csv", out / f"{name}.json",
                         extra_provenance={"coefficients_from": fitted_to})
        outputs[f"{name} grid CSV"], outputs[f"{name} JSON (dpm/)"] = Path(summary["csv"]), Path(summary["json"])
    published = ("seed Eq. 15, published k1, k2", "seed_eq15", {})
    outputs["Fig. 2"] = plot_newtonian([table, wall_variant], out / "fig2_newtonian.png", published)
    outputs["Fig. 5"] = plot_oldroyd_b(table, out / "fig5_oldroyd_b.png", published,
                                       (f"{cross.law}, LM fit", cross.law, cross.coefficients))
    print("\noutputs:")
    for name, path in outputs.items():
        print(f"  {name:<28} {path}")
    return outputs


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m closure.demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/closure"), help="output folder")
    parser.add_argument("--reference", type=Path, default=DATA,
                        help="folder with seed_table1_newtonian.csv and seed_table2_oldroydb.csv "
                             "(default: the copies shipped in vesuspend/data)")
    args = parser.parse_args(argv)
    return exit_status(run, args.out, args.reference)


if __name__ == "__main__":
    sys.exit(main())
