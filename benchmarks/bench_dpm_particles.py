"""Particle throughput of dpm/: the MPPIC path, the DEM path, the collision-free DPM path and the
bare push, at 1e5 and 1e6 particles on 1 and 2 threads, next to MPPICFoam, DPMFoam and LIGGGHTS
(benchmarks/peers) and the machine's memory bandwidth, all measured in this one run.

Paths (one "particle-step" = one particle advanced by one fluid step; DEM: by one DEM step):
- MPPIC: the settling box of benchmarks/peers (64 x 64 x 16 cells of 0.25 mm, glass in
  glycerol/water, gravity -y), parcels standing for 2.5 spheres (phi 0.05): fluid velocity
  interpolated from MAC faces, a phi-dependent drag law per parcel ((1 - phi)^-3.65, a power as
  the closures are), the "mppic" model (deposit of 6 moments, packing stress, damping, isotropy,
  exact drag push), the drag deposited on the faces (S_p); cell sort every 20 steps. The work
  MPPICFoam's profiled ``cloud::solve`` does.
- DPM: the same box, one sphere per parcel (phi 0.02), model "none": what DPMFoam's does.
- DEM: the packed bed of benchmarks/peers (jittered simple cubic lattice of touching d = 200 um
  spheres, periodic in x and y on a Hertzian floor, E 5 MPa, e 0.9, mu 0.5, dt 0.1 Rayleigh time,
  skin 0.1 d), settled, then timed: "dem_hertz" sub-steps. LIGGGHTS runs the same bed.
- push: :func:`dpm.kernels.push` alone, its bandwidth counted as the 184 bytes per particle it
  must read and write, against a STREAM-like triad (a = b + s c, 24 B per element) timed here.

Each MPPIC, DPM and DEM figure is the median of three successive timed repeats (the push and the
triad: the best of five); each peer is the median of three runs of several seconds of timed
steps (its own figure spread by 50% between runs on this VM).

Writes benchmarks/dpm_particles.md, .csv and .png, and the peers' records of the run to
benchmarks/peers/peers.csv, .md and .json. Run:
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_dpm_particles.py [--quick] [--no-peers]
"""
from __future__ import annotations

import argparse
import csv
import io
import os
import resource
import sys
import time
from pathlib import Path

import numba
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from dpm import kernels  # noqa: E402
from dpm.collisions import ParticleForcing, make_collision_model  # noqa: E402
from dpm.grid import Grid  # noqa: E402
from dpm.particles import Particles  # noqa: E402
from dpm.walls import Plane, Walls  # noqa: E402
from vesuspend.provenance import atomic_write_json, atomic_write_text, provenance  # noqa: E402

SEED = 6
SORT_EVERY = 20
REPEATS = 3                # timed repeats of each MPPIC, DPM and DEM measurement; the median is reported
PEER_REPEATS = 3           # runs of each peer; the run with the median throughput is reported
PUSH_BYTES = 184           # x, v, uf, accel (3 each), inv_tau, mass read; x, v, drag (3 each) written
GRAVITY = 9.81
# the settling box of benchmarks/peers/openfoam_case.py
BOX_CELLS, BOX_CELL = (64, 64, 16), 2.5e-4
ETA, RHO_F, RHO_P, D_P = 0.1, 1220.0, 2540.0, 73e-6


def _load_peers():
    try:
        from peers import run_peers
    except ImportError as exc:        # part C's folder not there: report our numbers alone
        return None, f"benchmarks/peers not importable ({exc})"
    return run_peers, None


# --- scenes ------------------------------------------------------------------------------------
def settling_box(n, phi, rng):
    """Parcels at random in the peers' settling box, each standing for the spheres that give phi."""
    grid = Grid((0, 0, 0), (BOX_CELL,) * 3, BOX_CELLS, (False, False, False))
    extent = grid.upper
    weight = phi * np.prod(extent) / (n * np.pi / 6 * D_P ** 3)
    x = D_P + rng.random((n, 3)) * (extent - 2 * D_P)
    return grid, Particles(x, d=D_P, rho=RHO_P, weight=weight)


