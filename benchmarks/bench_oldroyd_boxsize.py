"""Does K(Wi) / K_N depend on the box size? (issue 18, part 2, first step)

Reads the records of the sweeps fem_dns/cases/oldroyd_boxsize_{ns4,ns12}.toml (h_sphere 0.4) and
oldroyd_boxsize_h03_{ns4,ns12}.toml (h_sphere 0.3), run by benchmarks/run_oldroyd_boxsize.sh into
benchmarks/oldroyd_boxsize/<study>/ (one JSON per case: a Newtonian case and Oldroyd-B Wi = 0.5,
1, 2, beta = 0.5, per random configuration). Writes

- benchmarks/oldroyd_boxsize.csv: one row per configuration and Wi: K_N (Newtonian, same mesh),
  K(Wi), K/K_N, unknowns, Newton and Krylov iterations, the largest eigenvalue of c, the
  consistent force balance, wall time;
- the tables of benchmarks/oldroyd_boxsize.md between the markers ``<!-- boxsize configurations -->``,
  ``<!-- boxsize means -->``, ``<!-- boxsize mesh -->``, ``<!-- boxsize cost -->`` (and their ``<!-- /... -->`` ends): per
  configuration; per box size the mean +- standard error (seed Eq. 7) of K_N and K/K_N, and the
  ratio of the means <K>/<K_N>, with the difference of the two sizes' means in units of the
  combined standard error sqrt(se_small^2 + se_large^2); the configurations run at both meshes;
  the scatter over configurations and what a given standard error of the mean ratio costs.

A configuration whose Wi path stopped early (killed for time, or steady Newton failed) is listed
with what it has and counts in the means of the Wi it reached; every cell gives its nc.

    .venv/bin/python benchmarks/bench_oldroyd_boxsize.py
"""
from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
from fem_dns.records import standard_error  # noqa: E402

RECORDS = HERE / "oldroyd_boxsize"
WIS = (0.5, 1.0, 2.0)
#: the studies: (h_sphere, record folder of the small box, of the large box)
STUDIES = ((0.4, "ns4", "ns12"), (0.3, "h03_ns4", "h03_ns12"))
COLUMNS = ["h_sphere", "ns", "seed", "side_a", "Wi", "K_N", "K", "K_over_K_N", "K_001_over_K_N",
           "unknowns", "unknowns_newtonian", "newton_its", "krylov_its", "krylov_max", "c_max_eig",
           "force_balance_consistent", "wall_s_newtonian", "wall_s_wi", "wall_s_config",
           "peak_rss_mb"]


def configurations(folder: Path) -> dict[int, dict]:
    """``{seed: {"newtonian": record, Wi: record, ...}}`` of one study's folder (any sweep of
    random configurations with a Newtonian case and Oldroyd-B cases per seed)."""
    out: dict[int, dict] = {}
    for path in sorted(folder.glob("*.json")):
        record = json.loads(path.read_text())
        case = record["case"]
        seed = int(case["mesh"]["configuration"]["seed"])
        key = "newtonian" if case["fluid"]["model"] == "newtonian" else float(case["fluid"]["Wi"])
        out.setdefault(seed, {})[key] = record
    return out


