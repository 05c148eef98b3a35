"""The Table 2 campaign (issue 18, part 2): <F>(phi, Wi) = (K/K_N of small cells) x <F>_N.

Reads the records of the sweeps fem_dns/cases/oldroyd_table2_{,h03_,h022_,h016_}phi{020,012,004}.toml,
run by benchmarks/run_oldroyd_table2.sh into benchmarks/oldroyd_table2/<study>/ (one JSON per
case: the Newtonian case and Oldroyd-B Wi = 0.5, 1, 2, 3, 4, beta = 0.5, per random periodic
configuration of ns = 4 spheres), and the project's Newtonian nc = 5 <F>_N of the seed's box
(benchmarks/dns_random_arrays_table.csv) and the seed's Table 2
(vesuspend/data/seed_table2_oldroydb.csv). Writes

- benchmarks/oldroyd_table2_configurations.csv: one row per configuration, mesh and Wi (the
  columns of bench_oldroyd_boxsize.py, plus phi);
- benchmarks/oldroyd_table2.csv: the closure table that ``drag-closure fit --table`` reads, h_sphere
  0.4: the Newtonian rows (Wi 0) of dns_random_arrays_table.csv, and per phi and Wi
  F = r x <F>_N with r the mean of K/K_N over the configurations (seed Eq. 7 standard error
  s_r) and std_err = F sqrt((s_r / r)^2 + (s_N / <F>_N)^2); nc is the ratio's;
- benchmarks/oldroyd_table2_corrected.csv: the same with the mesh correction c applied,
  F_c = c F, std_err_c = F_c sqrt((std_err / F)^2 + (u_c / c)^2) (below);
- benchmarks/oldroyd_table2_fit.json: the fit record of seed Eq. 15 (and the richer forms) on
  the corrected table, as ``drag-closure fit --out`` writes it;
- benchmarks/oldroyd_table2_closure.json / .csv: that Eq. 15 fit exported as ``drag-closure
  export`` does (:func:`closure.export.export`), its provenance marking it provisional;
- benchmarks/oldroyd_table2_fig5.png: the seed's Fig. 5 redrawn from this table, the seed's
  Table 2 beside it (:func:`plot_fig5`);
- the tables of benchmarks/oldroyd_table2.md between ``<!-- table2 NAME -->`` and
  ``<!-- /table2 NAME -->``, NAME = configurations, ratios, mesh, seed spread, comparison, cost, fit.

Mesh correction, per phi and Wi, from seed 1 run on every mesh: c = r1(finest) / r1(h 0.4), with
r1 = K/K_N of seed 1 and "finest" the finest mesh that reached that Wi. The meshes are not in
the asymptotic range (issue 5: the changes between successive meshes grow, and are not of one
sign), so no order is fitted and nothing is extrapolated: the uncertainty u_c is the largest
change of r1 between successive meshes, over r1(h 0.4). With two meshes that is |c - 1|: the
correction is known only to its own size. A (phi, Wi) whose seed 1 has no finer record gets no
corrected row.

A configuration whose Wi path stopped early (time limit, or steady Newton failed) counts in the
means of the Wi it reached; every cell gives its nc.

    .venv/bin/python benchmarks/bench_oldroyd_table2.py
"""
from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))
from bench_oldroyd_boxsize import (COLUMNS as BOXSIZE_COLUMNS, _fmt, by_seed,  # noqa: E402
                                   configuration_table, configurations, replace_section, rows_of)
from closure.export import export  # noqa: E402
from closure.laws import LAWS  # noqa: E402
from closure.plot import _errorbar, _save, plt  # noqa: E402  (matplotlib on Agg)
from closure.study import fit_study, study_as_dict  # noqa: E402
from closure.table import read_drag_table, seed_fit_table  # noqa: E402
from vesuspend.provenance import atomic_write_json, provenance  # noqa: E402
from fem_dns.records import standard_error  # noqa: E402

