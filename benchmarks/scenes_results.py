"""The seed's channel and annulus scenes beside ours (issue 16): figures and ``scenes.md``.

    python benchmarks/scenes_results.py RUN_DIR [RUN_DIR ...] [--scene RUN_DIR=SCENE.toml] --out benchmarks/

Each RUN_DIR is the ``--out`` folder of a ``dpm-settle run``. Its ``result.json`` gives the scene
(its name labels the run), the wall time, the particle counts and the stop record; its VTK series
(``grid.pvd``, ``particles.pvd``, read with pyvista) gives the states under flow and at the end.
A partial run (still going, or killed) has no ``result.json``: it is read at its last output
step, and ``--scene`` names its scene file. A run written without ``output.vtk`` is reported from ``result.json`` alone.

Channel runs (no ``[annulus]``), at the station x_s (the run's steady station, default 0.67 of the
box length: the seed's x = 0.67 m), with dpm.diagnostics' definitions (seed Eq. 20): eps_bar(z)
over [x_s - w/2, x_s + w/2] (w = ``output.bed_window``), the flowing bed height h where it rises
through 1 - phi_i (the state at the flow stop) and the settled height h0 where it rises through 0.5
(the state at the end). Figures, in the manner of the seed's:

- ``scenes_channel_porosity_yz.png`` (Fig. 11): eps_f(y, z) averaged over the window, with the
  parcels inside it, under flow (a) and after the flow stopped (b), one row a run;
- ``scenes_channel_eps_bar.png`` (Fig. 12(b-d)): eps_bar(z) at x_s; h and h0 against phi_i (El = 0);
  h and h0 along x (El = 0);
- ``scenes_channel_h_along_x.png`` (Fig. 14): h and h0 along x of every channel run, by El.

Annulus runs, at the last output step at or before t/tc = 1.2 (tc = R_o / U_Stokes, the seed's
reading time): ``scenes_annulus_<name>.png`` (Figs. 16, 17): the parcels within one diameter of the
mid-plane and the fluid velocity on it, coloured by the seed's -rho_f U_z a / eta_0 (a the sphere
radius; positive along gravity), and the bed height of dpm.diagnostics.annulus_bed beside the
seed's. Lengths in the page are mm, times s. Nothing here is run at test time from the seed's text:
its numbers are the constants below, each with its place in the paper.
"""
from __future__ import annotations

import argparse
import json
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from dpm.diagnostics import annulus_bed, bed_height_profile, crossing_height, section_porosity  # noqa: E402
from dpm.grid import Grid  # noqa: E402
from dpm.scene import annulus_solid, bed_window, stokes_velocity  # noqa: E402

#: The seed: C. Fernandes et al., Engineering with Computers 38 (2022), section 5.
SEED = "Fernandes et al. (2022)"
#: channel runs of seed section 5.1 (Figs. 11-12: phi_i at El = 0; Fig. 14: El = 0 and 30 at 0.05)
SEED_CHANNEL_RUNS = ((0.025, 0.0), (0.038, 0.0), (0.05, 0.0), (0.05, 30.0))
SEED_CHANNEL_LENGTH_M = 1.0
#: observation sections of seed Fig. 10 (x = 0.03, 0.34, 0.67 m), as fractions of the channel length
SEED_SECTIONS = (0.03, 0.34, 0.67)
#: final packed bed height of the annulus by El, mm: seed section 5.2, last paragraph ("4.5 mm for
#: the cases where El = 0 or El = 0.1 and for El = 5 is 3.5 mm"), read at t/tc ~ 1.2 (Figs. 16-17)
SEED_ANNULUS_BED_MM = {0.0: 4.5, 0.1: 4.5, 5.0: 3.5}
SEED_ANNULUS = {"outer_radius": 0.05, "inner_radius": 0.025, "count": 125000}
SEED_READ_TC = 1.2
#: the seed gives its channel's h and h0 only as plotted points (Figs. 12(c, d) and 14), in no table or text
SEED_CHANNEL_NUMBERS = "plotted only (Fig. 12(c), 12(d), 14); no value in the text"
#: the seed's finest channel mesh, cells along (x, y = W, z = H): M3 of section 5.1 / Table 3 (its
#: suspension runs' mesh is not stated); its annulus mesh is not stated either
SEED_CHANNEL_MESH = (10000, 12, 52)


# ---------------------------------------------------------------- reading a run

def read_series(pvd: Path) -> list:
    """(time s, file) of a .pvd time series, in time order."""
    rows = [(float(d.get("timestep")), pvd.parent / d.get("file")) for d in ET.parse(pvd).iter("DataSet")]
    return sorted(rows, key=lambda r: r[0])


