"""Cost of evaluating the drag closure per particle, against its error: the closed form through
``load_closure(...).evaluate`` (what dpm/ calls every step), the bare formula, and bilinear lookup
in an exported (phi, Wi) grid of growing resolution.

Writes benchmarks/closure.md (table), closure.csv and closure.png (time per 1e6 particles
against the maximum relative error, the closed form being exact by definition).
Run: .venv/bin/python benchmarks/bench_closure.py   (single thread; OMP_NUM_THREADS=1)
"""
from __future__ import annotations

import csv
import io
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from closure.export import export, load_closure  # noqa: E402
from closure.laws import LAWS  # noqa: E402
from vesuspend.provenance import atomic_write_text, provenance  # noqa: E402

HERE = Path(__file__).resolve().parent
PARTICLES = 1_000_000
SEED = 2022
REPEATS = 5
GRID_SIZES = (5, 9, 17, 33, 65, 129, 257)


def best_time(function, *args, **kwargs) -> float:
    """Best wall time of REPEATS calls (s): the least disturbed by other processes."""
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        function(*args, **kwargs)
        times.append(time.perf_counter() - start)
    return min(times)


def bilinear(phi_grid, wi_grid, table):
    """A vectorised bilinear lookup in a regular grid (what a code reading the CSV would do)."""
    dphi, dwi = phi_grid[1] - phi_grid[0], wi_grid[1] - wi_grid[0]

    def lookup(phi, Wi):
        x = np.clip((phi - phi_grid[0]) / dphi, 0, phi_grid.size - 1 - 1e-12)
        y = np.clip((Wi - wi_grid[0]) / dwi, 0, wi_grid.size - 1 - 1e-12)
        i, j = x.astype(np.intp), y.astype(np.intp)
        fx, fy = x - i, y - j
        return ((1 - fx) * ((1 - fy) * table[i, j] + fy * table[i, j + 1])
                + fx * ((1 - fy) * table[i + 1, j] + fy * table[i + 1, j + 1]))
    return lookup


def main() -> None:
    rng = np.random.default_rng(SEED)
    phi = rng.uniform(0.01, 0.2, PARTICLES)
    Wi = rng.uniform(0.0, 4.0, PARTICLES)
    law = LAWS["seed_eq15"]
    exact = law.function(phi, Wi, **law.coefficients)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        export("seed_eq15", None, [0.01, 0.2], [0.0, 4.0], Path(folder) / "g.csv", Path(folder) / "c.json")
        closure = load_closure(Path(folder) / "c.json")
        rows.append(("load_closure(...).evaluate (checks + policy)", "-", best_time(closure.evaluate, phi, Wi), 0.0))
    rows.append(("bare formula, no checks", "-", best_time(law.function, phi, Wi, **law.coefficients), 0.0))
    for n in GRID_SIZES:
        phi_grid, wi_grid = np.linspace(0.01, 0.2, n), np.linspace(0.0, 4.0, n)
        table = law(*np.meshgrid(phi_grid, wi_grid, indexing="ij"))
        lookup = bilinear(phi_grid, wi_grid, table)
        error = float(np.max(np.abs(lookup(phi, Wi) - exact) / exact))
        rows.append((f"bilinear in {n} x {n} grid", n, best_time(lookup, phi, Wi), error))

    record = provenance(particles=PARTICLES, seed=SEED, repeats=REPEATS, threads=1)
    table_csv = io.StringIO()
    writer = csv.writer(table_csv)
    writer.writerow(["method", "grid", "seconds_per_1e6", "max_rel_error"])
    writer.writerows([(m, g, f"{t * 1e6 / PARTICLES:.6f}", f"{e:.3e}") for m, g, t, e in rows])
    atomic_write_text(HERE / "closure.csv", table_csv.getvalue())
    lines = ["# Drag closure evaluation: time per particle against error", "",
             f"Machine: {record['machine']} ({record['host']}), version {record['version']}, {record['created_utc']}.",
             f"{PARTICLES:.0e} particles, phi ~ U(0.01, 0.2), Wi ~ U(0, 4), seed {SEED}, best of {REPEATS}, "
             "one thread. The machine was shared with other jobs: compare the rows with each other, "
             "not with other machines.", "",
             "| method | s per 1e6 particles | max relative error vs Eq. 15 |", "|---|---|---|"]
    lines += [f"| {m} | {t * 1e6 / PARTICLES:.4f} | {e:.2e} |" for m, _, t, e in rows]
    lines += ["", "The lookup error falls as h^2 until it meets a floor of about 3e-4: the jump of F0 (Eq. 14)",
              "between its two branches at Wi = 1, which no continuous interpolant removes."]
    atomic_write_text(HERE / "closure.md", "\n".join(lines) + "\n")

    figure, axis = plt.subplots(figsize=(6, 4.2))
    grid_rows = [r for r in rows if r[1] != "-"]
    axis.loglog([r[3] for r in grid_rows], [r[2] for r in grid_rows], "o-", label="bilinear lookup (grid n x n)")
    for m, g, t, e in grid_rows:
        axis.annotate(str(g), (e, t), textcoords="offset points", xytext=(4, 4), fontsize=8)
    for (m, _, t, _), style in zip(rows[:2], ("r--", "k:")):
        axis.axhline(t, color=style[0], linestyle=style[1:], label=f"{m} (exact)")
    axis.set(xlabel="max relative error of <F>", ylabel="s per 1e6 particles (best of 5)",
             title="seed Eq. 15: cost against error")
    axis.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(HERE / "closure.png", dpi=120)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