RECORDS = HERE / "oldroyd_table2"
WIS = (0.5, 1.0, 2.0, 3.0, 4.0)
#: phi and the tag of its record folders
PHIS = ((0.04, "phi004"), (0.12, "phi012"), (0.2, "phi020"))
#: meshes (h_sphere) and the prefix of their record folders; the first is the table's mesh
MESHES = ((0.4, ""), (0.3, "h03_"), (0.22, "h022_"), (0.16, "h016_"))
BOXSIZE = HERE / "oldroyd_boxsize"
NEWTONIAN = HERE / "dns_random_arrays_table.csv"
SEED_TABLE2 = HERE.parent / "vesuspend" / "data" / "seed_table2_oldroydb.csv"
COLUMNS = ["phi", *BOXSIZE_COLUMNS]
TABLE_COLUMNS = ["phi", "Wi", "F", "std_err", "rel_std_err", "nc", "beta", "mean_ratio",
                 "ratio_std_err", "F_N", "F_N_std_err"]
CORRECTED_COLUMNS = [*TABLE_COLUMNS, "mesh_correction", "mesh_correction_unc", "finest_h_sphere"]


def all_rows() -> list[dict]:
    """Per-configuration rows of every study found (phi, h_sphere, seed, Wi, K_N, K, K/K_N, ...)."""
    rows = []
    for phi, tag in PHIS:
        for h, prefix in MESHES:
            folder = RECORDS / f"{prefix}{tag}"
            if folder.is_dir():
                rows += [{**r, "phi": phi} for r in rows_of(h, configurations(folder), WIS)]
    return rows


def _by_phi(table) -> dict[tuple[float, float], tuple[float, float]]:
    """``{(phi rounded to 1e-3, Wi): (F, std_err)}`` of a DragTable."""
    return {(round(float(p), 3), float(w)): (float(f), float(s))
            for p, w, f, s in zip(table.phi, table.Wi, table.F, table.std_err)}


def mean_ratios(rows: list[dict], h_sphere: float = MESHES[0][0]) -> dict[tuple[float, float], tuple]:
    """``{(phi, Wi): (mean K/K_N, its standard error (seed Eq. 7), nc, seeds)}`` at ``h_sphere``."""
    out = {}
    for phi, _ in PHIS:
        configs = by_seed([r for r in rows if r["phi"] == phi and r["h_sphere"] == h_sphere])
        for w in WIS:
            seeds = sorted(s for s, v in configs.items() if w in v)
            if seeds:
                x = [configs[s][w]["K_over_K_N"] for s in seeds]
                out[phi, w] = (float(np.mean(x)), standard_error(x), len(x), seeds)
    return out


def mesh_corrections(rows: list[dict], seed: int = 1) -> dict[tuple[float, float], dict]:
    """``{(phi, Wi): {"c", "u", "finest", "ratios": {h: K/K_N}}}`` from ``seed`` on every mesh
    (module docstring: c = r(finest) / r(h 0.4), u = the largest change between successive
    meshes over r(h 0.4)). Only (phi, Wi) with a record finer than h 0.4 are returned."""
    out = {}
    coarse = MESHES[0][0]
    for phi, _ in PHIS:
        for w in WIS:
            ratios = {r["h_sphere"]: r["K_over_K_N"] for r in rows
                      if r["phi"] == phi and r["seed"] == seed and r["Wi"] == w}
            hs = sorted(ratios, reverse=True)  # coarse to fine
            if coarse not in ratios or len(hs) < 2:
                continue
            r0 = ratios[coarse]
            changes = [abs(ratios[b] - ratios[a]) for a, b in zip(hs, hs[1:])]
            out[phi, w] = {"c": ratios[hs[-1]] / r0, "u": max(changes) / r0, "finest": hs[-1],
                           "ratios": ratios}
    return out