def read_grid(path: Path):
    """The :class:`dpm.grid.Grid` of a .vtr file and its cell fields in dpm's order: porosity
    (n_cells,) flattened from (nx, ny, nz), velocity (nx, ny, nz, 3) m/s at the cell centres."""
    import pyvista

    mesh = pyvista.read(path)
    faces = [np.asarray(mesh.x), np.asarray(mesh.y), np.asarray(mesh.z)]
    shape = tuple(len(f) - 1 for f in faces)
    grid = Grid.from_box([f[0] for f in faces], [f[-1] for f in faces], shape)

    def ordered(name, k):                            # VTK orders cells x fastest
        return np.asarray(mesh.cell_data[name]).reshape(shape[2], shape[1], shape[0], k).transpose(2, 1, 0, 3)
    return grid, {"porosity": ordered("porosity", 1).reshape(-1), "velocity": ordered("velocity", 3)}


def read_particles(path: Path) -> dict:
    """Parcel positions x (n, 3) m, velocity v (n, 3) m/s, diameter d (n,) m and weight (n,) of a .vtp."""
    import pyvista

    mesh = pyvista.read(path)
    return {"x": np.asarray(mesh.points, float).reshape(-1, 3),
            **{k: np.asarray(mesh.point_data[k], float) for k in ("velocity", "diameter", "weight")}}


def frame_at(series: list, t: float):
    """The last (time, file) of ``series`` at or before t (s), within round-off; None if none."""
    before = [r for r in series if r[0] <= t * (1 + 1e-9) + 1e-12]
    return before[-1] if before else None


@dataclass
class Run:
    """One run directory: its scene values (by section), result.json (None while it runs) and VTK series."""
    path: Path
    scene: dict
    result: dict | None
    grids: list
    particles: list

    @classmethod
    def load(cls, path: Path, scene_file: Path | None = None) -> "Run":
        path = Path(path)
        result_file = path / "result.json"
        result = json.loads(result_file.read_text()) if result_file.is_file() else None
        if result is not None:
            scene = result["scene"]
        elif scene_file is not None:
            from dpm.scene import load_scene
            scene = load_scene(scene_file).values
        else:
            raise ValueError(f"{path}: no result.json (a partial run?); give its scene file with "
                             f"--scene {path}=SCENE.toml")
        series = [read_series(path / f) if (path / f).is_file() else [] for f in ("grid.pvd", "particles.pvd")]
        if result is None and not series[0]:
            raise ValueError(f"{path}: neither result.json nor a VTK series (grid.pvd): nothing to read")
        return cls(path, scene, result, *series)

    @property
    def name(self) -> str:
        return self.scene["scene"]["name"]

    @property
    def kind(self) -> str:
        return "annulus" if "annulus" in self.scene else "channel"

    @property
    def phi_i(self) -> float:
        injection = self.scene.get("injection")
        return float(injection["volume_fraction"]) if injection else float("nan")

    @property
    def elasticity(self) -> float:
        """El = Wi / Re of the scene (fluid.elasticity_number)."""
        return float(self.scene["fluid"]["elasticity_number"])

    @property
    def length(self) -> float:
        d = self.scene["domain"]
        return float(d["upper"][0] - d["lower"][0])

    @property
    def time(self) -> float:
        """The run's last time, s (the end, or the last output step of a partial run)."""
        if self.result is not None:
            return float(self.result["final_time_s"])
        return self.grids[-1][0]

    @property
    def flow_stop(self) -> float | None:
        """Time (s) the inflow stopped; None if it has not (a partial run: its last checkpoint's)."""
        if self.result is not None:
            return ((self.result.get("stop") or {})).get("flow_stop_time_s")
        checkpoint = self.path / "checkpoint.npz"
        if not checkpoint.is_file():
            return None
        with np.load(checkpoint) as z:
            t = json.loads(str(z["stop"]))["flow_stop_time"] if "stop" in z.files else float("nan")
        return t if np.isfinite(t) else None

    def status(self) -> str:
        if self.result is None:
            stopped = f", inflow stopped at {self.flow_stop:.4g} s" if self.flow_stop is not None else ""
            return f"partial: no result.json, last output t = {self.time:.4g} s{stopped}"
        stop = self.result.get("stop")
        return f"complete, t = {self.time:.4g} s" + (f", ended by the {stop['ended_by']}" if stop else "")

    def parcels(self) -> tuple[int, float]:
        """(parcels present, physical particles present) at the run's last time."""
        if self.particles:
            p = read_particles(self.particles[-1][1])
            return len(p["x"]), float(p["weight"].sum())
        n = self.result["particle_counts"]["present"]
        return n, n * self.parcel_weight

    @property
    def parcel_weight(self) -> float:
        """Particles per parcel: the injection's, else the initial particles'."""
        return float((self.scene.get("injection") or self.scene["particles"])["parcel_weight"])


