"""Newtonian drag of random sphere arrays (seed Table 1, Fig. 2): runs series of DNS cases and
reports <F>(phi) against van der Hoef et al. (2005, Eq. 12) and the seed's Table 1.

A series is a way of building the arrays (``SERIES``): periodic cubes of ns spheres, the seed's
8a x 8a x 40a section made periodic, or the seed's inflow/outflow duct. Each case is one
configuration (one RSA seed) at one phi, run in this process through ``fem_dns.runner``; records
go to ``--work`` and a re-run keeps every record already there (resume after a kill), so the
report can be rebuilt from the records alone (``--report-only``).

Writes benchmarks/dns_random_arrays.{md,csv} and benchmarks/dns_random_arrays_fig/fig2_newtonian.png
(and dns_random_arrays_table.csv, the closure table of the main series ``seed_ns``: the seed's ns
at each phi in a periodic cube of the seed's volume, 40a x 8a x 8a, side 13.7a).

Run, one series at a time (hours for the full set on 2 cores):
    .venv/bin/python benchmarks/bench_dns_random_arrays.py --series seed_ns --seeds 1-5
    .venv/bin/python benchmarks/bench_dns_random_arrays.py --report-only
"""
from __future__ import annotations

import argparse
import csv
import json
import platform
from pathlib import Path

import numpy as np

from closure.laws import get_law
from vesuspend import DATA
from vesuspend.seeds import seed_list

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
REFERENCE = DATA / "seed_table1_newtonian.csv"

#: The seed's Table 1 sphere counts (8a x 8a x 40a section).
SEED_NS = {0.04: 24, 0.08: 49, 0.12: 73, 0.16: 98, 0.2: 122}
#: How each series builds a configuration at (phi, seed): the [mesh.configuration] table.
SERIES = {
    "ns24": lambda phi, seed, gap: {"kind": "random_periodic", "phi": phi, "ns": 24, "seed": seed, "gap": gap},
    "ns48": lambda phi, seed, gap: {"kind": "random_periodic", "phi": phi, "ns": 48, "seed": seed, "gap": gap},
    # periodic cubes holding the seed's Table 1 sphere counts (box side 13.6a-13.7a)
    "seed_ns": lambda phi, seed, gap: {"kind": "random_periodic", "phi": phi, "ns": SEED_NS[round(phi, 2)],
                                       "seed": seed, "gap": gap},
    # the seed's particle section (8a x 8a x 40a, ns chosen for phi as the seed did), made periodic
    "box8x8x40": lambda phi, seed, gap: {"kind": "random_periodic", "phi": phi, "box": [40.0, 8.0, 8.0],
                                         "seed": seed, "gap": gap},
    # the seed's duct (Fig. 1): inflow U, free outlet, periodic lateral faces, spheres in 40a of 120a
    "duct": lambda phi, seed, gap: {"kind": "duct", "phi": phi, "seed": seed, "H": 8.0, "L": 40.0,
                                    "TL": 120.0, "gap": gap},
}
#: The series whose table goes to dns_random_arrays_table.csv (closure/ format).
MAIN_SERIES = "seed_ns"
SERIES_TEXT = {
    "seed_ns": "periodic cube holding the seed's ns (Table 1)",
    "ns24": "periodic cube, ns = 24",
    "ns48": "periodic cube, ns = 48",
    "box8x8x40": "periodic 40a x 8a x 8a box (the seed's section and ns)",
    "duct": "the seed's duct, TL = 120a, L = 40a, walls included",
}


def _num(x, fmt):
    return "-" if not np.isfinite(x) else format(x, fmt)


def seed_table1():
    with open(REFERENCE) as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    return {(round(float(r["phi"]), 3), r["wall_region"]): (float(r["F"]), float(r["F"]) * float(r["rel_std_err"]),
                                                           int(r["ns"])) for r in rows}


def series_name(series: str, gap: float, h_sphere: float, h_bulk: float) -> str:
    """The series label: its name, and any setting that differs from the defaults."""
    name = series
    if gap != 0.05:
        name += f"_gap{gap:g}"
    if (h_sphere, h_bulk) != (0.3, 0.6):
        name += f"_h{h_sphere:g}-{h_bulk:g}"
    return name