def closure_rows(ratios: dict, newtonian, corrections: dict | None = None) -> list[dict]:
    """The closure table's rows: Newtonian rows, then F = r <F>_N per (phi, Wi) with nc >= 2
    (a single configuration has no standard error), corrected by ``corrections`` if given
    (only the (phi, Wi) that have one)."""
    rows = [{"phi": p, "Wi": 0.0, "F": f, "std_err": s, "rel_std_err": s / f, "nc": 5, "beta": 1.0}
            for (p, w), (f, s) in sorted(newtonian.items()) if w == 0]
    for (phi, w), (r, s_r, nc, _) in sorted(ratios.items()):
        if nc < 2 or (round(phi, 3), 0.0) not in newtonian:
            continue
        F_N, s_N = newtonian[round(phi, 3), 0.0]
        F = r * F_N
        se = F * math.hypot(s_r / r, s_N / F_N)
        row = {"phi": phi, "Wi": w, "F": F, "std_err": se, "rel_std_err": se / F, "nc": nc,
               "beta": 0.5, "mean_ratio": r, "ratio_std_err": s_r, "F_N": F_N, "F_N_std_err": s_N}
        if corrections is not None:
            if (phi, w) not in corrections:
                continue
            c, u = corrections[phi, w]["c"], corrections[phi, w]["u"]
            Fc = c * F
            sec = Fc * math.hypot(se / F, u / c)
            row.update(F=Fc, std_err=sec, rel_std_err=sec / Fc, mesh_correction=c,
                       mesh_correction_unc=u, finest_h_sphere=corrections[phi, w]["finest"])
        rows.append(row)
    return rows


