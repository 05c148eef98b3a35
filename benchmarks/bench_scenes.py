"""Wall time of the seed's channel scenes (dpm/scenes/channel_el0.toml, channel_el30.toml), split
into phases, with the fluid solve of before issue 16 and of now, in one process.

Each scene is advanced ``--steps`` steps twice from the same state, once with today's
:class:`dpm.fluid.FluidSolver` (method ``auto``: ``lsc`` on the channel) and once with the fluid
module of commit ``BEFORE`` (its ``auto``: PETSc fieldsplit, assembled with scipy every step), loaded
from git under another name; everything else (particles, MPPIC, coupling) is today's code in both.
The phases of a step:

- fluid assembly: the fluid step without its linear solve and without the polymer stress;
- fluid solve: the linear solve; the preconditioner's build (the first step's solve beyond a mean
  step) is spread over the steps it serves (the scene's ``solver.preconditioner_reuse``: 100 now,
  10 before);
- polymer stress: the explicit elastic force and the Oldroyd-B stress update (channel_el30);
- particles: the coupled step outside the fluid and the collision model (stencils, porosity, drag,
  implicit coupling, exchange, injection, removal, sorting);
- collisions: the collision model's advance (MPPIC: the parcel push and the packing model);
- output: one diagnostics record and one checkpoint, timed once and spread over their cadence
  (``output.every``, ``output.checkpoint_every``).

Two windows per scene: from the start (few parcels) and from a late state (``--late``: a checkpoint
of a full channel_el0 run; for channel_el30 its polymer stress starts from zero). The full-run
figure extrapolates the mean of the two windows over every step: the parcel count grows roughly
linearly over the run and only the particle phases scale with it. Writes scenes_speed.md, .csv
and .png next to this file. Timings are wall times on a machine shared with other jobs: compare
the before/after ratios, taken within one run.
"""
from __future__ import annotations

import argparse
import csv
import importlib.util
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(REPO))

import dpm.fluid  # noqa: E402
from dpm.scene import build, load_scene, scene_directory  # noqa: E402
from dpm.simulation import load_checkpoint, save_checkpoint  # noqa: E402

BEFORE = "d2b14f2"   # main before issue 16's fluid work
ANNULUS_HEADING = "# Annulus (DEM): single-rate against multi-rate"   # bench_annulus.py's section
PHASES = ("fluid assembly", "fluid solve", "polymer stress", "particles", "collisions", "output")


