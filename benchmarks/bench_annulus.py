"""The annulus DEM, single-rate against multi-rate, with and without sleep
(dpm/collisions/dem_hertz.py, ``multirate``, ``sleep``).

``speed``: seconds per fluid step by phase, single-rate, multi-rate and multi-rate with sleep
advanced from the same state in one process: annulus_el0 from its start (dilute, few contacts),
the reduced annulus from a checkpoint with a bed (``--late``, written by ``validate
--checkpoint``) and annulus_el0 from a constructed bed (``--bed``, :func:`constructed_bed`,
one-way coupling). Phases: fluid (the fluid step), particles (the coupled step outside the fluid
and the collision model), DEM sub-steps (the sub-step loop, list rebuilds included), DEM
multi-rate upkeep (the rest of the collision model's advance: classification, the free spheres'
push, the guard), output (one checkpoint, spread over ``output.checkpoint_every``). Written as a section of scenes_speed.md.

``validate``: the reduced annulus (dpm/scenes/annulus_small.toml: 2000 spheres, R_o = 10 mm) run
to t/tc = 1.2 with tc = R_o / U_Stokes, single-rate, multi-rate or multi-rate with sleep DEM,
or MPPIC, over particle-placement seeds;
each run's bed height and packing fraction (:func:`bed`) and wall time go to
annulus_multirate.csv next to this file, one row a run (rows are appended, so that the runs can
be made one at a time); ``--closure JSON --csv CSV`` runs it on another exported closure.

The bed is measured here from the particle positions, as issue 16 asks (from the outer wall's
bottom, z = -R_o): in the column |y| < ``COLUMN`` under the axis, each sphere's height above the
outer wall at its own y, sqrt(R_o^2 - y^2) + z, binned by one diameter; the bed's top h is where
the binned solid fraction first falls below ``PHI_TOP`` (linearly interpolated), and its packing
fraction is the mean over the bins below that one (the reduced annulus's bed is 2-3 layers deep,
too thin for an interior away from the wall and the surface).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

from dpm.scene import build, load_scene, scene_directory, stokes_velocity  # noqa: E402
from dpm.collisions import dem_hertz  # noqa: E402
from dpm.simulation import load_checkpoint, save_checkpoint  # noqa: E402

COLUMN = 2.0e-3     # half-width (m) of the column under the axis where the bed is measured
PHI_TOP = 0.25      # solid fraction (about half a loose packing) that marks the bed's top


def bed(x, d, outer_radius, depth, lower=-COLUMN, upper=COLUMN):
    """(bed height h (m), packing fraction inside it) of the spheres at ``x`` (n, 3), axis along
    x and gravity along -z, in the column ``lower`` < y < ``upper`` (see the module docstring);
    ``depth`` is the domain's length along x."""
    y, z = x[:, 1], x[:, 2]
    column = (y > lower) & (y < upper) & (z < 0)
    height = np.sqrt(outer_radius ** 2 - y[column] ** 2) + z[column]
    edges = np.arange(0.0, 40.0 * d, d)
    counts, _ = np.histogram(height, edges)
    phi = counts * np.pi / 6 * d ** 3 / ((upper - lower) * depth * d)
    below = np.flatnonzero(phi < PHI_TOP)
    k = below[0] if below.size else len(phi) - 1
    if k == 0:
        return 0.0, 0.0
    # the top: between bin centres k-1 and k, where phi crosses PHI_TOP
    centre = 0.5 * (edges[:-1] + edges[1:])
    top = centre[k - 1] + (centre[k] - centre[k - 1]) * (phi[k - 1] - PHI_TOP) / (phi[k - 1] - phi[k])
    return float(top), float(phi[:k].mean())


def bed_spread(x, d, outer_radius, depth, parts=4):
    """Standard errors of :func:`bed`'s h (m) and packing from its column cut into ``parts``
    side by side: the spread of the bed within one run."""
    cuts = np.linspace(-COLUMN, COLUMN, parts + 1)
    each = np.array([bed(x, d, outer_radius, depth, a, b) for a, b in zip(cuts[:-1], cuts[1:])])
    return each.std(axis=0, ddof=1) / np.sqrt(parts)