def run_series(args) -> None:
    from fem_dns.case import validate_case
    from fem_dns.runner import run_cases

    label = series_name(args.series, args.gap, args.h_sphere, args.h_bulk)
    work = args.work / label
    cases = []
    for seed in args.seeds:  # seed-major: an interrupted run leaves every phi with similar nc
        for phi in args.phi:
            name = f"{label}_phi{phi:g}_seed{seed}"
            raw = {"case": {"name": name, "description": SERIES_TEXT[args.series]},
                   "mesh": {"h_sphere": args.h_sphere, "h_bulk": args.h_bulk, "out_dir": str(args.work / "meshes"),
                            "configuration": SERIES[args.series](phi, seed, args.gap)},
                   "drive": {"U": 1.0}, "output": {"dir": str(work)}}
            cases.append(validate_case(raw, name, work))
    run_cases(cases)


def collect(work: Path) -> dict[str, list[dict]]:
    """Every record under ``work``, by series label."""
    out: dict[str, list[dict]] = {}
    for path in sorted(work.glob("*/*.json")):
        record = json.loads(path.read_text())
        if "result" in record and "mesh" in record:
            out.setdefault(path.parent.name, []).append(record)
    return out


def _box_min(record: dict) -> float:
    """The smallest side of the box (periodic cube, or the duct's cross-section), units of a."""
    meta = json.loads(Path(record["mesh"]["path"]).with_suffix(".json").read_text())
    return float(min(np.subtract(meta["box_max"], meta["box_min"])))


def summarise(records: list[dict]) -> list[dict]:
    """Rows per nominal phi: mean <F>, Eq. 7 standard error, nc, ns, mean wall time, dofs."""
    groups: dict[float, list[dict]] = {}
    for r in records:
        groups.setdefault(round(r["case"]["mesh"]["configuration"]["phi"], 3), []).append(r)
    rows = []
    for phi, rs in sorted(groups.items()):
        F = np.array([r["result"]["F"] for r in rs])
        nc = len(F)
        rows.append({"phi": phi, "nc": nc, "ns": int(np.mean([r["mesh"]["n_spheres"] for r in rs])),
                     "F": float(F.mean()), "std_err": float(F.std(ddof=1) / np.sqrt(nc)) if nc > 1 else float("nan"),
                     "std_dev": float(F.std(ddof=1)) if nc > 1 else float("nan"),
                     "wall_s": float(np.mean([r["wall_s"]["total"] for r in rs])),
                     "dofs": int(np.mean([r["solver"]["global_size"] for r in rs])),
                     # the smallest box side (periodic cube or the duct's cross-section), units of a
                     "box_min": _box_min(rs[0]),
                     "balance": float(np.mean([r["result"].get("force_balance_rel_diff", np.nan) for r in rs])),
                     "seeds": sorted(r["mesh"]["seed"] for r in rs)})
    return rows