def fluid_module_before():
    """dpm/fluid.py of commit BEFORE, imported as ``fluid_before``."""
    source = subprocess.run(["git", "-C", str(REPO), "show", f"{BEFORE}:dpm/fluid.py"], check=True,
                            capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "fluid_before.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("fluid_before", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["fluid_before"] = module
    spec.loader.exec_module(module)
    return module


class PhaseClock:
    """Seconds spent in wrapped callables, by phase."""

    def __init__(self):
        self.seconds = dict.fromkeys(PHASES + ("fluid step", "settling step"), 0.0)

    def wrap(self, owner, name, phase):
        inner = getattr(owner, name)

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.seconds[phase] += time.perf_counter() - start
        setattr(owner, name, timed)


def instrumented(scene, fluid_module, late, reuse):
    """A built scene whose solver runs ``fluid_module``'s FluidSolver (preconditioner rebuilt every
    ``reuse`` steps), with its phases clocked."""
    run = build(scene)
    settling = run.solver
    old = settling.fluid_solver
    settling.fluid_solver = fluid_module.FluidSolver(old.problem, method=old.method, rtol=old.rtol,
                                                     preconditioner_reuse=reuse)
    state = run.state
    if late is not None:
        state = load_checkpoint(late, settling.problem)
        if settling.problem.fluid.fluid.polymer and state.fluid.polymer_stress is None:
            state.fluid.polymer_stress = np.zeros((settling.problem.fluid.cell_lattice.size, 6))
    clock = PhaseClock()
    fluid = settling.fluid_solver
    for name in ("_solve_direct", "_solve_fieldsplit", "_solve_lsc"):
        if hasattr(fluid, name):
            clock.wrap(fluid, name, "fluid solve")
    for name in ("polymer_force", "advance_polymer_stress"):
        clock.wrap(fluid_module, name, "polymer stress")
    clock.wrap(fluid, "step", "fluid step")
    clock.wrap(settling.problem.collisions, "advance", "collisions")
    clock.wrap(settling, "step", "settling step")
    return run, state, clock


def timed_window(scene, fluid_module, steps, late, label, reuse, output=None):
    """Per-step seconds by phase over ``steps`` steps after a first one. The first step (caches
    warmed, the preconditioner built) is left out of the means; what it spent in the fluid solve
    beyond a mean step is the preconditioner's build, spread over ``reuse`` steps (no second build
    falls inside the window: ``steps`` < ``reuse``). ``output``: the output phase's seconds, if
    measured already (it does not depend on the fluid module; today's run record and checkpoint
    read fields that BEFORE's solver and state do not have)."""
    run, state, clock = instrumented(scene, fluid_module, late, reuse)
    iterations, methods, history = [], set(), []
    for _ in range(steps + 1):
        before = dict(clock.seconds)
        report = run.solver.step(state, run.dt)
        history.append({k: clock.seconds[k] - before[k] for k in before})
        iterations.append(report["iterations"])
        methods.add(report["method"])
    first, rest = history[0], history[1:]

    def mean(key):
        return float(np.mean([h[key] for h in rest]))
    build = max(first["fluid solve"] - mean("fluid solve"), 0.0)
    per_step = {
        "fluid solve": mean("fluid solve") + build / reuse,
        "polymer stress": mean("polymer stress"),
        "fluid assembly": mean("fluid step") - mean("fluid solve") - mean("polymer stress"),
        "collisions": mean("collisions"),
        "particles": mean("settling step") - mean("fluid step") - mean("collisions"),
    }
    per_step["output"] = output_seconds(run, state) if output is None else output
    return {"scene": scene.name, "window": label, "fluid": fluid_module.__name__, "method": "/".join(sorted(methods)),
            "parcels": report["particles"], "time_s": state.time, "steps": steps,
            "iterations": float(np.mean(iterations[1:])), "build_s": build, "reuse": reuse, **per_step,
            "total": sum(per_step.values())}


def output_seconds(run, state):
    """One diagnostics record and one checkpoint, per step at the scene's cadences."""
    from dpm.cli import Recorder

    out = run.scene["output"]
    with tempfile.TemporaryDirectory() as tmp:
        recorder = Recorder(run, Path(tmp), False)
        start = time.perf_counter()
        recorder(state, {"step": state.step})      # the record and its line in records.jsonl
        record = time.perf_counter() - start
        start = time.perf_counter()
        save_checkpoint(Path(tmp) / "checkpoint.npz", state, run.solver.problem)
        checkpoint = time.perf_counter() - start
    return record / out["every"] + checkpoint / out["checkpoint_every"]


def machine():
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    import numba
    import scipy
    return (f"{cpu}, {os.cpu_count()} cores, {platform.machine()}; CPython {platform.python_version()}, numpy "
            f"{np.__version__}, scipy {scipy.__version__}, numba {numba.__version__}; OMP_NUM_THREADS="
            f"{os.environ.get('OMP_NUM_THREADS', 'unset')}")


def write(rows, full, notes):
    with open(HERE / "scenes_speed.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = ["# Channel scenes: wall time per step by phase, before and after issue 16's fluid work", "",
             f"Produced by `benchmarks/bench_scenes.py`. {notes['machine']}. Load average {notes['load_before']} "
             f"before, {notes['load_after']} after (other jobs shared the 2 cores). Before: dpm/fluid.py of "
             f"{BEFORE} (PETSc fieldsplit, scipy assembly every step); after: today's (lsc). Everything else is "
             "today's code in both, the polymer stress update (dpm/fluid_polymer.py) included. Seconds per step, "
             "mean over the window after its first step; it. = iterations per step.", "",
             "| scene | window | fluid | method | parcels | it. | build (s) / reuse | " + " | ".join(PHASES)
             + " | total |", "|---|---|---|---|---|---|---|" + "---|" * (len(PHASES) + 1)]
    for r in rows:
        lines.append(f"| {r['scene']} | {r['window']} (t = {r['time_s']:.0f} s) | {r['fluid']} | {r['method']} | "
                     f"{r['parcels']} | {r['iterations']:.1f} | {r['build_s']:.2f} / {r['reuse']} | "
                     + " | ".join(f"{r[p]:.3f}" for p in PHASES)
                     + f" | **{r['total']:.3f}** |")
    lines += ["", "Full run (4000 steps to 400 s), extrapolated from the mean of the two windows:", "",
              "| scene | fluid | min | of which fluid (min) |", "|---|---|---|---|"]
    for (scene, fluid), (total, fluid_part) in full.items():
        lines.append(f"| {scene} | {fluid} | {total:.1f} | {fluid_part:.1f} |")
    lines += ["", *notes.get("extra", [])]
    page = HERE / "scenes_speed.md"
    # the annulus section is benchmarks/bench_annulus.py's: keep it
    old = page.read_text() if page.exists() else ""
    annulus = old[old.index(ANNULUS_HEADING):] if ANNULUS_HEADING in old else ""
    page.write_text("\n".join(lines) + "\n" + ("\n" + annulus if annulus else ""))

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4))
    labels = [f"{r['scene']}\n{r['window']}\n{'before' if r['fluid'] == 'fluid_before' else 'after'}" for r in rows]
    bottom = np.zeros(len(rows))
    for phase in PHASES:
        values = np.array([r[phase] for r in rows])
        ax.bar(labels, values, bottom=bottom, label=phase)
        bottom += values
    ax.set_ylabel("wall time per step (s)")
    ax.set_title("channel scenes: seconds per step by phase")
    ax.legend(fontsize=7)
    ax.tick_params(axis="x", labelsize=7)
    fig.tight_layout()
    fig.savefig(HERE / "scenes_speed.png", dpi=120)