def run_reduced(seed, mode, end_over_tc=1.2, checkpoint=None, closure=None):
    """One reduced annulus run, ``mode`` single (DEM, single-rate), multi (DEM, multi-rate), sleep
    (multi-rate with sleep) or mppic (MPPIC in place of DEM, one sphere a parcel: the scene's
    parcel_weight 1); its row. ``closure``: a `drag-closure export` JSON in place of the scene's
    drag.file (as ``dpm-settle run --closure``; its law must be the scene's drag.law)."""
    scene = load_scene(scene_directory() / "annulus_small.toml")
    scene["particles"]["seed"] = seed
    if closure is not None:
        scene["drag"]["file"] = str(Path(closure).resolve())
    if mode == "mppic":
        scene["collisions"]["model"] = "mppic"
    else:
        scene["collisions"]["parameters"]["multirate"] = mode in ("multi", "sleep")
        scene["collisions"]["parameters"]["sleep"] = mode == "sleep"
    an = scene["annulus"]
    tc = an["outer_radius"] / stokes_velocity(scene)
    run = build(scene)
    state, model = run.state, run.solver.problem.collisions
    n_steps = int(round(end_over_tc * tc / run.dt))
    start = time.perf_counter()
    for step in range(n_steps):
        run.solver.step(state, run.dt)
        if step % 100 == 0:
            print(f"  seed {seed} step {step}/{n_steps}: {time.perf_counter() - start:.0f} s, "
                  f"{getattr(model, 'stats', '')}", flush=True)
    wall = time.perf_counter() - start
    if checkpoint:
        save_checkpoint(checkpoint.with_name(f"{checkpoint.stem}_seed{seed}.npz"), state, run.solver.problem)
    depth = scene["domain"]["upper"][0] - scene["domain"]["lower"][0]
    bed_args = (state.particles.x, scene["particles"]["diameter"], an["outer_radius"], depth)
    (h, packing), (h_sem, packing_sem) = bed(*bed_args), bed_spread(*bed_args)
    return {"seed": seed, "mode": mode, **({"closure": str(closure)} if closure is not None else {}),
            "spheres": state.particles.n, "t_over_tc": state.time / tc,
            "steps": n_steps, "wall_s": round(wall, 1), "bed_height_mm": round(h * 1e3, 4),
            "packing": round(packing, 4), "bed_height_sem_mm": round(h_sem * 1e3, 4),
            "packing_sem": round(packing_sem, 4),
            "max_speed_over_U": float(np.abs(state.particles.v).max() / stokes_velocity(scene)),
            # pushes: sphere sub-step updates (single-rate: every sphere, every sub-step)
            "stats": json.dumps(model.stats if mode in ("multi", "sleep") else
                                {"pushes": state.particles.n * model.substeps(run.dt)[0] * n_steps}
                                if mode == "single" else {})}


PHASES = ("fluid", "particles", "DEM sub-steps", "DEM multi-rate upkeep", "output")


class Clock:
    """Seconds in wrapped callables by name."""

    def __init__(self):
        self.seconds = {}

    def wrap(self, owner, name, label):
        inner = getattr(owner, name)
        self.seconds.setdefault(label, 0.0)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds[label] += time.perf_counter() - start
        setattr(owner, name, timed)


MODES = {"single": "single-rate", "multi": "multi-rate", "sleep": "multi-rate + sleep"}