# ---------------------------------------------------------------- channel

@dataclass
class ChannelState:
    """One state of a channel run: time (s), grid, porosity and the .vtp of its parcels (or None)."""
    time: float
    grid: Grid
    porosity: np.ndarray
    particles: Path | None


def channel_states(run: Run) -> dict:
    """``flow``: the state at the flow stop, or the last one while the flow runs; ``rest``: the last
    state once the flow has stopped, else None. Both None without VTK output."""
    if not run.grids:
        return {"flow": None, "rest": None}

    def state(t):
        frame = frame_at(run.grids, t)
        if frame is None:
            return None
        t_frame, path = frame
        grid, fields = read_grid(path)
        vtp = frame_at(run.particles, t_frame)
        return ChannelState(t_frame, grid, fields["porosity"], vtp[1] if vtp and vtp[0] == t_frame else None)
    if run.flow_stop is None:
        return {"flow": state(run.time), "rest": None}
    return {"flow": state(run.flow_stop), "rest": state(run.time)}


def station(run: Run) -> float:
    """x_s (m): the run's steady station, else 0.67 of the box length from x- (the seed's 0.67 m)."""
    steady = ((run.result or {}).get("stop") or {}).get("steady") or {}
    return steady.get("station_m") or run.scene["domain"]["lower"][0] + 0.67 * run.length


def window(run: Run) -> float:
    """The Eq. 20 window (m): output.bed_window, or the box height."""
    d = run.scene["domain"]
    return bed_window(run.scene, Grid.from_box(d["lower"], d["upper"], d["cells"]))


def flowing_level(run: Run) -> float:
    """eps_bar of h: the run's record of 1 - phi_i, else 1 - injection.volume_fraction."""
    return run.result["bed"]["flowing_level"] if run.result else 1.0 - run.phi_i


def eps_bar(run: Run, state: ChannelState) -> tuple[np.ndarray, np.ndarray]:
    """(z above the bottom m, eps_bar(z)) at the station (seed Eq. 20, dpm.diagnostics.section_porosity)."""
    g = state.grid
    return g.cell_centres(2) - g.origin[2], section_porosity(g, state.porosity, station(run), window(run))


def channel_summary(run: Run) -> dict:
    """h and h0 at the station and along x (m), with their states' times; from the VTK states, or
    from result.json's bed record (along x only) without them. h is nan where no state gives it."""
    level = flowing_level(run)
    states = channel_states(run)
    out = {"states": states, "level": level, "h": float("nan"), "h0": float("nan"),
           "x": np.array([]), "h_x": np.array([]), "h0_x": np.array([]), "h_time": None, "h0_time": None}
    if states["flow"] is not None:
        s = states["flow"]
        z, e = eps_bar(run, s)
        out.update(h=crossing_height(z, e, level), h_time=s.time)
        out["x"], out["h_x"] = bed_height_profile(s.grid, s.porosity, level, window(run))
        if states["rest"] is not None:
            s = states["rest"]
            z, e = eps_bar(run, s)
            out.update(h0=crossing_height(z, e, 0.5), h0_time=s.time)
            out["h0_x"] = bed_height_profile(s.grid, s.porosity, 0.5, window(run))[1]
    elif run.result is not None:
        bed = run.result["bed"]
        out.update(x=np.asarray(bed["x_m"]), h_x=np.asarray(bed["h_m"]), h_time=bed["h_time_s"])
        out["h"] = float(np.interp(station(run), out["x"], out["h_x"]))
        if run.flow_stop is not None:
            out.update(h0_x=np.asarray(bed["h0_m"]), h0_time=bed["h0_time_s"])
            out["h0"] = float(np.interp(station(run), out["x"], out["h0_x"]))
    return out


# ---------------------------------------------------------------- annulus