def full_run(rows, n_steps=4000):
    """{(scene, fluid): (minutes, of which fluid)} over ``n_steps``, from the mean of the windows."""
    full = {}
    for r in rows:
        key = (r["scene"], r["fluid"])
        same = [q for q in rows if (q["scene"], q["fluid"]) == key]
        total = np.mean([q["total"] for q in same]) * n_steps / 60
        fluid = np.mean([q["fluid assembly"] + q["fluid solve"] + q["polymer stress"] for q in same]) * n_steps / 60
        full[key] = (total, fluid)
    return full


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20, help="steps per window (after)")
    parser.add_argument("--steps-before", type=int, default=5, help="steps per window with the fluid before (< 10)")
    parser.add_argument("--late", type=Path, default=REPO / "results" / "dpm" / "channel_el0" / "checkpoint.npz",
                        help="checkpoint of a channel_el0 run for the late window (skipped if absent)")
    parser.add_argument("--scenes", nargs="+", default=["channel_el0", "channel_el30"])
    parser.add_argument("--full-run", action="append", default=[],
                        help="'label=seconds' of a measured (part of a) full run, shown beside the extrapolation")
    parser.add_argument("--note", action="append", default=[], help="a line for the page, after the figures")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    before = fluid_module_before()
    windows = [("start", None)] + ([("late", args.late)] if args.late.exists() else [])
    rows, failed = [], []
    for name in args.scenes:
        scene = load_scene(scene_directory() / f"{name}.toml")
        for label, late in windows:
            # before: the scenes' preconditioner_reuse was 10 then
            output = None
            for module, steps, reuse in ((dpm.fluid, args.steps, scene["solver"]["preconditioner_reuse"]),
                                         (before, args.steps_before, 10)):
                try:
                    rows.append(timed_window(scene, module, steps, late, label, reuse, output))
                except module.FluidSolveError as error:
                    if module is dpm.fluid:
                        raise
                    failed.append(f"{name}, {label} window: the fluid of {BEFORE} failed on this state ({error}); "
                                  f"its full-run figure uses the other window only (from the start window: a lower bound, not comparable with the after row).")
                    print(failed[-1], flush=True)
                    continue
                output = rows[-1]["output"]
                print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()}, flush=True)
    full = full_run(rows)
    extra = [f"Measured: {label}: {seconds} s wall time." for label, seconds in
             (item.rsplit("=", 1) for item in args.full_run)]
    extra += failed + args.note
    if len(windows) == 1:
        extra.append("No late state was given: the extrapolation uses the first steps only (few parcels), "
                     "a lower bound.")
    write(rows, full, {"machine": machine(), "load_before": f"{load_before:.1f}",
                       "load_after": f"{os.getloadavg()[0]:.1f}", "extra": extra})


if __name__ == "__main__":
    main()