def window(scene_name, mode, steps, checkpoint=None, label=""):
    """Per-step seconds by phase over ``steps`` steps after a first (warm-up) one, from the scene's
    start or from ``checkpoint``, in ``mode`` single, multi or sleep."""
    scene = load_scene(scene_directory() / f"{scene_name}.toml")
    multirate = mode != "single"
    scene["collisions"]["parameters"].update(multirate=multirate, sleep=mode == "sleep")
    if checkpoint == "bed":
        # one-way: a fluid that meets an abruptly placed bed answers with a transient (|u_f| 1.7 m/s)
        scene["physics"]["two_way"] = False
    run = build(scene)
    settling, model = run.solver, run.solver.problem.collisions
    state = run.state if checkpoint in (None, "bed") else load_checkpoint(checkpoint, settling.problem)
    if checkpoint == "bed":
        constructed_bed(state, scene, model)
    clock = Clock()
    clock.wrap(settling.fluid_solver, "step", "fluid")
    clock.wrap(model, "advance", "collisions")
    clock.wrap(model, "_substep_loop", "DEM sub-steps")
    clock.wrap(settling, "step", "step")
    history, pushes, frozen = [], [], []
    for _ in range(steps + 1):
        before, count, held = dict(clock.seconds), model.stats["pushes"], model.stats["frozen"]
        settling.step(state, run.dt)
        history.append({k: clock.seconds[k] - before[k] for k in before})
        pushes.append(model.stats["pushes"] - count if multirate else state.particles.n * model.substeps(run.dt)[0])
        frozen.append(model.stats["frozen"] - held)

    def mean(key):
        return float(np.mean([h[key] for h in history[1:]]))
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        save_checkpoint(Path(tmp) / "c.npz", state, settling.problem)
        output = (time.perf_counter() - start) / scene["output"]["checkpoint_every"]
    tc = scene["annulus"]["outer_radius"] / stokes_velocity(scene)
    row = {"scene": scene_name, "window": label, "mode": MODES[mode],
           "spheres": state.particles.n, "t_over_tc": state.time / tc,
           "steps": steps, "pushes_per_step": float(np.mean(pushes[1:])), "frozen_per_step": float(np.mean(frozen[1:])),
           "fluid": mean("fluid"), "particles": mean("step") - mean("fluid") - mean("collisions"),
           "DEM sub-steps": mean("DEM sub-steps"),
           "DEM multi-rate upkeep": mean("collisions") - mean("DEM sub-steps"),
           "output": output}
    row["total"] = sum(row[p] for p in PHASES)
    row["stats"] = json.dumps(model.stats) if multirate else ""
    return row


def constructed_bed(state, scene, model, awake_depth=2.0):
    """Put the scene's spheres into a bed, for the bed phase's DEM cost without the ~1700 steps of
    settling: an FCC packing of nearest-neighbour distance (1 - 1e-4) d (touching, solid fraction
    0.74) filling the outer cylinder's bottom from below, inside the annulus and the box's x
    walls, at rest; with ``model.sleep`` every sphere below the top ``awake_depth`` d of the bed
    starts asleep (its remembered forcing that of a still fluid). Not a settled random bed: a
    stand-in of its size and contact count. Returns the bed's top above the outer wall's bottom (m)."""
    p, an = state.particles, scene["annulus"]
    d = scene["particles"]["diameter"]
    r, outer, inner = d / 2, an["outer_radius"], an["inner_radius"]
    lo, hi = scene["domain"]["lower"][0] + r, scene["domain"]["upper"][0] - r
    a = np.sqrt(2.0) * d * (1 - 1e-4)
    basis = np.array([[0, 0, 0], [0, 0.5, 0.5], [0.5, 0, 0.5], [0.5, 0.5, 0]])
    ix = np.arange(int((hi - lo) / a) + 1)
    iy = np.arange(-int(outer / a) - 1, int(outer / a) + 2)
    iz = np.arange(-int(outer / a) - 1, -int((outer - 8e-3) / a))    # the lowest 8 mm hold enough
    cells = np.stack(np.meshgrid(ix, iy, iz, indexing="ij"), -1).reshape(-1, 1, 3)
    x = ((cells + basis) * a).reshape(-1, 3)
    x[:, 0] += lo
    radial = np.hypot(x[:, 1], x[:, 2])
    x = x[(x[:, 0] <= hi) & (radial <= outer - r) & (radial >= inner + r)]
    x = x[np.argsort(x[:, 2], kind="stable")[:p.n]]
    p.x[:] = x
    p.v[:] = p.omega[:] = 0.0
    p.permute(np.arange(p.n))                      # a new arrangement: the lists are stale
    if model.sleep:
        deep = x[:, 2] < x[:, 2].max() - awake_depth * d
        model.asleep(p)
        model._sleep["asleep"][p.ids[deep]] = True
        # the forcing in a still fluid (one-way coupling, u_f = 0): gravity with buoyancy
        g = np.asarray(scene["physics"]["gravity"], float)
        model._sleep["rest"][p.ids] = g * (1.0 - scene["fluid"]["density"] / scene["particles"]["density"])
    return float(x[:, 2].max() + outer)