def write_csv(path: Path, rows: list[dict], columns: list[str], comment: str) -> None:
    with open(path, "w", newline="") as f:
        f.write("".join(f"# {line}\n" for line in comment.splitlines()))
        writer = csv.DictWriter(f, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def configurations_section(rows: list[dict]) -> str:
    parts = []
    for phi, _ in PHIS:
        sub = [r for r in rows if r["phi"] == phi]
        if sub:
            parts.append(f"**phi = {phi:g}**\n\n" + configuration_table(sub, WIS, c_wi=4.0))
    return "\n\n".join(parts)


def ratios_section(ratios: dict) -> str:
    lines = ["| phi | " + " | ".join(f"K/K_N Wi {w:g} (nc)" for w in WIS) + " |", "|---" * (1 + len(WIS)) + "|"]
    for phi, _ in PHIS:
        cells = [f"{ratios[phi, w][0]:.4f} +- {_fmt(ratios[phi, w][1])} ({ratios[phi, w][2]})"
                 if (phi, w) in ratios else "-" for w in WIS]
        lines.append(f"| {phi:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def mesh_section(corrections: dict) -> str:
    hs = [h for h, _ in MESHES]
    lines = ["| phi | Wi | " + " | ".join(f"K/K_N seed 1, h {h:g}" for h in hs)
             + " | correction c = finest / h 0.4 | uncertainty u_c |", "|---" * (4 + len(hs)) + "|"]
    for (phi, w), m in sorted(corrections.items()):
        lines.append(f"| {phi:g} | {w:g} | " + " | ".join(_fmt(m["ratios"].get(h)) for h in hs)
                     + f" | {m['c']:.4f} (h {m['finest']:g}) | {m['u']:.4f} |")
    return "\n".join(lines)


def seed_spread_section() -> str:
    """How representative seed 1's correction is: the box-size study ran phi 0.2, ns 4 seeds 1-3 at
    h_sphere 0.4 and 0.3 to Wi 2 (benchmarks/oldroyd_boxsize/{ns4,h03_ns4}; the same meshes and
    configurations as this campaign's phi 0.2 seeds), so r(h 0.3) / r(h 0.4) per seed there."""
    wis = (0.5, 1.0, 2.0)
    coarse = rows_of(0.4, configurations(BOXSIZE / "ns4"), wis)
    fine = rows_of(0.3, configurations(BOXSIZE / "h03_ns4"), wis)
    r04 = {(r["seed"], r["Wi"]): r["K_over_K_N"] for r in coarse}
    r03 = {(r["seed"], r["Wi"]): r["K_over_K_N"] for r in fine}
    seeds = sorted({s for s, _ in r03})
    lines = ["| seed | " + " | ".join(f"r(0.3) / r(0.4), Wi {w:g}" for w in wis) + " |", "|---" * (1 + len(wis)) + "|"]
    cs = {w: [] for w in wis}
    for seed in seeds:
        cells = []
        for w in wis:
            if (seed, w) in r03 and (seed, w) in r04:
                cs[w].append(r03[seed, w] / r04[seed, w])
                cells.append(f"{cs[w][-1]:.4f}")
            else:
                cells.append("-")
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    lines.append("| mean +- s.d. | " + " | ".join(f"{np.mean(cs[w]):.4f} +- {np.std(cs[w], ddof=1):.4f}"
                                                 if len(cs[w]) > 1 else "-" for w in wis) + " |")
    return "\n".join(lines)


def comparison_section(table: list[dict], corrected: list[dict], seed_table) -> str:
    """Ours against Table 2 per (phi, Wi): the difference in Table 2's standard errors and in the
    combined ones sqrt(se_T2^2 + se_ours^2), uncorrected and corrected."""
    seed = _by_phi(seed_table)
    corr = {(round(r["phi"], 3), r["Wi"]): r for r in corrected}
    lines = ["| phi | Wi | Table 2 <F> +- s.e. | ours (h 0.4) +- s.e. | diff | diff / s.e. T2 | diff / combined s.e. "
             "| ours corrected +- s.e. | diff | diff / s.e. T2 | diff / combined s.e. |", "|---" * 11 + "|"]
    for row in table:
        key = (round(row["phi"], 3), row["Wi"])
        if row["Wi"] == 0 or key not in seed:
            continue
        F2, s2 = seed[key]
        cells = [f"{row['phi']:g}", f"{row['Wi']:g}", f"{F2:.3f} +- {s2:.3f}"]
        for r in (row, corr.get(key)):
            if r is None:
                cells += ["-"] * 4
                continue
            d = r["F"] - F2
            cells += [f"{r['F']:.3f} +- {r['std_err']:.3f}", f"{d:+.3f} ({d / F2:+.1%})", f"{d / s2:+.2f}",
                      f"{d / math.hypot(s2, r['std_err']):+.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def cost_section(rows: list[dict]) -> str:
    """Wall time (s, loaded core) of each configuration's cases (a case's record time: mesh,
    set-up and its Wi steps since the previous case's Wi, so Wi 0.5 includes Wi 0.01) and its
    unknowns."""
    lines = ["| phi | h_sphere | seed | unknowns (O-B) | Newtonian s | " + " | ".join(f"Wi {w:g} s" for w in WIS)
             + " | reached Wi | total s |", "|---" * (7 + len(WIS)) + "|"]
    keys = sorted({(r["phi"], r["h_sphere"], r["seed"]) for r in rows}, key=lambda k: (k[0], -k[1], k[2]))
    for phi, h, seed in keys:
        recs = {r["Wi"]: r for r in rows if (r["phi"], r["h_sphere"], r["seed"]) == (phi, h, seed)}
        first = next(iter(recs.values()))
        total = first["wall_s_newtonian"] + sum(r["wall_s_case"] for r in recs.values())
        lines.append(f"| {phi:g} | {h:g} | {seed} | {first['unknowns']:,} | {first['wall_s_newtonian']:.0f} | "
                     + " | ".join(f"{recs[w]['wall_s_case']:.0f}" if w in recs else "-" for w in WIS)
                     + f" | {max(recs):g} | {total:.0f} |")
    return "\n".join(lines)


#: The seed's published fit of Eq. 15 to its 150 runs (seed section 4): k1, k2, R^2, RMSE, mean error.
SEED_FIT = {"k1": 63.03, "k2": 1.459, "r2": 0.9822, "rmse": 0.1797, "mean_rel_error": 0.057}
FIT_LAW, RICHER = "seed_eq15", ("seed_eq15_cross", "seed_eq15_wi_exponent")
FIT_RECORD = HERE / "oldroyd_table2_fit.json"
CLOSURE_JSON, CLOSURE_CSV = HERE / "oldroyd_table2_closure.json", HERE / "oldroyd_table2_closure.csv"
FIG5 = HERE / "oldroyd_table2_fig5.png"
#: why the export is not dpm's closure (its provenance carries this)
PROVISIONAL = ("provisional: seed Eq. 15 fitted (unweighted LM) to benchmarks/oldroyd_table2_corrected.csv, "
               "nc 3 random ns-4 cells per phi (phi 0.04, 0.12, 0.2) x the nc-5 Newtonian <F>_N, mesh "
               "correction from one configuration per phi and not mesh-converged: the Oldroyd-B rows are "
               "biased low at Wi >= 2 (benchmarks/oldroyd_table2.md); not dpm's default closure")


def fit_studies(tables: dict) -> dict:
    """:func:`closure.study.fit_study` of seed Eq. 15 with the richer forms, per ``{name: DragTable}``."""
    return {name: fit_study(table, FIT_LAW, richer=list(RICHER)) for name, table in tables.items()}


def _coefficient(fit, name: str) -> str:
    value, error = fit.coefficients.get(name), fit.std_errors.get(name)
    if value is None:
        return "-"
    return f"{value:.4g}" + (f" +- {error:.2g}" if error is not None else "")


def fit_section(studies: dict) -> str:
    """The seed's published fit, then per table: Eq. 15 with the seed's coefficients, its LM fit
    and the richer forms (k1, k2, k3 with standard errors, R^2, RMSE, mean and max relative error)."""
    lines = ["| data | law | k1 | k2 | k3 | R^2 | RMSE | mean error | max error |", "|---" * 9 + "|",
             f"| seed's 150 runs (published) | seed_eq15 | {SEED_FIT['k1']} | {SEED_FIT['k2']} | - | "
             f"{SEED_FIT['r2']:.2%} | {SEED_FIT['rmse']} | {SEED_FIT['mean_rel_error']:.1%} | - |"]
    for name, study in studies.items():
        n = len(study["table"])
        d = study["defaults"]
        lines.append(f"| {name} ({n} points) | seed_eq15, seed's coefficients | {SEED_FIT['k1']} | {SEED_FIT['k2']} "
                     f"| - | {d.r2:.2%} | {d.rmse:.4f} | {d.mean_rel_error:.2%} | {d.max_rel_error:.2%} |")
        for label, fit in [("seed_eq15, LM fit", study["fit"])] + [(f.fit.law, f.fit) for f in study["richer"]]:
            g = fit.goodness
            lines.append(f"| {name} | {label} | {_coefficient(fit, 'k1')} | {_coefficient(fit, 'k2')} | "
                         f"{_coefficient(fit, 'k3')} | {g.r2:.2%} | {g.rmse:.4f} | {g.mean_rel_error:.2%} | "
                         f"{g.max_rel_error:.2%} |")
    return "\n".join(lines)


def write_fit_and_export(study: dict, table_path: Path) -> dict:
    """The fit record (as ``drag-closure fit --out``) and the export of its Eq. 15 coefficients
    (as ``drag-closure export --from-fit``, on the default grid phi 0.01-0.2 x Wi 0-4), with
    :data:`PROVISIONAL` in both provenance records. Returns :func:`closure.export.export`'s summary."""
    rel = str(table_path.relative_to(HERE.parent))
    atomic_write_json(FIT_RECORD, {**study_as_dict(study), "provenance": provenance(
        command="benchmarks/bench_oldroyd_table2.py (drag-closure fit)", tables=[rel], law=FIT_LAW,
        richer=list(RICHER), weighted=False, solver="scipy.optimize.least_squares(method='lm')",
        status=PROVISIONAL)})
    return export(FIT_LAW, study["fit"].coefficients, np.linspace(0.01, 0.2, 20), np.linspace(0.0, 4.0, 9),
                  CLOSURE_CSV, CLOSURE_JSON, beta=0.5, policy="error",
                  extra_provenance={"command": "benchmarks/bench_oldroyd_table2.py (drag-closure export)",
                                    "from_fit": str(FIT_RECORD.relative_to(HERE.parent)), "fitted_to": rel,
                                    "status": PROVISIONAL})


def plot_fig5(ours: dict, seed_table, fits: dict, path: Path) -> Path:
    """The seed's Fig. 5 from this campaign, with the seed's Table 2 beside it: (a) <F>(Wi) per
    phi, (b) <F>/F0(Wi) (F0 the single sphere, seed Eq. 14), (c) the inset of (b) at phi 0.2.

    Parameters
    ----------
    ours : dict of str -> DragTable
        This campaign's tables (e.g. h 0.4 and mesh-corrected), drawn filled (the first) and as
        crosses (the rest); Wi 0 rows are the Newtonian <F>_N.
    seed_table : DragTable
        The seed's Tables 1-2 (open squares).
    fits : dict of str -> (law, coefficients)
        Curves at each phi of ``ours``: the first solid, the rest dashed.
    path : path
        PNG to write.
    """
    f0 = LAWS["single_sphere_oldroyd_b"]
    levels = np.unique(np.round(np.concatenate([seed_table.phi] + [t.phi for t in ours.values()]), 6))
    colours = dict(zip(levels, plt.cm.viridis(np.linspace(0.0, 0.9, levels.size))))
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    wi = np.linspace(0.0, 4.0, 200)
    phi_inset = levels[-1]
    for axis, normalise in zip(axes, (False, True, True)):
        inset = axis is axes[2]
        for level in ([phi_inset] if inset else levels):
            colour = colours[level]
            seed_rows = seed_table.select(np.isclose(seed_table.phi, level))
            norm = f0(level, seed_rows.Wi) if normalise else 1.0
            _errorbar(axis, seed_rows.Wi, seed_rows.F / norm, seed_rows.std_err / norm, marker="s", color=colour,
                      markerfacecolor="white", label=(f"seed, phi {level:g}" if not normalise or inset else None))
            for (name, table), marker in zip(ours.items(), ("o", "x", "+")):
                rows = table.select(np.isclose(table.phi, level))
                if not len(rows):
                    continue
                norm = f0(level, rows.Wi) if normalise else 1.0
                _errorbar(axis, rows.Wi + 0.06, rows.F / norm, rows.std_err / norm, marker=marker, color=colour,
                          label=(f"ours {name}, phi {level:g}" if inset or (not normalise and marker == "o") else None))
                if marker != "o":
                    continue
                for (fit_name, (law, coefficients)), line in zip(fits.items(), ("-", "--", ":")):
                    curve = LAWS[law](level, wi, **coefficients)
                    axis.plot(wi, curve / (f0(level, wi) if normalise else 1.0), color=colour, linestyle=line,
                              label=(fit_name if inset else None))
    axes[0].set(xlabel="Wi", ylabel=r"$\langle F(\phi, Wi)\rangle$",
                title="(a) seed (open squares), ours corrected (dots), h 0.4 (crosses)")
    axes[1].set(xlabel="Wi", ylabel=r"$\langle F\rangle / F_0(Wi)$", title=r"(b) normalised by $F_0$ (seed Eq. 14)")
    axes[2].set(xlabel="Wi", ylabel=r"$\langle F\rangle / F_0(Wi)$", title=rf"(c) inset of (b) at $\phi$ = {phi_inset:g}")
    axes[0].legend(fontsize=6, ncol=2, loc="upper left")
    axes[0].set_ylim(top=1.45 * np.nanmax(seed_table.F))
    axes[2].legend(fontsize=7)
    figure.suptitle("Curves: " + "; ".join(f"{'solid' if i == 0 else 'dashed' if i == 1 else 'dotted'} = {name}"
                                          for i, name in enumerate(fits)), fontsize=9)
    figure.tight_layout()
    return _save(figure, path)


def main() -> int:
    rows = all_rows()
    write_csv(HERE / "oldroyd_table2_configurations.csv", rows, COLUMNS,
              "Table 2 campaign (issue 18, part 2): one row per configuration (ns 4), mesh and Wi; "
              "by benchmarks/bench_oldroyd_table2.py")
    newtonian = _by_phi(read_drag_table(NEWTONIAN))
    ratios = mean_ratios(rows)
    corrections = mesh_corrections(rows)
    table = closure_rows(ratios, newtonian)
    corrected = closure_rows(ratios, newtonian, corrections)
    common = ("F = (mean K/K_N over nc random ns-4 periodic cells, Oldroyd-B beta 0.5, h_sphere 0.4) x "
              "(<F>_N, nc 5, seed's box, dns_random_arrays_table.csv);\n"
              "std_err = F sqrt((s.e. ratio / ratio)^2 + (s.e. F_N / F_N)^2); nc is the ratio's; "
              "Wi 0 rows are dns_random_arrays_table.csv.\nBy benchmarks/bench_oldroyd_table2.py "
              "(benchmarks/oldroyd_table2.md).")
    write_csv(HERE / "oldroyd_table2.csv", table, TABLE_COLUMNS,
              "fem_dns closure table, Table 2 campaign (issue 18, part 2), no mesh correction:\n" + common)
    write_csv(HERE / "oldroyd_table2_corrected.csv", corrected, CORRECTED_COLUMNS,
              "fem_dns closure table, Table 2 campaign (issue 18, part 2), mesh correction applied:\n" + common
              + "\nF here is c F with c = ratio(seed 1, finest mesh) / ratio(seed 1, h 0.4); std_err includes "
                "its uncertainty u_c\n(the largest change between successive meshes; not an asymptotic estimate).")
    sections = {"configurations": configurations_section(rows), "ratios": ratios_section(ratios),
                "mesh": mesh_section(corrections), "seed spread": seed_spread_section(),
                "comparison": comparison_section(table, corrected, read_drag_table(SEED_TABLE2)),
                "cost": cost_section(rows)}
    tables = {"ours, h 0.4": read_drag_table(HERE / "oldroyd_table2.csv"),
              "ours, corrected": read_drag_table(HERE / "oldroyd_table2_corrected.csv")}
    studies = fit_studies(tables)
    sections["fit"] = fit_section(studies)
    summary = write_fit_and_export(studies["ours, corrected"], HERE / "oldroyd_table2_corrected.csv")
    fit = studies["ours, corrected"]["fit"]
    plot_fig5({"corrected": tables["ours, corrected"], "h 0.4": tables["ours, h 0.4"]},
              seed_fit_table(SEED_TABLE2.parent),
              {"Eq. 15, our fit (corrected)": (FIT_LAW, fit.coefficients),
               "Eq. 15, seed's k1 63.03, k2 1.459": (FIT_LAW, {})}, FIG5)
    print(f"fit record {FIT_RECORD}, closure {summary['json']} / {summary['csv']}, Fig. 5 {FIG5}")
    md = HERE / "oldroyd_table2.md"
    if md.exists():
        text = md.read_text()
        for name, body in sections.items():
            text = replace_section(text, f"table2 {name}", body)
        md.write_text(text)
    for body in sections.values():
        print(body, end="\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