def annulus_summary(run: Run) -> dict:
    """The state at the last output step at or before t/tc = 1.2 (or the last one): its time,
    t/tc, parcels, fluid grid and velocity, and the bed of dpm.diagnostics.annulus_bed."""
    an = run.scene["annulus"]
    tc = an["outer_radius"] / stokes_velocity(run.scene)
    out = {"tc": tc, "bed": None, "time": None}
    if run.particles:
        t, vtp = frame_at(run.particles, SEED_READ_TC * tc) or run.particles[0]
        p = read_particles(vtp)
        axis = an["axis"]
        d = run.scene["domain"]
        length = float(d["upper"][axis] - d["lower"][axis])
        volume = p["weight"] * np.pi / 6 * p["diameter"] ** 3
        out.update(time=t, particles=p, bed=annulus_bed(p["x"], p["diameter"] / 2, volume, an, length))
        grid_frame = frame_at(run.grids, t)
        if grid_frame is not None and grid_frame[0] == t:
            out["grid"], fields = read_grid(grid_frame[1])
            out["velocity"] = fields["velocity"]
    elif run.result is not None and "annulus_bed" in run.result:
        out.update(time=run.result["annulus_bed"]["time_s"], bed=run.result["annulus_bed"])
    out["t_over_tc"] = out["time"] / tc if out["time"] is not None else float("nan")
    return out


def same_geometry(run: Run, spec: dict) -> bool:
    an, pa = run.scene["annulus"], run.scene["particles"]
    return (np.isclose(an["outer_radius"], spec["outer_radius"]) and np.isclose(an["inner_radius"], spec["inner_radius"])
            and pa["count"] == spec["count"])


# ---------------------------------------------------------------- figures

def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=100)
    _plt().close(fig)
    return path


def _label(run: Run) -> str:
    phi = f"phi_i {run.phi_i:g}, " if run.kind == "channel" else ""
    return f"{run.name} ({phi}El {run.elasticity:g})"


