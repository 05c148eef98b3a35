"""``dpm-settle``: run a settling scene, list the shipped scenes, print the scene keys.

    dpm-settle run SCENE.toml [--out DIR] [--end SECONDS] [--resume]
    dpm-settle list
    dpm-settle keys

Bad input (a malformed scene, particles inside walls, a time step too large for the contact
stiffness, a closure file of the wrong version or law) prints ``error: ...`` and exits with code 2
before anything is written.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from dpm._numba_cache import needs_compile
from vesuspend.provenance import atomic_write_json, json_default, provenance

#: cold compile of a scene's kernels, measured on a fresh clone (NOTES.md, issue 17)
COMPILE_TIME = {"none": "a few seconds", "mppic": "about 40 s", "dem_hertz": "about 30 s"}

UNITS = ("Units: SI throughout (m, s, kg, Pa, Pa s); x along the flow or the axis, z up. "
         "Scene keys and their units: `dpm-settle keys`.")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="dpm-settle", description="Euler-Lagrange settling of particles in "
                                     "Newtonian and Oldroyd-B fluids, drag from the exported closure. " + UNITS)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene", description="Run a scene file. " + UNITS)
    run.add_argument("scene", type=Path, help="scene TOML file (see `dpm-settle list`)")
    run.add_argument("--out", type=Path, default=None, help="output directory (default results/dpm/<scene name>)")
    run.add_argument("--end", type=float, default=None, help="end time in s (overrides time.end: a shorter run)")
    run.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.npz")
    run.add_argument("--quiet", action="store_true", help="no progress lines")
    run.add_argument("--closure", type=Path, default=None,
                     help="closure JSON from `drag-closure export` to use instead of the scene's drag.file "
                          "(its law must still be the scene's drag.law)")
    sub.add_parser("list", help="list the shipped scenes")
    sub.add_parser("keys", help="every scene section and key, with type, default and units")
    args = parser.parse_args(argv)
    try:
        if args.command == "list":
            from dpm.scene import list_scenes
            for name, description, path in list_scenes():
                print(f"{name:22s} {path}\n{'':22s} {description}")
        elif args.command == "keys":
            from dpm.scene import describe_schema
            print(describe_schema())
        else:
            return run_scene(args)
    except ValueError as exc:  # every input error of dpm (and of the closure it reads) is a ValueError
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def run_scene(args) -> int:
    from dpm.scene import build, load_scene
    from dpm.simulation import Simulation, load_checkpoint

    scene = load_scene(args.scene)
    if args.closure is not None:
        if scene["drag"]["model"] != "closure":
            raise ValueError(f"--closure needs drag.model = 'closure'; the scene has {scene['drag']['model']!r}")
        scene["drag"]["file"] = str(args.closure.resolve())
    model = scene["collisions"]["model"]
    # before build: preparing a collision model already runs (and compiles) some of its kernels
    if not args.quiet and needs_compile(model):
        print(f"compiling the dpm kernels for collisions.model = {model!r}, once: {COMPILE_TIME.get(model, '')} "
              f"on this 2-core machine; later runs load them from the cache", file=sys.stderr, flush=True)
    runner = build(scene)                     # every check happens here, before any output
    end = runner.end if args.end is None else args.end
    if not end > 0:
        raise ValueError(f"--end must be > 0 s, got {end}")
    out = args.out or Path("results") / "dpm" / scene.name
    checkpoint = out / "checkpoint.npz"
    state = runner.state
    if args.resume:
        if not checkpoint.exists():
            raise ValueError(f"--resume: no checkpoint at {checkpoint}")
        state = load_checkpoint(checkpoint, runner.solver.problem)
    output = scene["output"]
    recorder = Recorder(runner, out, output["vtk"], resumed_at=state.step if args.resume else None,
                        vtk_every=output["vtk_every"] or output["every"])
    started = time.perf_counter()
    timed = {}      # the wall clock after the first step: the ETA leaves out the first step's compile
    announced = {key: np.isfinite(state.stop[key]) for key in EVENTS}

    def progress(step, n_steps, state, report):
        if step == first_step + 1:
            timed.update(step=step, time=time.perf_counter())
        for key, text in EVENTS.items():
            if not announced[key] and np.isfinite(state.stop[key]):
                announced[key] = True
                if not args.quiet:
                    print(f"t = {state.stop[key]:.4g} s: {text(runner.stop, state)}", file=sys.stderr, flush=True)
        if args.quiet or not (step % output["every"] == 0 or step == n_steps):
            return
        now = time.perf_counter()
        elapsed = now - started
        rate = ((now - timed["time"]) / (step - timed["step"]) if step > timed["step"]
                else elapsed / max(step - first_step, 1))
        eta = rate * (n_steps - step)
        print(f"step {step}/{n_steps}  t = {state.time:.4g} s  parcels {state.particles.n}  "
              f"fluid {report['method']} {report['iterations']} it, residual {report['residual']:.1e}  "
              f"wall {elapsed:.1f} s, ETA {eta:.0f} s", file=sys.stderr, flush=True)

    first_step = state.step
    sim = Simulation(runner.solver, state, runner.dt, handlers=[(output["every"], recorder)],
                     checkpoint=(output["checkpoint_every"], checkpoint), progress=progress, stop=runner.stop)
    sim.run(end)
    written = recorder.write(out, state, sim.wall_time, end, output["figures"])
    for label, path in written.items():
        print(f"{label}: {path}")
    return 0


#: what the console says when the flow stops and when the bed comes to rest
EVENTS = {"flow_stop_time": lambda stop, state: "inflow stopped" + (
              f" (steady: h at x = {stop.station:.4g} m within {stop.tolerance * 1e3:.3g} mm over {stop.window:.4g} s)"
              if stop.flow_stop == "steady" else ""),
          "rest_time": lambda stop, state: f"at rest ({stop.rest_measure.replace('_', ' ')} below "
                                           f"{stop.rest_speed:.3g} m/s), the run ends"}


class Recorder:
    """Diagnostics at the output cadence, and the result files at the end.

    Each record is also appended to ``OUT/records.jsonl`` as it is made, so that a long run can be
    followed (and its history kept) while it runs; a resumed run reads back the records up to its
    checkpoint's step, so its result holds the whole history, as the straight run's does.
    """

    def __init__(self, runner, out: Path, vtk: bool, resumed_at: int | None = None, vtk_every: int = 1):
        from dpm.vtk import VTKSeries

        self.runner = runner
        self.log = Path(out) / "records.jsonl"
        self.records = [r for r in read_records(self.log) if r["step"] <= resumed_at] if resumed_at is not None else []
        self.log.parent.mkdir(parents=True, exist_ok=True)
        self.log.write_text("".join(json.dumps(r, default=json_default) + "\n" for r in self.records))
        self.vtk = VTKSeries(out, runner.solver.problem) if vtk else None
        self.vtk_every = vtk_every

    def __call__(self, state, report):
        from dpm.diagnostics import particle_counts

        if self.vtk is not None and (state.step % self.vtk_every == 0 or self.stopped_since_frame(state)):
            self.vtk(state)

        v = state.particles.v
        record = {**report, **particle_counts(state),
                  "mean_particle_velocity": v.mean(axis=0).tolist() if len(v) else [0.0, 0.0, 0.0],
                  "exchanged_momentum": state.exchanged_momentum.tolist(),
                  "drag_impulse": state.drag_impulse.tolist(),
                  "unbalanced_impulse": state.unbalanced_impulse.tolist(),
                  "fluid_fallbacks": state.counters["fluid_fallbacks"],
                  "eps_floored": state.counters["eps_floored"]}
        if self.runner.scene.has("annulus"):
            bed = self.annulus_bed(state)
            record.update(annulus_bed_height_m=bed["height_m"], annulus_bed_packing=bed["packing"])
        self.records.append(record)
        with self.log.open("a") as log:
            log.write(json.dumps(record, default=json_default) + "\n")

    def stopped_since_frame(self, state) -> bool:
        """True if the inflow stopped after the last VTK frame: h is read from the state at the stop
        (a steady stop falls on a record), so that frame is written whatever the cadence."""
        last = self.vtk.entries[-1][0] if self.vtk.entries else -np.inf
        return bool(state.stop["flow_stop_time"] > last)

    def annulus_bed(self, state) -> dict:
        """:func:`dpm.diagnostics.annulus_bed` of the state's particles over the box's length along the axis."""
        from dpm.diagnostics import annulus_bed

        an, grid = self.runner.scene["annulus"], self.runner.solver.problem.fluid.grid
        parts = state.particles
        length = float(grid.upper[an["axis"]] - grid.origin[an["axis"]])
        return annulus_bed(parts.x, parts.radius, parts.parcel_volume, an, length)

    def write(self, out: Path, state, wall_time: float, end: float, figures: bool) -> dict:
        from dpm.diagnostics import bed_height_profile, particle_counts, porosity_xz
        from dpm.scene import bed_window, flowing_level
        from dpm.simulation import atomic_savez

        run, problem = self.runner, self.runner.solver.problem
        if self.vtk is not None and (not self.vtk.entries or self.vtk.entries[-1][0] < state.time):
            self.vtk(state)                     # h0 is read from the last state
        grid = problem.fluid.grid
        window = bed_window(run.scene, grid)
        flowing = flowing_level(run.scene, grid, state.counters["initial_volume"])
        # h of the flowing bed at the flow stop, h0 of the collapsed bed at the end (at rest)
        x, h = bed_height_profile(grid, state.fluid.porosity, flowing, window)
        if state.flow_stopped:
            h = np.asarray(state.stop["h_at_stop"])
        _, h0 = bed_height_profile(grid, state.fluid.porosity, 0.5, window)
        fields = out / "fields.npz"
        atomic_savez(fields, porosity=state.fluid.porosity.reshape(grid.shape),
                     porosity_xz=porosity_xz(grid, state.fluid.porosity),
                     x_centres=grid.cell_centres(0), z_centres=grid.cell_centres(2), bed_x=x, h=h, h0=h0,
                     **{f"velocity_{c}": u for c, u in zip("uvw", state.fluid.velocity_on_grid(problem.fluid))})
        result = provenance(scene=run.scene.values, scene_file=str(run.scene.path), end_time_s=end,
                            final_time_s=state.time,
                            steps=state.step, dt_s=run.dt, wall_time_s=wall_time,
                            particle_counts=particle_counts(state), drag=problem.drag.report(),
                            fluid_solver={"method": run.solver.fluid_solver.method,
                                          "rtol": run.solver.fluid_solver.rtol},
                            particle_sort={"every_steps": run.solver.sort_every, "sorts": state.counters["sorts"]},
                            bed={"x_m": x, "h_m": h, "h0_m": h0, "flowing_level": flowing, "window_m": window,
                                 "h_time_s": state.stop["flow_stop_time"] if state.flow_stopped else state.time,
                                 "h0_time_s": state.time},
                            stop=stop_report(run, state), records=self.records)
        annulus = self.annulus_bed(state) if run.scene.has("annulus") else None
        if annulus is not None:
            result["annulus_bed"] = {**annulus, "time_s": state.time}
        written = {"result": out / "result.json", "fields": fields}
        if figures:
            written.update(plot(out, grid, state, x, h, h0, flowing, annulus))
        atomic_write_json(written["result"], result)
        return written


def read_records(path: Path) -> list:
    """The records of ``OUT/records.jsonl``, up to the first line a kill left unfinished; [] if none."""
    records = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                break
    return records


def stop_report(run, state):
    """The flow stop and the steady and rest criteria of a run: their settings, the times they were
    met (None: not met by the end) and their history at the output cadence; None without [stop]."""
    from dpm.scene import stokes_velocity
    from dpm.stopping import rest_measures

    stop, record = run.stop, state.stop
    if stop is None:
        return None

    def met(key):
        return None if np.isnan(record[key]) else record[key]
    final = rest_measures(state.particles.v, stop.gravity)
    report = {"flow_stop": stop.flow_stop, "flow_stop_time_s": met("flow_stop_time"),
              "ended_by": "rest criterion" if met("rest_time") is not None else "end time",
              "final_max_speed_m_s": final["max_speed"], "final_mean_settling_m_s": final["mean_settling"],
              "history": {"time_s": record["times"], "h_station_m": record["h_station"],
                          "max_speed_m_s": record["max_speed"], "mean_settling_m_s": record["mean_settling"],
                          "mean_displacement_m_s": record.get("mean_displacement", [])}}
    if stop.steady:
        report["steady"] = {"station_m": stop.station, "tolerance_m": stop.tolerance, "window_s": stop.window,
                            "level": stop.level, "met": met("steady_time") is not None,
                            "met_time_s": met("steady_time")}
    if stop.rest_speed is not None:
        report["rest"] = {"measure": stop.rest_measure, "speed_fraction": run.scene["stop"]["rest_speed_fraction"],
                          "u_stokes_m_s": stokes_velocity(run.scene),
                          "threshold_m_s": stop.rest_speed, "window_s": stop.rest_window, "after_s": stop.rest_after,
                          "met": met("rest_time") is not None, "met_time_s": met("rest_time")}
    return report


def plot(out: Path, grid, state, x, h, h0, flowing_level, annulus=None) -> dict:
    """eps_f(x, z) map, and the bed: h (at the flow stop) and h0 (at the end) along x with h at the
    steady station against time when the scene has a [stop] section, or the annulus's solid
    fraction profile with its bed height."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dpm.diagnostics import porosity_xz

    eps = porosity_xz(grid, state.fluid.porosity)
    fig, ax = plt.subplots(figsize=(8, 3))
    xe, ze = grid.face_coordinates(0), grid.face_coordinates(2)
    mesh = ax.pcolormesh(xe, ze, eps.T, vmin=0.35, vmax=1.0, cmap="viridis", shading="flat")
    fig.colorbar(mesh, ax=ax, label=r"$\epsilon_f$")
    ax.set_xlabel("x (m)"); ax.set_ylabel("z (m)")
    ax.set_title(f"porosity at t = {state.time:.3g} s")
    fig.tight_layout()
    paths = {"porosity figure": out / "porosity_xz.png", "bed height figure": out / "bed_height.png"}
    _save(fig, paths["porosity figure"])
    record = state.stop
    if annulus is not None:
        fig, ax = plt.subplots(figsize=(4, 4))
        ax.plot(annulus["profile"], np.asarray(annulus["z_m"]) * 1e3)
        if np.isfinite(annulus["height_m"]):
            ax.axhline(annulus["height_m"] * 1e3, ls="--", color="k",
                       label=f"bed {annulus['height_m'] * 1e3:.2f} mm, packing {annulus['packing']:.3f}")
            ax.legend()
        ax.set_xlabel(f"solid fraction (|y| < {annulus['band_m'] * 1e3:.3g} mm)")
        ax.set_ylabel("height above the outer wall's bottom (mm)")
    else:
        with_history = bool(record["h_station"])
        fig, axes = plt.subplots(1, 2 if with_history else 1, figsize=(11 if with_history else 6, 3), squeeze=False)
        ax = axes[0, 0]
        stopped = np.isfinite(record["flow_stop_time"])
        ax.plot(x, np.asarray(h) * 1e3, label=f"h (eps_bar = {flowing_level:.3f})"
                + (f", flow stop t = {record['flow_stop_time']:.4g} s" if stopped else ""))
        ax.plot(x, np.asarray(h0) * 1e3, "--", label=f"h0 (eps_bar = 0.5), t = {state.time:.4g} s")
        ax.set_xlabel("x (m)"); ax.set_ylabel("bed height (mm)"); ax.legend()
        if with_history:
            ax = axes[0, 1]
            ax.plot(record["times"], np.asarray(record["h_station"]) * 1e3, ".-", label="h at the steady station")
            for key, style, label in (("steady_time", ":", "steady"), ("flow_stop_time", "--", "flow stop"),
                                      ("rest_time", "-.", "at rest")):
                if np.isfinite(record[key]):
                    ax.axvline(record[key], ls=style, color="k", label=label)
            ax.set_xlabel("t (s)"); ax.set_ylabel("h (mm)"); ax.legend()
    fig.tight_layout()
    _save(fig, paths["bed height figure"])
    plt.close("all")
    return paths


def _save(fig, path: Path) -> None:
    from dpm.simulation import atomic_file
    atomic_file(path, lambda tmp: fig.savefig(tmp, dpi=120))


if __name__ == "__main__":
    sys.exit(main())