def rows_of(h_sphere: float, configs: dict[int, dict], wis=WIS) -> list[dict]:
    """CSV rows of one study (one row per configuration and Wi of ``wis`` that has a record);
    ``wall_s_config`` (s) is NaN unless the configuration reached every Wi of ``wis``."""
    rows = []
    for seed, recs in sorted(configs.items()):
        newt = recs.get("newtonian")
        if newt is None:
            continue
        K_N = newt["result"]["K"]
        wall_config = newt["wall_s"]["total"] + sum(recs[w]["wall_s"]["total"] for w in wis if w in recs)
        for Wi in wis:
            if Wi not in recs:
                continue
            r = recs[Wi]
            path = {p["Wi"]: p for p in r["result"]["viscoelastic"]["records"]}
            rows.append({
                "h_sphere": h_sphere, "ns": newt["mesh"]["n_spheres"], "seed": seed,
                "side_a": round(r["mesh"]["V_box"] ** (1 / 3), 4), "Wi": Wi, "K_N": K_N,
                "K": r["result"]["K"], "K_over_K_N": r["result"]["K"] / K_N,
                "K_001_over_K_N": path[0.01]["F"] / K_N,  # a path record's "F" is its K
                "unknowns": r["solver"]["global_size"], "unknowns_newtonian": newt["solver"]["global_size"],
                "newton_its": path[Wi]["newton_iterations"], "krylov_its": sum(path[Wi]["ksp_iterations"]),
                "krylov_max": max(path[Wi]["ksp_iterations"]),
                "c_max_eig": path[Wi]["conformation"]["c_max_eigenvalue"],
                "force_balance_consistent": r["result"]["force_balance_rel_diff_consistent"],
                "wall_s_newtonian": newt["wall_s"]["total"], "wall_s_wi": path[Wi]["wall_time_s"],
                "wall_s_case": r["wall_s"]["total"],
                "wall_s_config": wall_config if all(w in recs for w in wis) else float("nan"),
                "peak_rss_mb": r.get("peak_memory_mb", float("nan"))})
    return rows


def by_seed(rows: list[dict]) -> dict[int, dict[float, dict]]:
    """``{seed: {Wi: row}}`` of ``rows``."""
    out: dict[int, dict[float, dict]] = {}
    for row in rows:
        out.setdefault(row["seed"], {})[row["Wi"]] = row
    return out