def figure_porosity_yz(runs, summaries, out: Path) -> Path:
    """Seed Fig. 11: eps_f(y, z) over the window at the station, under flow and after the stop."""
    plt = _plt()
    fig, axes = plt.subplots(len(runs), 2, figsize=(6.5, 2.6 * len(runs)), squeeze=False)
    for row, (run, s) in enumerate(zip(runs, summaries)):
        for col, key in enumerate(("flow", "rest")):
            ax, state = axes[row, col], s["states"][key]
            ax.set_title(f"({'ab'[col]}) {run.name}: " + (f"t = {state.time:.4g} s" if state else "no state"),
                         fontsize=8)
            if state is None:
                ax.text(0.5, 0.5, "flow not stopped" if key == "rest" and s["states"]["flow"] else "no VTK output",
                        ha="center", va="center", transform=ax.transAxes)
                ax.set_axis_off()
                continue
            g, xs, w = state.grid, station(run), window(run)
            inside = np.abs(g.cell_centres(0) - xs) <= 0.5 * w
            eps = state.porosity.reshape(g.shape)[inside].mean(axis=0)
            mesh = ax.pcolormesh(g.face_coordinates(1) * 1e3, (g.face_coordinates(2) - g.origin[2]) * 1e3, eps.T,
                                 vmin=0.35, vmax=1.0, cmap="jet_r", shading="flat")
            if state.particles is not None:
                x = read_particles(state.particles)["x"]
                x = x[np.abs(x[:, 0] - xs) <= 0.5 * w]
                x = x[:: max(1, len(x) // 3000)]                  # a few thousand dots show the bed
                ax.plot(x[:, 1] * 1e3, (x[:, 2] - g.origin[2]) * 1e3, ".", ms=1, color="k", alpha=0.5)
            ax.set_aspect("equal")
            ax.set_xlabel("y (mm)", fontsize=8)
            ax.set_ylabel("z (mm)", fontsize=8)
            fig.colorbar(mesh, ax=ax, label=r"$\epsilon_f$")
    fig.suptitle(f"porosity over [x_s - w/2, x_s + w/2] at x_s = 0.67 L (a) under flow, (b) after the stop", fontsize=9)
    fig.tight_layout()
    return _save(fig, out / "scenes_channel_porosity_yz.png")


def figure_eps_bar(runs, summaries, out: Path) -> Path:
    """Seed Fig. 12(b-d): eps_bar(z) at the station; h, h0 against phi_i; h, h0 along x (El = 0)."""
    plt = _plt()
    fig, (b, c, d) = plt.subplots(1, 3, figsize=(13, 3.8))
    for k, (run, s) in enumerate(zip(runs, summaries)):
        color, when = f"C{k}", "" if run.flow_stop is not None else " (flow running)"
        for key, style in (("flow", "-"), ("rest", "--")):
            state = s["states"][key]
            if state is not None:
                z, e = eps_bar(run, state)
                b.plot(e, z * 1e3, style, color=color, label=f"{run.name}, t = {state.time:.4g} s{when}")
        b.axvline(s["level"], color=color, ls=":", lw=0.8)
        if run.elasticity != 0:
            continue
        for key, marker, fill in (("h", "o", color), ("h0", "s", "none")):
            if np.isfinite(s[key]):
                c.plot(run.phi_i, s[key] * 1e3, marker, color=color, mfc=fill, label=f"{run.name} {key}{when}")
        d.plot(s["x"], s["h_x"] * 1e3, "-", color=color, label=f"{run.name} h{when}")
        if len(s["h0_x"]):
            d.plot(s["x"], s["h0_x"] * 1e3, "--", color=color, label=f"{run.name} h0")
    b.axvline(0.5, color="k", ls=":", lw=0.8)
    b.set(xlabel=r"$\bar\epsilon_f$ at x = 0.67 L", ylabel="z (mm)", xlim=(0.3, 1.02),
          title="(b) eps_bar(z): flow (-), at rest (--); levels (:)")
    phi_max = max([0.05] + [r.phi_i for r in runs if np.isfinite(r.phi_i)])
    c.set(xlabel=r"$\phi_i$", ylabel="bed height (mm)", xlim=(0, 1.2 * phi_max),
          title="(c) h (o), h0 (s) at x = 0.67 L, El = 0")
    c.set_ylim(bottom=0)
    d.set(xlabel="x (m)", ylabel="bed height (mm)", title="(d) h (-), h0 (--) along x, El = 0")
    for ax in (b, c, d):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    fig.tight_layout()
    return _save(fig, out / "scenes_channel_eps_bar.png")


def figure_h_along_x(runs, summaries, out: Path) -> Path:
    """Seed Fig. 14: h and h0 along x of every channel run, by El."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for k, (run, s) in enumerate(zip(runs, summaries)):
        running = "" if run.flow_stop is not None else f" at t = {s['h_time']:.4g} s (flow running)"
        ax.plot(s["x"], s["h_x"] * 1e3, "-", color=f"C{k}", label=f"h, {_label(run)}{running}")
        if len(s["h0_x"]):
            ax.plot(s["x"], s["h0_x"] * 1e3, "--", color=f"C{k}", label=f"h0, {_label(run)}")
    ax.set(xlabel="x (m)", ylabel="bed height (mm)", title="h (under flow) and h0 (at rest) along x")
    if ax.lines:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, out / "scenes_channel_h_along_x.png")


def figure_annulus(run: Run, s: dict, out: Path) -> Path:
    """Seed Figs. 16-17: parcels within one diameter of the mid-plane at the first output (a) and
    at the reading time (b), and the fluid velocity on the mid-plane (c), coloured by
    -rho_f U_z a / eta_0 (positive along gravity), with the annulus walls."""
    plt = _plt()
    an, fl, pa = run.scene["annulus"], run.scene["fluid"], run.scene["particles"]
    axis, centre = an["axis"], np.asarray(an["centre"], float)
    across = 1 - axis                                  # horizontal across the axis; z is vertical
    scale = fl["density"] * pa["diameter"] / 2 / fl["viscosity"]     # -rho_f U_z a / eta_0 per (m/s)
    colours = {"cmap": "jet", "vmin": -1.5 * scale * stokes_velocity(run.scene),
               "vmax": 1.5 * scale * stokes_velocity(run.scene)}
    mid = 0.5 * (run.scene["domain"]["lower"][axis] + run.scene["domain"]["upper"][axis])
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.4))
    first = run.particles[0]
    for ax, (t, p), tag in ((axes[0], (first[0], read_particles(first[1])), "a"),
                            (axes[1], (s["time"], s["particles"]), "b")):
        near = np.abs(p["x"][:, axis] - mid) < pa["diameter"]
        art = ax.scatter(p["x"][near, across] * 1e3, p["x"][near, 2] * 1e3, s=2,
                         c=-scale * p["velocity"][near, 2], **colours)
        ax.set_title(f"({tag}) parcels, t/tc = {t / s['tc']:.3g}", fontsize=9)
    fig.colorbar(art, ax=axes[1], label=r"$-\rho_f (U_z)_p a / \eta_0$")
    if "grid" in s:
        g = s["grid"]
        n = g.shape[axis]
        w = s["velocity"][..., 2]
        w = np.take(w, [n // 2] if n % 2 else [n // 2 - 1, n // 2], axis=axis).mean(axis=axis)   # at the mid-plane
        yy, zz = np.meshgrid(g.cell_centres(across), g.cell_centres(2), indexing="ij")
        point = [np.full_like(yy, mid), yy, zz] if axis == 0 else [yy, np.full_like(yy, mid), zz]
        w = np.where(annulus_solid(an)(*point) > 0, -scale * w, np.nan)
        art = axes[2].pcolormesh(g.face_coordinates(across) * 1e3, g.face_coordinates(2) * 1e3, w.T,
                                 shading="flat", **colours)
        fig.colorbar(art, ax=axes[2], label=r"$-\rho_f U_z a / \eta_0$")
    axes[2].set_title(f"(c) fluid on the mid-plane, t/tc = {s['t_over_tc']:.3g}", fontsize=9)
    angle = np.linspace(0, 2 * np.pi, 200)
    for ax in axes:
        for r in (an["inner_radius"], an["outer_radius"]):
            ax.plot((centre[across] + r * np.cos(angle)) * 1e3, (centre[2] + r * np.sin(angle)) * 1e3, "k", lw=0.8)
        ax.set_aspect("equal")
        ax.set(xlabel="xy"[across] + " (mm)", ylabel="z (mm)")
    fig.suptitle(f"{_label(run)}: parcels within d of the mid-plane; fluid on it", fontsize=10)
    fig.tight_layout()
    return _save(fig, out / f"scenes_annulus_{run.name}.png")


# ---------------------------------------------------------------- trends and the page

def _mm(value) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value * 1e3:.3f}"


def _rises(values) -> bool:
    return bool(np.all(np.diff(values) > 0))


def channel_trends(runs, summaries) -> list:
    """(trend, seed's place, verdict) of the seed's channel trends, point by point, over the finished
    runs of the seed's 1 m channel (shorter pieces have no seed counterpart)."""
    settled = [(r, s) for r, s in zip(runs, summaries) if r.result is not None and r.flow_stop is not None
               and np.isfinite(s["h0"]) and np.isclose(r.length, SEED_CHANNEL_LENGTH_M)]
    newtonian = sorted([(r, s) for r, s in settled if r.elasticity == 0], key=lambda rs: rs[0].phi_i)
    rows = []
    for key, name in (("h", "h"), ("h0", "h0")):
        phis = [r.phi_i for r, _ in newtonian]
        if len(set(phis)) < 2:
            verdict = (f"not checked: {len(newtonian)} finished El = 0 run(s) of the 1 m channel through the flow stop, two phi_i needed"
                       + _missing_note(runs))
        else:
            values = [s[key] for _, s in newtonian]
            text = ", ".join(f"{p:g}: {v * 1e3:.3f} mm" for p, v in zip(phis, values))
            verdict = ("holds" if _rises(values) else "does not hold") + f" ({text})"
        rows.append((f"{name} rises with phi_i at x = 0.67 L (El = 0)", "Figs. 11, 12(c)", verdict))
    for key, name in (("h_x", "h"), ("h0_x", "h0")):
        if not newtonian:
            rows.append((f"{name} rises along x (El = 0)", "Figs. 10, 12(d), 14",
                         "not checked: no finished El = 0 run of the 1 m channel through the flow stop" + _missing_note(runs)))
        for r, s in newtonian:
            at = [np.interp(f * r.length + r.scene["domain"]["lower"][0], s["x"], s[key]) for f in SEED_SECTIONS]
            text = ", ".join(f"{f:g} L: {v * 1e3:.3f} mm" for f, v in zip(SEED_SECTIONS, at))
            rows.append((f"{name} rises along x (El = 0), {r.name}", "Figs. 10, 12(d), 14",
                         ("holds" if _rises(at) else "does not hold") + f" ({text})"))
    if not settled:
        rows.append(("h0 < h (the bed collapses when the flow stops)", "section 5.1, Fig. 11",
                     "not checked: no finished run of the 1 m channel through the flow stop" + _missing_note(runs)))
    for r, s in settled:
        bed = s["h_x"] > 0
        below = int(np.sum(s["h0_x"][bed] < s["h_x"][bed]))
        rows.append((f"h0 < h, {r.name}", "section 5.1, Fig. 11",
                     ("holds" if s["h0"] < s["h"] else "does not hold")
                     + f" at x = 0.67 L ({s['h0'] * 1e3:.3f} < {s['h'] * 1e3:.3f} mm); "
                       f"h0 < h at {below} of the {int(bed.sum())} stations with a bed"))
    return rows


def _missing_note(runs) -> str:
    partial = [r.name for r in runs if r.result is None]
    return f" ({', '.join(partial)}: partial, no result.json)" if partial else ""


def annulus_trend(runs, summaries) -> tuple:
    """The seed's elasticity trend: a thinner bed at El = 5 than at El = 0 and 0.1, among runs of
    one geometry read at t/tc >= 1.2."""
    place = "section 5.2, Fig. 17"
    trend = "elasticity gives a thinner annulus bed (El = 5 below El = 0, 0.1)"
    read = [(r, s) for r, s in zip(runs, summaries)
            if s["bed"] is not None and s["t_over_tc"] >= SEED_READ_TC - 0.05 and r.result is not None]
    for spec_name, spec in (("the seed's annulus", SEED_ANNULUS),):
        group = {r.elasticity: s["bed"]["height_m"] for r, s in read if same_geometry(r, spec)}
        if 5.0 in group and ({0.0, 0.1} & set(group)):
            thin = all(group[5.0] < group[e] for e in (0.0, 0.1) if e in group)
            text = ", ".join(f"El {e:g}: {h * 1e3:.2f} mm" for e, h in sorted(group.items()))
            return trend, place, ("holds" if thin else "does not hold") + f" ({spec_name}: {text})"
    have = ", ".join(f"{r.name} at t/tc = {s['t_over_tc']:.2f}" for r, s in zip(runs, summaries)) or "none"
    return trend, place, ("not checked: needs the seed's annulus at El = 5 and at El = 0 or 0.1, each to "
                          f"t/tc = 1.2 (annulus runs given: {have})")


def page(runs, channel, annulus, figures, command, notes=()) -> str:
    lines = [f"# The seed's scenes beside ours (issue 16)", "",
             f"Written by `{command}` (benchmarks/scenes_results.py). The seed: {SEED}, section 5. "
             "Bed heights with dpm.diagnostics' definitions (module docstring of the script); mm, s.", "",
             *[f"**Note:** {n}" for n in notes], *([""] if notes else []),
             "## Runs", "",
             "| run | directory | what | status | phi_i | El | wall time (s) | parcels | particles |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        n, physical = r.parcels()
        wall = f"{r.result['wall_time_s']:.0f}" if r.result else "not recorded (partial)"
        phi = f"{r.phi_i:g}" if np.isfinite(r.phi_i) else "-"
        lines.append(f"| {r.name} | `{r.path}` | {r.scene['scene']['description']} | {r.status()} | "
                     f"{phi} | {r.elasticity:g} | {wall} | {n:,} | {physical:,.0f} |")
    ch_runs = [r for r in runs if r.kind == "channel"]
    lines += ["", "## Channel (seed section 5.1)", ""]
    for phi, el in SEED_CHANNEL_RUNS:
        match = [r for r in ch_runs if np.isclose(r.phi_i, phi) and np.isclose(r.elasticity, el)
                 and np.isclose(r.length, SEED_CHANNEL_LENGTH_M)]
        state = ", ".join(f"{r.name}: {r.status()}" for r in match) if match else "**not run** (no run directory given)"
        lines.append(f"- seed run phi_i = {phi:g}, El = {el:g} (1 m channel): {state}")
    lines += ["", f"The seed's h and h0: {SEED_CHANNEL_NUMBERS}, so no seed number stands beside ours here. "
              "h is read at the flow stop, h0 at the end; a run whose flow has not stopped has no h0, and its h "
              "is that of its last output step, not a steady one.", "",
              "| run | phi_i | El | x_s (m) | h (mm) | at t (s) | h0 (mm) | at t (s) | seed h, h0 |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r, s in zip(ch_runs, channel):
        h_when = "-" if s["h_time"] is None else f"{s['h_time']:.4g}" + ("" if r.flow_stop else " (flow running)")
        h0_when = "-" if s["h0_time"] is None else f"{s['h0_time']:.4g}" + ("" if r.result else " (not yet at rest)")
        h0 = _mm(s["h0"])
        rest = s["states"]["rest"]
        if rest is not None and s["h0"] == 0 and s["h"] > 0:      # a bed, but no cell as dense as 0.5
            h0 += f" (bottom cell eps_bar {eps_bar(r, rest)[1][0]:.3f} > 0.5)"
        lines.append(f"| {r.name} | {r.phi_i:g} | {r.elasticity:g} | {station(r):.4g} | {_mm(s['h'])} | {h_when} | "
                     f"{h0} | {h0_when} | plotted only |")
    lines += [""] + [f"![{f.stem}]({f.name})" for f in figures if "channel" in f.name]
    an_runs = [r for r in runs if r.kind == "annulus"]
    lines += ["", "## Annulus (seed section 5.2)", "",
              f"Seed: bed {', '.join(f'{v} mm at El = {k:g}' for k, v in SEED_ANNULUS_BED_MM.items())} "
              "(section 5.2, last paragraph), in the seed's annulus (R_i 25 mm, R_o 50 mm, 125,000 spheres) at t/tc ~ 1.2.", "",
              "| El | seed bed (mm) | our run | t/tc | bed (mm) | packing |", "|---|---|---|---|---|---|"]
    for el, seed_mm in SEED_ANNULUS_BED_MM.items():
        match = [(r, s) for r, s in zip(an_runs, annulus) if same_geometry(r, SEED_ANNULUS) and np.isclose(r.elasticity, el)]
        if not match:
            lines.append(f"| {el:g} | {seed_mm} | **not run** | - | - | - |")
        for r, s in match:
            lines.append(f"| {el:g} | {seed_mm} | {r.name} | {s['t_over_tc']:.3g} | {_mm(s['bed']['height_m'])} | "
                         f"{s['bed']['packing']:.3f} |")
    for r, s in zip(an_runs, annulus):
        if not same_geometry(r, SEED_ANNULUS) and s["bed"] is not None:
            an = r.scene["annulus"]
            lines.append(f"| {r.elasticity:g} | none: not the seed's annulus (R_o {an['outer_radius'] * 1e3:g} mm, "
                         f"{r.scene['particles']['count']:,} spheres) | {r.name} | {s['t_over_tc']:.3g} | "
                         f"{_mm(s['bed']['height_m'])} | {s['bed']['packing']:.3f} |")
    lines += [""] + [f"![{f.stem}]({f.name})" for f in figures if "annulus" in f.name]
    lines += ["", "## The seed's trends, point by point", "", "| trend | seed | ours |", "|---|---|---|"]
    for trend, place, verdict in channel_trends(ch_runs, channel) + [annulus_trend(an_runs, annulus)]:
        lines.append(f"| {trend} | {place} | {verdict} |")
    lines += ["", "## What could set ours apart from the seed's (each run's own record)", "",
              f"The seed's finest channel mesh has {' x '.join(map(str, SEED_CHANNEL_MESH))} cells along x, W, H "
              "(M3, section 5.1, Table 3; the mesh of its suspension runs is not stated; its annulus mesh neither). "
              "The closure (seed Eq. 15) was fitted on phi <= 0.2, Wi <= 4; a bed is denser.", "",
              "| run | cells (x, y, z) | collisions | parcel weight | drag evaluations beyond the closure's range |",
              "|---|---|---|---|---|"]
    for r in runs:
        drag = (r.result or {}).get("drag", {})
        beyond = (f"{drag['out_of_range'] / drag['evaluations']:.1%} of {drag['evaluations']:,} "
                  f"({r.scene['drag']['policy'] or 'file policy'})" if drag.get("evaluations") else "not recorded (partial)")
        lines.append(f"| {r.name} | {' x '.join(map(str, r.scene['domain']['cells']))} | "
                     f"{r.scene['collisions']['model']} | {r.parcel_weight:g} | {beyond} |")
    lines += ["", "Wall time is result.json's `wall_time_s`: a resumed run's counts its last process only."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", type=Path, help="dpm-settle run directories")
    parser.add_argument("--scene", action="append", default=[], metavar="RUN_DIR=SCENE.toml",
                        help="the scene file of a partial run (it has no result.json)")
    parser.add_argument("--out", type=Path, required=True, help="folder of scenes.md and the figures")
    parser.add_argument("--note", action="append", default=[], help="a sentence put at the head of the page")
    args = parser.parse_args(argv)
    try:
        scene_files = {}
        for item in args.scene:
            run_dir, sep, scene_file = item.partition("=")
            if not sep:
                raise ValueError(f"--scene {item!r}: expected RUN_DIR=SCENE.toml")
            scene_files[Path(run_dir).resolve()] = Path(scene_file)
        runs = [Run.load(p, scene_files.get(p.resolve())) for p in args.runs]
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    ch_runs = [r for r in runs if r.kind == "channel"]
    channel = [channel_summary(r) for r in ch_runs]
    annulus = [annulus_summary(r) for r in runs if r.kind == "annulus"]
    figures = []
    if ch_runs:
        figures += [figure_porosity_yz(ch_runs, channel, args.out), figure_eps_bar(ch_runs, channel, args.out),
                    figure_h_along_x(ch_runs, channel, args.out)]
    figures += [figure_annulus(r, s, args.out) for r, s in zip([r for r in runs if r.kind == "annulus"], annulus)
                if "particles" in s]
    command = "python benchmarks/scenes_results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    text = page(runs, channel, annulus, figures, command, args.note)
    (args.out / "scenes.md").write_text(text)
    for path in figures + [args.out / "scenes.md"]:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