def extrapolation(rows, full_steps=3440):
    """Lines estimating the full annulus_el0 run (``full_steps`` steps to t/tc = 1.2) in each mode.

    Single-rate: the start window's seconds a step, every step (its cost does not depend on the
    bed). Multi-rate, with and without sleep: the start window's seconds a step outside the
    sub-steps, every step, plus the sub-steps' sphere updates at the single-rate window's push
    rate (the same kernels on the same 125,000 spheres), per sphere and step as in the reduced
    runs of annulus_multirate.csv in that mode, which cover the same t/tc (their mean over the
    run). With sleep a frozen sphere's sub-step (held fixed among the active ones: its pair and
    contact sums, no push) is costed as a push."""
    by = {(r["scene"], r["mode"]): r for r in rows if r["window"] == "start"}
    single = by.get(("annulus_el0", "single-rate"))
    runs = HERE / "annulus_multirate.csv"
    if single is None or not runs.exists():
        return []
    with open(runs) as fh:
        reduced = list(csv.DictReader(fh))
    rate = single["pushes_per_step"] / single["DEM sub-steps"]
    lines = [f"Full annulus_el0 run ({full_steps} steps to t/tc = 1.2), extrapolated: single-rate "
             f"{full_steps * single['total'] / 3600:.1f} h ({single['total']:.1f} s a step at every stage, "
             f"{single['pushes_per_step'] / single['spheres']:.0f} pushes per sphere and step, {rate:.3g} pushes/s)."]
    for mode in ("multi", "sleep"):
        start, runs_of = by.get(("annulus_el0", MODES[mode])), [r for r in reduced if r["mode"] == mode]
        if start is None or not runs_of:
            continue
        counts = [json.loads(r["stats"]) for r in runs_of]
        per_step = [int(r["spheres"]) * int(r["steps"]) for r in runs_of]
        pushes = float(np.mean([c["pushes"] / n for c, n in zip(counts, per_step)]))
        frozen = float(np.mean([c.get("frozen", 0) / n for c, n in zip(counts, per_step)]))
        overhead = start["total"] - start["DEM sub-steps"]
        hours = full_steps * (overhead + (pushes + frozen) * single["spheres"] / rate) / 3600
        lines.append(f"- {MODES[mode]}: {hours:.1f} h: {overhead:.2f} s a step outside the sub-steps (start window) "
                     f"plus {pushes:.0f} pushes" + (f" and {frozen:.0f} frozen sub-steps" if mode == "sleep" else "")
                     + f" per sphere and step (mean of {len(runs_of)} reduced runs to t/tc = 1.2).")
    return lines