def _fmt(x, digits=4):
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def configuration_table(rows: list[dict], wis=WIS, c_wi: float = 2.0) -> str:
    """Markdown table, one line per (h_sphere, ns, seed) of ``rows``: K_N, K(Wi) and K/K_N at each
    Wi of ``wis``, Newton iterations per Wi, the largest Krylov count, the largest eigenvalue of
    the conformation at Wi ``c_wi``, the worst force balance, the configuration's wall time (s)
    and peak RSS."""
    lines = ["| h_sphere | ns | side / a | seed | unknowns (O-B / Stokes) | K_N | K(0.01)/K_N | "
             + " | ".join(f"K({w:g}) | K/K_N ({w:g})" for w in wis)
             + f" | Newton its ({'/'.join(f'{w:g}' for w in wis)}) | max Krylov its | max eig c (Wi {c_wi:g})"
             + " | force balance | wall s / config | peak RSS GB |",
             "|---" * (7 + 2 * len(wis) + 6) + "|"]
    by_key: dict[tuple, dict[float, dict]] = {}
    for row in rows:
        by_key.setdefault((row["h_sphere"], row["ns"], row["seed"]), {})[row["Wi"]] = row
    for (h, ns, seed), recs in sorted(by_key.items(), key=lambda kv: (-kv[0][0], kv[0][1], kv[0][2])):
        first = next(iter(recs.values()))
        cells = [f"{h:g}", str(ns), f"{first['side_a']:.2f}", str(seed),
                 f"{first['unknowns']:,} / {first['unknowns_newtonian']:,}", _fmt(first["K_N"]),
                 _fmt(first["K_001_over_K_N"])]
        for w in wis:
            r = recs.get(w)
            cells += [_fmt(r["K"]) if r else "-", _fmt(r["K_over_K_N"]) if r else "-"]
        cells += ["/".join(str(recs[w]["newton_its"]) if w in recs else "-" for w in wis),
                  str(max(r["krylov_max"] for r in recs.values())),
                  f"{recs[c_wi]['c_max_eig']:.0f}" if c_wi in recs else "-",
                  f"{max(r['force_balance_consistent'] for r in recs.values()):.1e}",
                  _fmt(first["wall_s_config"], 0),
                  f"{max(r['peak_rss_mb'] for r in recs.values()) / 1024:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ratio_of_means(K, K_N) -> tuple[float, float]:
    """<K> / <K_N> over paired configurations and its standard error to first order (delta
    method, with the covariance of K and K_N over the configurations)."""
    K, K_N = np.asarray(K, float), np.asarray(K_N, float)
    nc = len(K)
    r = K.mean() / K_N.mean()
    if nc < 2:
        return float(r), float("nan")
    cov = np.cov(K, K_N) / nc            # covariance of the two means
    var = r ** 2 * (cov[0, 0] / K.mean() ** 2 + cov[1, 1] / K_N.mean() ** 2
                    - 2 * cov[0, 1] / (K.mean() * K_N.mean()))
    return float(r), float(np.sqrt(max(var, 0.0)))


def means_table(all_rows: list[dict]) -> str:
    """Per study and size: nc, mean +- s.e. of K_N and K/K_N; then the difference in sigmas."""
    lines = ["| h_sphere | ns | configurations (seeds) | K_N (nc) | " + " | ".join(f"K/K_N (Wi {w:g}) (nc)" for w in WIS) + " |",
             "|---" * (4 + len(WIS)) + "|"]
    diffs = ["| h_sphere | quantity | ns large - ns small | combined s.e. | difference / s.e. | relative difference |",
             "|---|---|---|---|---|---|"]
    for h, small, large in STUDIES:
        stats = {}
        for name in (small, large):
            configs = by_seed([r for r in all_rows if r["h_sphere"] == h and r["study"] == name])
            if not configs:
                continue
            ns = next(iter(next(iter(configs.values())).values()))["ns"]
            # each Wi over the configurations that reached it (a Wi path stopped early keeps its lower Wi)
            at = {w: [v[w] for v in configs.values() if w in v] for w in WIS}
            st = {"K_N": (float(np.mean([next(iter(v.values()))["K_N"] for v in configs.values()])),
                          standard_error([next(iter(v.values()))["K_N"] for v in configs.values()]), len(configs))}
            for w in WIS:
                x = [r["K_over_K_N"] for r in at[w]]
                st[w] = (float(np.mean(x)), standard_error(x), len(x))
                st["of means", w] = (*ratio_of_means([r["K"] for r in at[w]], [r["K_N"] for r in at[w]]), len(x))
            stats[name] = (ns, st)
            seeds = sorted(configs)
            lines.append(f"| {h:g} | {ns} | {len(seeds)} ({', '.join(map(str, seeds))}) | "
                         + " | ".join(f"{st[k][0]:.4f} +- {_fmt(st[k][1])} ({st[k][2]})" for k in ("K_N", *WIS)) + " |")
            lines.append(f"| {h:g} | {ns} | ratio of the means, <K(Wi)> / <K_N> | - | "
                         + " | ".join(f"{st['of means', w][0]:.4f} +- {_fmt(st['of means', w][1])} ({st['of means', w][2]})"
                                      for w in WIS) + " |")
        if small in stats and large in stats:
            a, b = stats[small][1], stats[large][1]
            for k in ("K_N", *WIS, *(("of means", w) for w in WIS)):
                d = b[k][0] - a[k][0]
                se = math.hypot(a[k][1], b[k][1])
                label = ("K_N" if k == "K_N" else f"<K>/<K_N> (Wi {k[1]:g})" if isinstance(k, tuple)
                         else f"K/K_N (Wi {k:g})")
                diffs.append(f"| {h:g} | {label} | {d:+.4f} | {_fmt(se)} | {d / se:+.2f} | {d / a[k][0]:+.2%} |")
    return "\n".join(lines) + "\n\n" + "\n".join(diffs)


def mesh_table(all_rows: list[dict]) -> str:
    """The same configurations at the two meshes (h_sphere 0.4 and 0.3), per box size: K_N and
    K/K_N at each, and the change of the ratio."""
    lines = ["| ns | seed | K_N (h 0.4 / 0.3) | " + " | ".join(f"K/K_N Wi {w:g} (h 0.4 / 0.3, change)" for w in WIS) + " |",
             "|---" * (3 + len(WIS)) + "|"]
    by = {}
    for r in all_rows:
        by.setdefault((r["ns"], r["seed"]), {}).setdefault(r["h_sphere"], {})[r["Wi"]] = r
    for (ns, seed), meshes in sorted(by.items()):
        if not (0.4 in meshes and 0.3 in meshes) or not all(w in meshes[h] for h in (0.4, 0.3) for w in WIS):
            continue
        c, f = meshes[0.4], meshes[0.3]
        lines.append(f"| {ns} | {seed} | {c[WIS[0]]['K_N']:.4f} / {f[WIS[0]]['K_N']:.4f} | "
                     + " | ".join(f"{c[w]['K_over_K_N']:.4f} / {f[w]['K_over_K_N']:.4f}, "
                                  f"{f[w]['K_over_K_N'] - c[w]['K_over_K_N']:+.4f}" for w in WIS) + " |")
    return "\n".join(lines)


def cost_table(all_rows: list[dict], se_target: float = 0.005) -> str:
    """Per study and size: the standard deviation of K/K_N over configurations, the mean wall time
    of a whole configuration, and the configurations and core-hours a standard error of
    ``se_target`` in the mean ratio would take (nc = (sd / se_target)^2)."""
    lines = ["| h_sphere | ns | wall s / configuration (nc) | "
             + " | ".join(f"Wi {w:g}: sd of K/K_N, nc and core-h for s.e. {se_target:g}" for w in WIS) + " |",
             "|---" * (3 + len(WIS)) + "|"]
    for h, *names in STUDIES:
        for name in names:
            configs = by_seed([r for r in all_rows if r["h_sphere"] == h and r["study"] == name])
            walls = [v[WIS[-1]]["wall_s_config"] for v in configs.values()
                     if WIS[-1] in v and not math.isnan(v[WIS[-1]]["wall_s_config"])]
            if len(configs) < 3 or not walls:   # a standard deviation of two says little
                continue
            wall = float(np.mean(walls))
            cells = []
            for w in WIS:
                x = [v[w]["K_over_K_N"] for v in configs.values() if w in v]
                sd = float(np.std(x, ddof=1))
                nc = (sd / se_target) ** 2
                cells.append(f"{sd:.4f}, {nc:.0f}, {nc * wall / 3600:.1f}")
            ns = next(iter(next(iter(configs.values())).values()))["ns"]
            lines.append(f"| {h:g} | {ns} | {wall:.0f} ({len(walls)}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def replace_section(text: str, name: str, body: str) -> str:
    begin, end = f"<!-- {name} -->", f"<!-- /{name} -->"
    if begin not in text:
        return text
    return text[:text.index(begin) + len(begin)] + "\n" + body + "\n" + text[text.index(end):]


def main() -> int:
    all_rows = []
    for h, small, large in STUDIES:
        for name in (small, large):
            folder = RECORDS / name
            if folder.is_dir():
                all_rows += [{**r, "study": name} for r in rows_of(h, configurations(folder))]
    with open(HERE / "oldroyd_boxsize.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, lineterminator="\n", extrasaction="ignore")
        writer.writeheader()
        for row in all_rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    md = HERE / "oldroyd_boxsize.md"
    if md.exists():
        text = replace_section(md.read_text(), "boxsize configurations", configuration_table(all_rows))
        text = replace_section(text, "boxsize means", means_table(all_rows))
        text = replace_section(text, "boxsize mesh", mesh_table(all_rows))
        md.write_text(replace_section(text, "boxsize cost", cost_table(all_rows)))
    print(configuration_table(all_rows))
    print()
    print(means_table(all_rows))
    print()
    print(mesh_table(all_rows))
    print()
    print(cost_table(all_rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