def drag_law(phi, inv_tau):
    """The box's phi-dependent drag law, in place on ``inv_tau`` (1/s) with no temporaries:
    ``inv_tau = 18 eta / (rho_p d^2) (1 - min(phi, 0.6))^-3.65`` per parcel. numpy's vector
    power (0.5 ms at 1e5 here) rather than a Numba loop, whose scalar pow costs 3x that."""
    np.minimum(phi, 0.6, out=inv_tau)
    np.subtract(1.0, inv_tau, out=inv_tau)
    np.power(inv_tau, -3.65, out=inv_tau)
    np.multiply(inv_tau, 18.0 * ETA / (RHO_P * D_P ** 2), out=inv_tau)


class BoxStep:
    """One particle step of the settling box: interpolate, drag law, collision model, S_p; the
    per-parcel work arrays (phi, U_f, inv_tau, the constant buoyant gravity) allocated once."""

    def __init__(self, model, grid, p, uvw):
        self.model, self.grid, self.p = model, grid, p
        self.faces = [comp[..., None] for comp in uvw]
        self.phi, self.uf = np.zeros((p.n, 1)), np.empty((p.n, 1, 3))
        self.inv_tau = np.empty(p.n)
        self.accel = np.zeros((p.n, 3))
        self.accel[:, 1] = -GRAVITY * (1.0 - RHO_F / RHO_P)
        self.forcing = ParticleForcing(self.uf[:, 0, :], self.inv_tau, self.accel)
        self.theta = np.empty(grid.shape + (1,))
        self.s_p = tuple(np.empty(kernels.face_shape(grid, a) + (1,)) for a in range(3))

    def __call__(self, dt):
        """Advance the parcels by ``dt`` (s); returns S_p, minus the drag (N) deposited on the
        three MAC face fields (the same arrays every step)."""
        grid, p, theta = self.grid, self.p, getattr(self.model, "theta", None)
        if theta is not None:
            np.copyto(self.theta[..., 0], theta)
            kernels.gather(self.theta, *self.faces, p.x, *grid.as_arrays(), self.phi, self.uf)
        else:
            kernels.gather(kernels.NO_FIELDS, *self.faces, p.x, *grid.as_arrays(), kernels._NO_CELL_ROWS, self.uf)
        drag_law(self.phi[:, 0], self.inv_tau)
        drag = self.model.advance(p, grid, self.forcing, dt)
        for field in self.s_p:
            field.fill(0.0)
        kernels.DepositionPlan(grid, p.x).scatter(grid, faces=self.s_p, mac_q=drag[:, None, :])
        for field in self.s_p:     # -(sum of f) is exactly the sum of -f (negation is exact)
            np.negative(field, out=field)
        return tuple(field[..., 0] for field in self.s_p)


def time_box_path(name, n, threads, steps, rng):
    sphere, box = np.pi / 6 * D_P ** 3, np.prod(np.asarray(BOX_CELLS) * BOX_CELL)
    phi = 0.05 if name == "mppic" else n * sphere / box      # DPM: one sphere per parcel
    grid, p = settling_box(n, phi, rng)
    model = make_collision_model(name, Walls.box(grid), **({"seed": SEED} if name == "mppic" else {}))
    uvw = [np.zeros(kernels.face_shape(grid, a)) for a in range(3)]
    dt = 1e-3
    numba.set_num_threads(threads)
    fluid_step = BoxStep(model, grid, p, uvw)
    fluid_step(dt)                                      # warm: compiled, first deposit done

    def run():
        for s in range(steps):
            if s % SORT_EVERY == 0:
                p.sort_by_cell(grid)
            fluid_step(dt)
    wall, cpu = _median_timed(run)
    u_stokes = (RHO_P - RHO_F) * GRAVITY * D_P ** 2 / (18 * ETA)
    check = f"v_y / U_Stokes {-p.v[:, 1].mean() / u_stokes:.3f}"
    return wall, cpu, n * steps, check