def validation_lines():
    """The reduced runs of annulus_multirate.csv as a table, and single- against multi-rate: the
    difference of the mode means against 3 standard errors of that difference, from the
    seed-to-seed standard deviation pooled over both modes (the same physics, if multi-rate is
    right)."""
    runs = HERE / "annulus_multirate.csv"
    if not runs.exists():
        return []
    with open(runs) as fh:
        rows = list(csv.DictReader(fh))
    lines = ["## Validation: the reduced annulus to t/tc = 1.2", "",
             "dpm/scenes/annulus_small.toml (2000 spheres d 200 um, R_o = 10 mm, 2 mm deep) to t/tc = 1.2 "
             "(tc = R_o / U_Stokes = 1.15 s, 688 steps), one process a run, one thread, on the shared machine. "
             "Bed height and packing from the particle positions (benchmarks/bench_annulus.py `bed`): from the "
             "outer wall's bottom, in the column |y| < 2 mm; ± is the standard error from that column cut in "
             "four.", "",
             "| mode | seed | wall (s) | bed height (mm) | packing | pushes / sphere / step |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        counts = json.loads(r["stats"])
        pushes = counts.get("pushes", float("nan")) / (int(r["spheres"]) * int(r["steps"]))
        if "frozen" in counts and r["mode"] == "sleep":
            pushes = f"{pushes:.0f} + {counts['frozen'] / (int(r['spheres']) * int(r['steps'])):.0f} frozen"
        lines.append(f"| {r['mode']} | {r['seed']} | {float(r['wall_s']):.0f} | {float(r['bed_height_mm']):.3f} ± "
                     f"{float(r['bed_height_sem_mm']):.3f} | {float(r['packing']):.3f} ± "
                     f"{float(r['packing_sem']):.3f} | {pushes if isinstance(pushes, str) else f'{pushes:.0f}'} |")
    lines.append("")
    for reference, mode in (("single", "multi"), ("multi", "sleep")):
        groups = {m: [r for r in rows if r["mode"] == m] for m in (reference, mode)}
        if not (all(groups.values()) and sum(map(len, groups.values())) >= 3):
            continue
        for key, unit in (("bed_height_mm", "mm"), ("packing", "")):
            values = {m: np.array([float(r[key]) for r in g]) for m, g in groups.items()}
            residuals = np.concatenate([v - v.mean() for v in values.values()])
            pooled = np.sqrt(residuals @ residuals / (residuals.size - 2))
            error = pooled * np.sqrt(sum(1 / v.size for v in values.values()))
            diff = values[mode].mean() - values[reference].mean()
            lines.append(f"- {key}: {MODES[mode]} minus {MODES[reference]} {diff:+.4f} {unit}; seed-to-seed std dev "
                         f"(pooled) {pooled:.4f} {unit}; tolerance 3 standard errors of the difference = "
                         f"{3 * error:.4f} {unit}: {'within' if abs(diff) <= 3 * error else 'OUTSIDE'}.")
        walls = {m: np.mean([float(r["wall_s"]) for r in g]) for m, g in groups.items()}
        lines.append(f"- wall time: {MODES[reference]} / {MODES[mode]} = {walls[reference] / walls[mode]:.2f} (means; "
                     "the runs were made at different moments of a shared machine, load in the csv).")
    mppic = [r for r in rows if r["mode"] == "mppic"]
    dem = [r for r in rows if r["mode"] in ("single", "multi", "sleep")]
    if mppic and dem:
        mean = {key: (np.mean([float(r[key]) for r in mppic]), np.mean([float(r[key]) for r in dem]))
                for key in ("bed_height_mm", "packing", "wall_s")}
        lines.append(f"- MPPIC in place of DEM, one sphere a parcel: bed height {mean['bed_height_mm'][0]:.3f} mm "
                     f"against DEM's {mean['bed_height_mm'][1]:.3f} mm (mean of every DEM run), packing "
                     f"{mean['packing'][0]:.3f} against {mean['packing'][1]:.3f}, wall time {mean['wall_s'][0]:.0f} s "
                     f"against {mean['wall_s'][1]:.0f} s.")
    return lines + [""]


def write_speed(rows, notes):
    """The annulus section of scenes_speed.md (replacing an earlier one), from the windows' rows
    and the notes (machine, load, extra lines), which annulus_speed.json keeps for ``page``."""
    (HERE / "annulus_speed.json").write_text(json.dumps({"rows": rows, "notes": notes}, indent=1) + "\n")
    from bench_scenes import ANNULUS_HEADING
    lines = [ANNULUS_HEADING, "",
             f"Produced by `benchmarks/bench_annulus.py speed`. {notes['machine']}. Load average "
             f"{notes['load_before']} before, {notes['load_after']} after (other jobs shared the 2 cores). Both modes "
             "advanced from the same state in one process; seconds per fluid step, mean over the window after its "
             "first step; pushes = sphere sub-step updates per fluid step (a free sphere's one exact push counts 1); "
             "frozen = sub-steps of sleeping spheres held fixed among the active ones (contact sums, no push).",
             "", "| scene | window | mode | spheres | t/tc | pushes / step | frozen / step | " + " | ".join(PHASES)
             + " | total |", "|---|---|---|---|---|---|---|" + "---|" * (len(PHASES) + 1)]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['window']} | {r['mode']} | {r['spheres']} | {r['t_over_tc']:.2f} | "
                     f"{r['pushes_per_step']:.3g} | {r.get('frozen_per_step', 0):.3g} | "
                     + " | ".join(f"{r[p]:.3f}" for p in PHASES)
                     + f" | **{r['total']:.3f}** |")
    lines += ["", *notes["extra"], "", *validation_lines()]
    page = HERE / "scenes_speed.md"
    text = page.read_text() if page.exists() else ""
    if ANNULUS_HEADING in text:
        text = text[:text.index(ANNULUS_HEADING)]
    page.write_text(text.rstrip("\n") + "\n\n" + "\n".join(lines) + "\n")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    val = sub.add_parser("validate", help="reduced annulus runs to t/tc = 1.2")
    val.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 4])
    val.add_argument("--mode", choices=["single", "multi", "sleep", "mppic"], required=True)
    val.add_argument("--end", type=float, default=1.2, help="t / tc at the end")
    val.add_argument("--checkpoint", type=Path, help="write each run's final state here (_seed<n> added)")
    val.add_argument("--closure", type=Path, help="closure JSON in place of the scene's (rows then go to --csv)")
    val.add_argument("--csv", type=Path, help="CSV the rows are appended to (default annulus_multirate.csv; "
                     "required with --closure, whose rows have a closure column)")
    spd = sub.add_parser("speed", help="seconds per step by phase, both modes, same state")
    spd.add_argument("--steps-single", type=int, default=2)
    spd.add_argument("--steps-multi", type=int, default=10)
    spd.add_argument("--late", type=Path, help="checkpoint of a reduced annulus run with a bed")
    spd.add_argument("--bed", type=int, default=0, help="steps of annulus_el0 from a constructed bed "
                     "(constructed_bed), multi-rate with and without sleep; 0: none")
    spd.add_argument("--note", action="append", default=[], help="a line for the page, after the table")
    page = sub.add_parser("page", help="rewrite the section from annulus_speed.json and annulus_multirate.csv")
    page.add_argument("--note", action="append", default=[], help="a line for the page, after the table")
    args = parser.parse_args(argv)
    if args.command == "page":
        saved = json.loads((HERE / "annulus_speed.json").read_text())
        notes = saved["notes"]
        notes["extra"] = extrapolation(saved["rows"]) + args.note
        write_speed(saved["rows"], notes)
        return
    if args.command == "speed":
        from bench_scenes import machine
        load_before = os.getloadavg()[0]
        rows = []
        every = ("single", "multi", "sleep")
        windows = ([("annulus_el0", "start", None, every)]
                   + ([("annulus_small", "late", args.late, every)] if args.late else [])
                   + ([("annulus_el0", "bed (constructed, one-way)", "bed", every[1:])] if args.bed else []))
        for name, label, checkpoint, modes in windows:
            for mode in modes:
                steps = (args.steps_single if mode == "single" else args.bed if checkpoint == "bed"
                         else args.steps_multi)
                rows.append(window(name, mode, steps, checkpoint, label))
                print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
        extra = extrapolation(rows) + args.note
        print("\n".join(extra))
        write_speed(rows, {"machine": machine(), "load_before": f"{load_before:.1f}",
                           "load_after": f"{os.getloadavg()[0]:.1f}", "extra": extra})
        return
    if args.command == "validate" and args.closure is not None and args.csv is None:
        parser.error("--closure needs --csv (its rows have a closure column that annulus_multirate.csv lacks)")
    out = args.csv or HERE / "annulus_multirate.csv"
    for seed in args.seeds:
        row = run_reduced(seed, args.mode, args.end, args.checkpoint, args.closure)
        row["load"] = round(os.getloadavg()[0], 1)
        print(row, flush=True)
        new = not out.exists()
        with open(out, "a", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(row))
            if new:
                writer.writeheader()
            writer.writerow(row)


if __name__ == "__main__":
    main()