def report(work: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from vesuspend.provenance import provenance

    by_series = collect(work)
    seed = seed_table1()
    lines = ["# fem_dns: Newtonian drag of random sphere arrays, phi = 0.04-0.2 (seed Table 1, Fig. 2)", "",
             "Produced by `benchmarks/bench_dns_random_arrays.py` from the records in its work directory. "
             "Curved P2/P1 Taylor-Hood, MINRES + fieldsplit/hypre, h_sphere 0.3a and h_bulk 0.6a unless the "
             "series name says otherwise (mesh-converged to 0.6% at phi = 0.2, benchmarks/dns_stokes.md); "
             "random sequential addition with a minimum surface gap of 0.05a unless the name says `gap`. "
             "<F> = (1 - phi) <F_t,i> / (6 pi eta a U), U superficial (DESIGN.md section 2); std err by seed Eq. 7; "
             "z = (ours - reference) / combined standard error. 1 rank, machine shared with other jobs "
             "(wall times are upper bounds).", ""]
    csv_rows = []
    for label, records in sorted(by_series.items()):
        base = label.split("_gap")[0].split("_h")[0]
        lines += [f"## {label}: {SERIES_TEXT.get(base, label)}", "",
                  "| phi | ns | box side / a | nc | <F> | std err | std dev | seed Table 1 | z vs seed | van der Hoef "
                  "| ours / vdH | Koch & Sangani | ours / K&S | traction balance | dofs | wall s per config |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for row in summarise(records):
            ref = seed.get((row["phi"], "included" if base == "duct" and (row["phi"], "included") in seed
                            else "excluded"))
            vdh = float(get_law("van_der_hoef")(row["phi"]))
            z = (row["F"] - ref[0]) / np.hypot(row["std_err"], ref[1]) if ref and row["nc"] > 1 else float("nan")
            ref_text = f"{ref[0]:.3f} +- {ref[1]:.3f} (ns {ref[2]})" if ref else "-"
            ks = float(get_law("koch_sangani")(row["phi"]))
            lines.append(f"| {row['phi']:g} | {row['ns']} | {row['box_min']:.1f} | {row['nc']} | {row['F']:.3f} | "
                         f"{_num(row['std_err'], '.3f')} | {_num(row['std_dev'], '.3f')} | {ref_text} | "
                         f"{_num(z, '+.2f')} | {vdh:.3f} | {row['F'] / vdh:.3f} | {ks:.3f} | {row['F'] / ks:.3f} | "
                         f"{row['balance']:.1e} | {row['dofs']} | {row['wall_s']:.0f} |")
            csv_rows.append({"series": label, **{k: v for k, v in row.items() if k != "seeds"},
                             "seeds": " ".join(map(str, row["seeds"])), "seed_F": ref[0] if ref else "",
                             "seed_std_err": ref[1] if ref else "", "van_der_hoef": vdh})
        lines.append("")
    prov = provenance(stage="benchmark", parameters={"work": str(work)})
    lines += ["## Machine and provenance", "", f"- machine: {platform.machine()}, {platform.node()}, "
              f"CPython {platform.python_version()}", f"- version: {prov.get('version')}",
              f"- created_utc: {prov.get('created_utc')}", ""]
    (HERE / "dns_random_arrays.md").write_text("\n".join(lines) + "\n")
    if csv_rows:
        with open(HERE / "dns_random_arrays.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(csv_rows[0]), lineterminator="\n")
            writer.writeheader()
            writer.writerows(csv_rows)
    main_rows = [r for r in csv_rows if r["series"] == MAIN_SERIES]
    if main_rows:  # the closure table format (closure/table.py) of the main series
        with open(HERE / "dns_random_arrays_table.csv", "w", newline="") as fh:
            fh.write(f"# fem_dns closure table: random periodic arrays, series {MAIN_SERIES} "
                     f"({SERIES_TEXT[MAIN_SERIES]}), h_sphere = 0.3a; <F> (seed Eq. 6) "
                     "mean over nc configurations, std_err by seed Eq. 7\nphi,Wi,F,std_err,rel_std_err,nc,beta\n")
            for r in main_rows:
                fh.write(f"{r['phi']:g},0,{r['F']:.6g},{r['std_err']:.6g},{r['std_err'] / r['F']:.6g},{r['nc']},1\n")

    fig, ax = plt.subplots(figsize=(6, 4.2))
    phi = np.linspace(0.01, 0.22, 100)
    ax.plot(phi, get_law("van_der_hoef")(phi), "k-", label="van der Hoef et al. (2005), Eq. 12")
    ax.plot(phi, get_law("koch_sangani")(phi), "k--", label="Koch & Sangani (1999), Eq. 11")
    excl = sorted((k[0], v) for k, v in seed.items() if k[1] == "excluded")
    ax.errorbar([p for p, _ in excl], [v[0] for _, v in excl], yerr=[v[1] for _, v in excl], fmt="s", mfc="none",
                color="k", capsize=3, label="seed Table 1 (duct, walls excluded)")
    for i, label in enumerate(sorted(by_series)):
        rows = [r for r in csv_rows if r["series"] == label]
        ax.errorbar([r["phi"] + 0.002 * (i + 1) for r in rows], [r["F"] for r in rows],
                    yerr=[0.0 if r["nc"] < 2 else r["std_err"] for r in rows], fmt="o", capsize=3,
                    label=f"fem_dns {label}")
    ax.set_xlabel(r"$\phi$")
    ax.set_ylabel(r"$\langle F \rangle$")
    ax.legend(fontsize=8)
    ax.set_title("Newtonian random arrays (seed Fig. 2)")
    fig.tight_layout()
    (HERE / "dns_random_arrays_fig").mkdir(exist_ok=True)
    fig.savefig(HERE / "dns_random_arrays_fig" / "fig2_newtonian.png", dpi=130)
    print(f"wrote {HERE / 'dns_random_arrays.md'}")



def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--series", choices=sorted(SERIES), default="ns24")
    parser.add_argument("--phi", type=float, nargs="+", default=[0.04, 0.08, 0.12, 0.16, 0.2])
    parser.add_argument("--seeds", type=seed_list, default=[1, 2, 3], help="e.g. 1-8, 4 or 4-8,2,3")
    parser.add_argument("--gap", type=float, default=0.05, help="minimum surface gap of the RSA, units of a")
    parser.add_argument("--h-sphere", type=float, default=0.3)
    parser.add_argument("--h-bulk", type=float, default=0.6)
    parser.add_argument("--work", type=Path, default=HERE / "work" / "dns_random")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args(argv)
    if not args.report_only:
        run_series(args)
    report(args.work)


if __name__ == "__main__":
    main()