def packed_bed(n):
    """The peers' jittered simple cubic bed, ``PackedBed(...).lattice_sites()`` of
    benchmarks/peers/liggghts_case.py seeded with SEED, so that LIGGGHTS runs the very same bed:
    positions (m), footprint (m), d (m) and rho (kg/m^3)."""
    from peers.liggghts_case import PackedBed
    bed = PackedBed(n_particles=n, n_steps=1, seed=SEED)
    return bed.lattice_sites(), bed.box[:2], bed.d_p, bed.rho_p


def time_dem(x, footprint, d, rho, threads, settle, steps):
    lx, ly = footprint
    grid = Grid((0, 0, 0), (lx, ly, 2 * (x[:, 2].max() + d)), (1, 1, 1), (True, True, False))
    p = Particles(x.copy(), d=d, rho=rho)
    shear = 5e6 / (2 * 1.3)
    dt = 0.1 * np.pi * 0.5 * d * np.sqrt(rho / shear) / (0.1631 * 0.3 + 0.8766)   # 0.1 Rayleigh time
    model = make_collision_model("dem_hertz", Walls([Plane((0, 0, 0), (0, 0, 1))]), youngs_modulus=5e6,
                                 poisson_ratio=0.3, restitution=0.9, friction=0.5, skin=0.1, dt=dt,
                                 impact_velocity=0.01)
    gravity = ParticleForcing.still(p.n, (0.0, 0.0, -GRAVITY))
    numba.set_num_threads(threads)
    model.prepare(p, grid, dt)
    model.advance(p, grid, gravity, settle * dt)
    # the simulation's periodic cell sort, on cells of about a diameter as the contact search uses
    p.sort_by_cell(Grid.from_box(grid.origin, grid.upper, tuple(max(1, int(u / (1.2 * d))) for u in grid.upper),
                                 grid.periodic))
    builds = model.rebuilds
    wall, cpu = _median_timed(lambda: model.advance(p, grid, gravity, steps * dt))
    pairs = model._list[1].shape[0]
    return wall, cpu, p.n * steps, (f"{pairs / p.n:.2f} list pairs/sphere, {model.rebuilds - builds} rebuilds "
                                    f"in {REPEATS} x {steps} steps")


@numba.njit(cache=True, parallel=True)
def _triad(a, b, c, s):
    for i in numba.prange(a.shape[0]):
        a[i] = b[i] + s * c[i]


def triad_bandwidth(threads, n=20_000_000, repeats=5):
    """Best STREAM-like triad bandwidth (B/s) over ``repeats``, 24 bytes per element."""
    a, b, c = np.zeros(n), np.ones(n), np.full(n, 2.0)
    numba.set_num_threads(threads)
    _triad(a, b, c, 3.0)
    best = min(_timed(_triad, a, b, c, 3.0)[0] for _ in range(repeats))
    return 24.0 * n / best


