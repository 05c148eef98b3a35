"""Seed spread of the random-array DNS checks (tests/test_dns_random_arrays.py, tests/test_dns_duct.py).

Runs the tests' own set-ups for several RSA seeds at phi = 0.2 and writes the per-seed <F>
(seed Eq. 6) with the spread the CI bounds are derived from:

- ``ns8``: 8 spheres (box 5.5a), h_sphere 0.25a, h_bulk 0.5a (the 3-configuration sweep test);
- ``ns48``: 48 spheres (box 10a), h_sphere 0.3a, h_bulk 0.6a (the one-configuration physics test);
- ``duct24``: tests/test_dns_duct.py's short duct (24 spheres, L = 8a, TL = 24a, h_sphere 0.4a).

Records go to ``--work``; a re-run keeps every record already there (``fem_dns.runner`` resume), so
more seeds can be added later and the report rebuilt from the records. Writes
benchmarks/seed_spread_dns.{md,csv}. One rank (a 48-sphere case is ~2 min on one core).

    .venv/bin/python benchmarks/bench_seed_spread_dns.py --set ns8 --seeds 1-10
    .venv/bin/python benchmarks/bench_seed_spread_dns.py --set ns48 --seeds 1-5
"""
from __future__ import annotations

import argparse
import csv
import json
import platform
import time
from pathlib import Path

import numpy as np

from vesuspend.seeds import seed_list

HERE = Path(__file__).resolve().parent
PHI = 0.2
#: The tests' set-ups: spheres and mesh sizes (units of a).
SETS = {"ns8": {"ns": 8, "h_sphere": 0.25, "h_bulk": 0.5},
        "ns48": {"ns": 48, "h_sphere": 0.3, "h_bulk": 0.6},
        # tests/test_dns_duct.py: the seed's duct cut to L = 8a, TL = 24a (24 spheres), h_sphere 0.4a
        "duct24": {"ns": 24, "h_sphere": 0.4, "h_bulk": 0.8}}



def run(name: str, seeds: list[int], work: Path) -> None:
    from fem_dns.case import validate_case
    from fem_dns.runner import run_cases

    s = SETS[name]
    cases = []
    for seed in seeds:
        case = f"{name}_seed{seed}"
        configuration = ({"kind": "duct", "phi": PHI, "seed": seed, "H": 8.0, "L": 8.0, "TL": 24.0}
                         if name.startswith("duct") else
                         {"kind": "random_periodic", "phi": PHI, "ns": s["ns"], "seed": seed})
        raw = {"case": {"name": case},
               "mesh": {"configuration": configuration,
                        "h_sphere": s["h_sphere"], "h_bulk": s["h_bulk"], "out_dir": str(work / "meshes"),
                        "phi": PHI},
               "drive": {"U": 1.0}, "output": {"dir": str(work / name)}}
        cases.append(validate_case(raw, case, work / name))
    run_cases(cases)


def collect(work: Path) -> list[dict]:
    rows = []
    for name in SETS:
        for path in sorted((work / name).glob("*.json")):
            r = json.loads(path.read_text())
            if "result" in r and "mesh" in r:
                rows.append({"set": name, "ns": r["mesh"]["n_spheres"], "seed": r["mesh"]["seed"],
                             "F": r["result"]["F"], "balance": r["result"]["force_balance_rel_diff"],
                             "balance_consistent": r["result"]["force_balance_rel_diff_consistent"],
                             "wall_s": r["wall_s"]["total"]})
    return sorted(rows, key=lambda r: (r["set"], r["seed"]))


def report(work: Path) -> None:
    from closure.laws import get_law

    vdh = float(get_law("van_der_hoef")(PHI))
    rows = collect(work)
    lines = ["# Seed spread of the random-array DNS tests (phi = 0.2)", "",
             "Produced by `benchmarks/bench_seed_spread_dns.py`: the set-ups of "
             "`tests/test_dns_random_arrays.py`, one RSA configuration per seed, 1 rank. "
             f"van der Hoef et al. (2005) at phi = 0.2: {vdh:.4f}.", "",
             "Traction balance: relative gap between the traction-quadrature forces and the momentum balance "
             "(O(h^2)); consistent: the same for the discrete reaction forces (solver tolerance).", "",
             "| set | ns | seed | <F> | / van der Hoef - 1 | traction balance | consistent balance | wall s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['set']} | {r['ns']} | {r['seed']} | {r['F']:.4f} | {r['F'] / vdh - 1:+.2%} | "
                     f"{r['balance']:.2e} | {r['balance_consistent']:.1e} | {r['wall_s']:.0f} |")
    lines += ["", "| set | n seeds | mean <F> | std dev | rel std dev | min | max | mean / vdH - 1 | "
              "traction balance mean +- std dev [max] |", "|---|---|---|---|---|---|---|---|---|"]
    for name in SETS:
        F = np.array([r["F"] for r in rows if r["set"] == name])
        b = np.array([r["balance"] for r in rows if r["set"] == name])
        if F.size > 1:
            lines.append(f"| {name} | {F.size} | {F.mean():.4f} | {F.std(ddof=1):.4f} | "
                         f"{F.std(ddof=1) / F.mean():.2%} | {F.min():.4f} | {F.max():.4f} | {F.mean() / vdh - 1:+.2%} | "
                         f"{b.mean():.2%} +- {b.std(ddof=1):.2%} [{b.max():.2%}] |")
    lines += ["", "The short duct (24 spheres in L = 8a of TL = 24a) has no published counterpart: its <F> is shown "
              "against van der Hoef for scale only; its test asserts the momentum balance."]
    lines += ["", f"Machine: {platform.machine()}, {platform.node()}, CPython {platform.python_version()}, "
              f"shared with other jobs (wall times are upper bounds); {time.strftime('%Y-%m-%d', time.gmtime())}.", ""]
    (HERE / "seed_spread_dns.md").write_text("\n".join(lines))
    with open(HERE / "seed_spread_dns.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["set", "ns", "seed", "F", "balance", "balance_consistent", "wall_s"],
                                lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    print("\n".join(lines))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", choices=sorted(SETS), action="append", default=[])
    parser.add_argument("--seeds", type=seed_list, default=[1, 2, 3, 4, 5])
    parser.add_argument("--work", type=Path, default=HERE / "work" / "seed_spread_dns")
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args(argv)
    if not args.report_only:
        for name in args.set:
            run(name, args.seeds, args.work)
    report(args.work)


if __name__ == "__main__":
    main()