def _median_timed(run):
    """(wall, process CPU) seconds of the median of ``REPEATS`` successive calls of ``run()`` (by
    wall time): a short timed part on this shared VM varies by 20-40% from call to call."""
    times = sorted((_timed(run) for _ in range(REPEATS)), key=lambda wall_cpu: wall_cpu[0])
    return times[len(times) // 2]


def _timed(f, *args):
    """(wall, process CPU) seconds of one call."""
    start, cpu = time.perf_counter(), time.process_time()
    f(*args)
    return time.perf_counter() - start, time.process_time() - cpu


def time_push(n, threads, repeats=5):
    rng = np.random.default_rng(SEED)
    x, v, uf = rng.random((n, 3)), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    accel = np.tile([0.0, -GRAVITY, 0.0], (n, 1))
    inv_tau, mass, drag = np.full(n, 1.3e5), np.full(n, 5e-10), np.empty((n, 3))
    numba.set_num_threads(threads)
    kernels.push(x, v, uf, inv_tau, accel, mass, 1e-3, True, drag)
    best = min((_timed(kernels.push, x, v, uf, inv_tau, accel, mass, 1e-3, True, drag) for _ in range(repeats)),
               key=lambda wall_cpu: wall_cpu[0])
    return best[0], best[1], n, f"{PUSH_BYTES * n / best[0] / 1e9:.2f} GB/s"


# --- the run -----------------------------------------------------------------------------------
def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="1e5 only, fewer steps (a smoke run)")
    parser.add_argument("--no-peers", action="store_true", help="skip OpenFOAM and LIGGGHTS")
    args = parser.parse_args(argv)
    sizes = (100_000,) if args.quick else (100_000, 1_000_000)
    thread_counts = sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)})
    load_before = os.getloadavg()
    started = time.perf_counter()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    run_peers, peers_missing = (None, "--no-peers") if args.no_peers else _load_peers()
    rows = []

    def record(path, n, threads, wall, cpu, particle_steps, check):
        rate = particle_steps / wall
        rows.append({"path": path, "n": n, "threads": threads, "particle_steps_per_s": rate,
                     "per_core": rate / threads, "per_cpu_s": particle_steps / cpu, "cpu_per_wall": cpu / wall,
                     "wall_s": wall, "check": check})
        print(f"{path:10s} n={n:>8d} threads={threads}: {rate:.3g} particle-steps/s ({rate / threads:.3g} per core, "
              f"{particle_steps / cpu:.3g} per CPU-s, CPU/wall {cpu / wall:.2f})  [{check}]", flush=True)

    bandwidth = {t: triad_bandwidth(t) for t in thread_counts}
    for t, bw in bandwidth.items():
        print(f"triad bandwidth, {t} thread(s): {bw / 1e9:.2f} GB/s", flush=True)
    for n in sizes:
        for t in thread_counts:
            record("push", n, t, *time_push(n, t))
            rng = np.random.default_rng(SEED)
            steps = 20 if n <= 100_000 else 6
            record("MPPIC", n, t, *time_box_path("mppic", n, t, steps, rng))
            record("DPM", n, t, *time_box_path("none", n, t, steps, rng))
            x, footprint, d, rho = packed_bed(n)
            settle, dem_steps = (200, 200) if n <= 100_000 else (20, 20)
            if args.quick:
                settle, dem_steps = 50, 50
            record("DEM", n, t, *time_dem(x, footprint, d, rho, t, settle, dem_steps))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)

    peers = []
    if run_peers is not None:
        n = 100_000
        x, footprint, *_ = packed_bed(n)
        workdir = HERE / "work" / "peers"
        for peer, case, call in (
                ("MPPICFoam", "settling box", lambda: run_peers.run_mppicfoam(n, 4, workdir)),
                ("DPMFoam", "settling box", lambda: run_peers.run_dpmfoam(n, 4, workdir)),
                ("LIGGGHTS", "sc bed", lambda: run_peers.run_liggghts(n, 200, workdir, positions=x,
                                                                      footprint=footprint, n_settle=200))):
            print(f"peer {peer} ...", flush=True)
            head = {"peer": peer, "case": case, "path": run_peers.PROJECT_PATH[peer], "n": n}
            try:
                runs = sorted((call() for _ in range(PEER_REPEATS)), key=lambda run: run["particle_steps_per_s"])
            except Exception as exc:   # a missing or failing peer is reported, not fatal
                peers.append({**head, "status": f"{type(exc).__name__}: {exc}".splitlines()[0]})
                print(f"peer {peer}: {peers[-1]['status']}", flush=True)
                continue
            r = runs[len(runs) // 2]
            r["notes"] = (f"{r.get('notes', '')}; the median of {len(runs)} runs, particle-steps/s per core "
                          + " / ".join(f"{run['particle_steps_per_s']:.3g}" for run in runs))
            peers.append({**head, "status": "ok", **r})
            peers[-1]["particle_steps_per_cpu_s"] = run_peers.per_cpu_second(peers[-1])
            print(f"peer {peer}: {r['particle_steps_per_s']:.3g} particle-steps/s per core "
                  f"(CPU/wall {r.get('cpu_per_wall', float('nan')):.2f})", flush=True)
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    wall_total = time.perf_counter() - started
    prov = provenance(benchmark="bench_dpm_particles", seed=SEED, sizes=list(sizes), threads=thread_counts,
                      sort_every=SORT_EVERY, load_average_before=load_before, load_average_after=os.getloadavg(),
                      cpu_s=cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime, wall_time_s=wall_total,
                      numba=numba.__version__, threading_layer=numba.threading_layer(),
                      cpu=_cpu_model(), peers=peers_missing or "benchmarks/peers/run_peers.py")
    write_outputs(rows, peers, bandwidth, prov)
    if peers:   # the peers' own record of this run, in their folder's format
        atomic_write_text(HERE / "peers" / "peers.csv", run_peers.records_csv(peers))
        atomic_write_text(HERE / "peers" / "peers.md", run_peers.records_markdown(peers, prov))
        atomic_write_json(HERE / "peers" / "peers.json", {"provenance": prov, "runs": peers})
    return 0


def _cpu_model():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def _ratios(rows, peers, bandwidth):
    """The issue's aims as ratios taken within this run (1e5, one thread / process): per core of
    wall time, and per CPU-second (each side's rate over its own CPU/wall, which corrects for
    the other jobs sharing the machine at that moment)."""
    def ours(path, key, n=100_000, threads=1):
        hits = [r[key] for r in rows if r["path"] == path and r["n"] == n and r["threads"] == threads]
        return hits[0] if hits else None
    peer = {p["peer"]: p for p in peers if p.get("status") == "ok" and p.get("n_procs", 1) == 1}
    out = []
    for path, name, aim in (("MPPIC", "MPPICFoam", 50.0), ("DPM", "DPMFoam", None), ("DEM", "LIGGGHTS", 1.0)):
        if ours(path, "per_core") and name in peer:
            theirs = peer[name]["particle_steps_per_s"]
            out.append((f"{path} / {name}, per core of wall time", ours(path, "per_core") / theirs, aim))
            out.append((f"{path} / {name}, per CPU-second", ours(path, "per_cpu_s")
                        / (theirs / peer[name]["cpu_per_wall"]), aim))
    largest = max((r["n"] for r in rows if r["path"] == "push"), default=None)
    for t, bw in bandwidth.items():
        push = [r for r in rows if r["path"] == "push" and r["threads"] == t and r["n"] == largest]
        if push:
            achieved = push[0]["particle_steps_per_s"] * PUSH_BYTES
            out.append((f"push bandwidth / triad ({t} thread{'s' if t > 1 else ''}, n = {largest:.0e})",
                        achieved / bw, 1 / 3))
    return out


def _thread_scaling(rows):
    """(path, n, rate on 2 threads / rate on 1) for every path and size measured on both."""
    rate = {(r["path"], r["n"], r["threads"]): r["particle_steps_per_s"] for r in rows}
    return [(path, n, rate[(path, n, 2)] / rate[(path, n, 1)]) for (path, n, t) in rate
            if t == 1 and (path, n, 2) in rate]


def _scaling_text(scaling, path):
    """'1.2x at 1e+05, 1.4x at 1e+06' for one path of :func:`_thread_scaling`."""
    return ", ".join(f"{value:.2f}x at {n:.0e}" for p, n, value in scaling if p == path) or "not measured"


def write_outputs(rows, peers, bandwidth, prov):
    buf = io.StringIO()
    w = csv.DictWriter(buf, ["path", "n", "threads", "particle_steps_per_s", "per_core", "per_cpu_s",
                             "cpu_per_wall", "wall_s", "check"], lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()})
    for p in peers:
        if p.get("status") == "ok":
            w.writerow({"path": p["peer"], "n": p["n"], "threads": p["n_procs"],
                        "particle_steps_per_s": f"{p['particle_steps_per_s'] * p['n_procs']:.4g}",
                        "per_core": f"{p['particle_steps_per_s']:.4g}",
                        "per_cpu_s": f"{p['particle_steps_per_s'] / p['cpu_per_wall']:.4g}",
                        "cpu_per_wall": f"{p['cpu_per_wall']:.3g}", "wall_s": f"{p['wall_s']:.4g}", "check": "peer"})
    atomic_write_text(HERE / "dpm_particles.csv", buf.getvalue())

    lines = ["# dpm/ particle throughput", "",
             "Particle-steps per second (one particle advanced by one fluid step, or one DEM step); "
             "per core = divided by the threads (or MPI processes) used; per CPU-s = divided by the CPU "
             "seconds the process actually got (all threads), which discounts the other jobs on the machine. "
             f"MPPIC, DPM and DEM: median of {REPEATS} timed repeats; push: best of 5; each peer: the run "
             f"with the median throughput of {PEER_REPEATS}. "
             "Produced by "
             "`benchmarks/bench_dpm_particles.py`; the paths are described in its docstring.", "",
             f"Machine: {prov['machine']}, {prov['cpu']}; numba {prov['numba']} ({prov['threading_layer']}). "
             + ("**The machine was shared with other jobs** (a one-thread run got less than 95% of a core): "
                if min((r["cpu_per_wall"] for r in rows if r["threads"] == 1), default=0.0) < 0.95
                else "Every one-thread run got a full core (CPU/wall >= 0.95): ")
             + f"load average {prov['load_average_before'][0]:.1f} before and "
             f"{prov['load_average_after'][0]:.1f} after on 2 cores, and this process got "
             f"{prov['cpu_s']:.0f} CPU-s in {prov['wall_time_s']:.0f} s of wall time (the peers, run as "
             "child processes within that time, not counted in the CPU-s). "
             "Compare through the ratios, taken within this one run.", "",
             "| path | n | threads | particle-steps/s | per core | per CPU-s | CPU/wall | wall (s) | check |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['path']} | {r['n']:.0e} | {r['threads']} | {r['particle_steps_per_s']:.3g} | "
                     f"{r['per_core']:.3g} | {r['per_cpu_s']:.3g} | {r['cpu_per_wall']:.2f} | {r['wall_s']:.3g} | "
                     f"{r['check']} |")
    lines += ["", "Memory bandwidth (STREAM-like triad, 24 B per element, best of 5): " +
              ", ".join(f"{bw / 1e9:.2f} GB/s on {t} thread(s)" for t, bw in bandwidth.items()) + ".", "",
              "## Peers, same run", ""]
    if peers:
        lines += ["| peer | n | procs | particle-steps/s per core | timed part (s) | CPU/wall | notes |",
                  "|---|---|---|---|---|---|---|"]
        for p in peers:
            if p.get("status") == "ok":
                lines.append(f"| {p['peer']} | {p['n']:.0e} | {p['n_procs']} | {p['particle_steps_per_s']:.3g} | "
                             f"{p['wall_s']:.3g} | {p.get('cpu_per_wall', float('nan')):.2f} | {p.get('notes', '')} |")
            else:
                lines.append(f"| {p['peer']} | | | | | | {p['status']} |")
    else:
        lines.append(f"Peers not run: {prov['peers']}.")
    lines += ["", "## Aims (ratios from this run)", "", "| ratio | reached | aim |", "|---|---|---|"]
    for name, value, aim in _ratios(rows, peers, bandwidth):
        lines.append(f"| {name} | {value:.3g} | {'>= ' + format(aim, '.3g') if aim else '-'} |")
    scaling = _thread_scaling(rows)
    if scaling:
        lines += ["", "## Two threads against one (same run)", "", "| path | n | speed-up |", "|---|---|---|"]
        lines += [f"| {path} | {n:.0e} | {value:.2f} |" for path, n, value in scaling]
    lines += ["", "## What limits it", "",
              "- MPPIC step at 1e5 cell-sorted parcels, one thread (session 8, each pass timed in place, "
              "median of 60 steps, ms): update pass (cell state and packing force interpolated, damping, "
              "isotropy, limiter, exact push, walls) 5.8, scatter of the 6 moments 2.5, S_p scatter (3 "
              "face components) 2.3, gather of phi and U_f 2.3, face pass 0.6, cell state 0.4, parcel "
              "moments 0.35, drag law (numpy) 0.3, two slab binnings 0.4: 14.9 for the passes, 15.4 for "
              "the step, with the cell sort every 20 steps (~2 ms a sort) on top. Session 8 found the "
              "largest single cost in the numbers, not the code: the push wrote v_old + dt phi1 "
              "(forcing - v_old / tau), whose factor of v_old, 1 - r phi1, rounds to ~1e-16 instead "
              "of 0 at r = dt / tau ~ 150, so a velocity component with nothing driving it (the "
              "quiescent box's transverse components, fed by the isotropy) kept a residue shrinking by "
              "1e-16 a step, down through the subnormal numbers (1e-92 ... 1e-314 in v_x and the cell "
              "state after 20-40 steps), each operation on which costs ~100 cycles. Written as "
              "e^-r v_old + dt phi1 forcing with e^-r exactly 0 beyond r = 40, the push forgets v_old "
              "and the components are exactly 0: the step 20.39 -> 17.91 ms (1.14x, A/B in one "
              "process), and the spread of 20-step blocks (17.7-22 ms in session 7, the same pass "
              "alone 7-13 ms on the same data) is gone. Session 7 (A/B in one process, passes "
              "18.5 -> 17.5 ms): no division by dt in the push (3 a parcel), one division instead of "
              "two in the collision damping, one set of corner weights for the 5 cell states and for "
              "the 6 moments (single fields keep the nested product, 14 multiplications against 20: a "
              "gather by weights was 1.05x slower), the wall test narrowed to 34% of the box's cells "
              "(a margin of 1.5 cells along each plane's normal, not 1.5 diagonals: 49%), the cell "
              "sort by np.take (3.5 -> 1.2 ms). Before (session 6): unsigned node indices (gather "
              "1.15x), one inverse cell size per pass instead of a division per particle and axis "
              "(gather 2.94 -> 2.59 ms), the wall test only near walls (the six box planes tested for "
              "every parcel cost 1.5 ms a step), the limiter by selects. The passes are bound by "
              "per-particle work and by the particle arrays streaming from L3 (the update pass reads "
              "and writes ~300 B a parcel). Tried and not kept (sessions 3-7): keeping the stencils in "
              "memory for all passes (as costly as recomputing them), the stencil clamps by selects "
              "(0.8x: the jumps are well predicted), one floor for both stencils of an axis (a longer "
              "dependent chain: gather 1.06x slower), the moments deposited without computing the face "
              "stencils (no change measured), the gather in jump-free blocks of 128 parcels (LLVM 14 "
              "left the 8-corner loop scalar: 0.83x), 5 moments for 6, fastmath on the update pass, "
              "the moments scattered node by node. What is left is the per-field work of 12 "
              "interpolated and 9 scattered fields; fusing the parcel moments into their deposit "
              "would save ~0.35 ms, and the harness's U_f gather and S_p scatter into the model's "
              "passes a stencil and a sweep each, but the simulation couples implicitly through its "
              "own stencils (dpm.coupling), so the harness would no longer time what a scene runs. "
              "Whether MPPICFoam's own run of the box meets subnormal numbers was not checked.",
              "- Two threads (table above): the particle gathers, scatters and cell passes scale "
              "1.6-2.0x when profiled alone (the face pass 1.2x); the MPPIC step "
              + _scaling_text(scaling, "MPPIC") + " in this run, its serial part (the slab binnings, "
              "the numpy drag law, Python between the kernels) capping it; DEM " + _scaling_text(scaling, "DEM") + ". The bare "
              "push at 1e6 is memory-bound: one thread already reaches the triad. All parallel passes "
              "are without atomics and bit-identical on any thread count; from run to run on this VM "
              "the same measurement varies by 20-40% (hence the medians).",
              "- DEM step (1e5 packed bed, ~3 list pairs a sphere, one thread): the per-pair "
              "Hertz-Mindlin pass was ~70% of the step (34-39 ns a pair, scalar: 4 square roots and "
              "4 divisions in one dependent chain, and a mispredicted jump for the 40% of list pairs "
              "not in contact). Session 4 vectorised it over pairs: a loop over the pairs (row "
              "particle from a per-pair index) with no jumps (pairs out of contact computed at zero "
              "overlap and zeroed, Coulomb sliding by selects with one division), every per-pair "
              "quantity its own unit-stride array (the pair state 3 x n_pairs; as rows of one 2-D array "
              "the vectoriser needs more than its 8 run-time overlap checks and gives up), fixed "
              "blocks of 256 pairs a thread so that the vector/remainder split, and so the rounding, "
              "does not depend on the thread count. A/B in one process: pair pass 10.2 -> 4.5 ms "
              "(15 ns a pair), contact forces 12.3 -> 6.6 ms, the sub-step 14.6 -> 8.0 ms (1.82x). "
              "Then the pair pass was ~56% of the sub-step (4.45 ms), the gather ~25% (2.0 ms; 1.8 ms "
              "with the old n_pairs x 3 layout), the push with the Verlet check ~18% (1.3 ms). Session "
              "8 put the gather, the walls and the push in one pass over the spheres (no acceleration "
              "array written and read back): sub-step 8.00 -> 7.40 ms (1.067x, A/B in one process), "
              "and took 1/dist, R* and m* of a pair from one division (5 divisions and 5 roots a "
              "pair are much of the vectorised pair pass): 7.36 -> 7.19 ms (1.029x). Tried, not kept: "
              "1/m and 1/I from one division (0.985x, bit-identical: fastmath had done it already), the "
              "pair pass also storing the transposed copy, so that the gather reads both lists in "
              "order (pair pass 4.5 -> 5.2 ms, gather 2.06 -> 1.91 ms: 0.89x). Earlier: hoisting the "
              "row particle's loads, one R* and m* for equal spheres and folding the row sums into "
              "the pair pass changed nothing measurable; the push, the drag sum, the periodic wrap "
              "and the Verlet check are one pass after the forces (1.08x).",
              "- The bare push at 1e5 particles runs from cache (18 MB of arrays), hence more than the DRAM "
              "triad; at 1e6 it streams from memory.",
              "", "## Provenance", ""] + [f"- {k}: {v}" for k, v in prov.items()]
    atomic_write_text(HERE / "dpm_particles.md", "\n".join(lines) + "\n")

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for path, marker in (("push", "o"), ("DPM", "s"), ("MPPIC", "^"), ("DEM", "D")):
        for t, style in ((1, "-"), (2, "--")):
            pts = sorted((r["n"], r["per_core"]) for r in rows if r["path"] == path and r["threads"] == t)
            if pts:
                ax.plot(*zip(*pts), style, marker=marker, label=f"{path}, {t} thread{'s' if t > 1 else ''}")
    for p, marker in zip(peers, ("v", "<", ">")):
        if p.get("status") == "ok":
            ax.plot([p["n"]], [p["particle_steps_per_s"]], marker, color="k", ms=9, label=f"{p['peer']} (peer)")
    ax.set(xscale="log", yscale="log", xlabel="particles", ylabel="particle-steps / s per core",
           title="dpm/ particle throughput (shared 2-core machine)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    tmp = HERE / ".dpm_particles.png.tmp.png"
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, HERE / "dpm_particles.png")


if __name__ == "__main__":
    sys.exit(main())
