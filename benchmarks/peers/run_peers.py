"""Peer codes timed on this machine: OpenFOAM's MPPICFoam and DPMFoam on a settling box, LIGGGHTS on
a packed bed of Hertzian spheres. See README.md next to this file for how each case compares with
the project's and how throughput is counted.

Each ``run_*`` function writes a case under ``workdir``, runs it, parses the peer's own timing
and returns::

    {"particle_steps_per_s": ..., "wall_s": ..., "n": ..., "steps": ..., "version": ...,
     "notes": ..., ...}

``particle_steps_per_s`` is per core: particles x timed steps / (seconds of the particle part of
the timed steps x cores). Start-up (meshing, reading, injecting and locating the particles, the
settling of the bed) is excluded. A peer that is not installed raises ``PeerNotInstalledError``.

Run as a script (``python benchmarks/peers/run_peers.py``) it times all three at 1e5 particles and
writes ``peers.csv``, ``peers.md`` and ``peers.json`` (the records with provenance) next to itself.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import os
import re
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

try:
    from . import liggghts_case, openfoam_case
except ImportError:  # run as a script: python benchmarks/peers/run_peers.py
    import liggghts_case
    import openfoam_case

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
DEFAULT_WORKDIR = REPO / "benchmarks" / "work" / "peers"
INSTALL_HINT = "run `bash benchmarks/peers/install.sh` (Debian packages openfoam, liggghts)"

#: Where Debian's OpenFOAM finds its etc/ files; the binaries are on /usr/bin.
OPENFOAM_DIR = Path("/usr/share/openfoam")


class PeerNotInstalledError(RuntimeError):
    """A peer code (its executable or package) is missing from this machine."""


class PeerRunError(RuntimeError):
    """A peer ran but failed, or its log lacks the timing the benchmark needs."""


def _require_positive(**values: int) -> None:
    for name, value in values.items():
        if int(value) != value or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")


def _executable(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise PeerNotInstalledError(f"{name} is not installed (not on PATH): {INSTALL_HINT}")
    return path


def _package_version(package: str) -> str:
    """Debian package version, the exact build that was timed."""
    try:
        out = subprocess.run(["dpkg-query", "-W", "-f=${Version}", package],
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{package} {out.stdout.strip()}" if out.returncode == 0 else "unknown"


def _peer_env() -> dict:
    # Open MPI refuses root unless told; one thread per process on this 2-core machine.
    return dict(os.environ, OMP_NUM_THREADS="1", WM_PROJECT_DIR=str(OPENFOAM_DIR),
                OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                OMPI_MCA_rmaps_base_oversubscribe="1")


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _run_logged(cmd: list[str], cwd: Path, log: Path, timeout_s: float) -> tuple[float, float]:
    """Run ``cmd`` in ``cwd`` with its output in ``log``; return its wall and CPU times (s).

    CPU / wall below the number of processes means the run shared its cores with other load.
    """
    start, cpu_start = time.perf_counter(), _children_cpu_s()
    with open(log, "w") as fh:
        try:
            proc = subprocess.run(cmd, cwd=cwd, stdout=fh, stderr=subprocess.STDOUT,
                                  env=_peer_env(), timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise PeerRunError(f"{cmd[0]} exceeded {timeout_s:.0f} s; see {log}") from exc
    wall, cpu = time.perf_counter() - start, _children_cpu_s() - cpu_start
    if proc.returncode != 0:
        tail = "".join(log.read_text(errors="replace").splitlines(keepends=True)[-15:])
        raise PeerRunError(f"{' '.join(cmd)} failed (exit {proc.returncode}); see {log}:\n{tail}")
    return wall, cpu


def _fresh_dir(path: Path) -> Path:
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path


# ---------------------------------------------------------------- OpenFOAM

def parse_openfoam_profiling(text: str) -> dict[str, dict]:
    """Triggers of an OpenFOAM ``uniform/profiling`` file, by description:
    {description: {"calls": int, "total_s": float}}."""
    triggers = {}
    for block in re.finditer(r"trigger\d+\s*\{(.*?)\}", text, re.S):
        body = block.group(1)
        desc = re.search(r'description\s+"([^"]*)"', body)
        calls = re.search(r"calls\s+(\d+)", body)
        total = re.search(r"totalTime\s+([0-9.eE+-]+)", body)
        if desc and calls and total:
            triggers[desc.group(1)] = {"calls": int(calls.group(1)), "total_s": float(total.group(1))}
    return triggers


def _profiled_time(triggers: dict, prefix: str) -> float:
    matches = [t["total_s"] for d, t in triggers.items() if d.startswith(prefix)]
    if not matches:
        raise PeerRunError(f"no '{prefix}' entry in the OpenFOAM profiling report")
    return sum(matches)


def _parcel_count(log_text: str) -> int:
    counts = re.findall(r"Current number of parcels\s*=\s*(\d+)", log_text)
    if not counts:
        raise PeerRunError("the OpenFOAM log reports no parcel count")
    return int(counts[-1])


def _time_dir(case: Path, t: float) -> Path:
    """The time directory OpenFOAM wrote for time ``t`` (s), whatever its rounding of the name."""
    for entry in case.iterdir():
        try:
            if entry.is_dir() and abs(float(entry.name) - t) <= 1e-9 * max(1.0, abs(t)):
                return entry
        except ValueError:
            continue
    return case / f"{t:g}"


def _settling_velocity(log_text: str) -> float:
    """Mean parcel velocity along -y (m/s) at the last step: linear momentum over mass."""
    masses = re.findall(r"Current mass in system\s*=\s*([0-9.eE+-]+)", log_text)
    momenta = re.findall(r"Linear momentum\s*=\s*\(\S+ (\S+) \S+\)", log_text)
    if not masses or not momenta:
        raise PeerRunError("the OpenFOAM log reports no cloud mass or momentum")
    return -float(momenta[-1]) / float(masses[-1])


def _execution_times(log_text: str) -> list[float]:
    """OpenFOAM's per-step ``ExecutionTime`` (process CPU seconds since start), one per step."""
    return [float(t) for t in re.findall(r"^ExecutionTime = ([0-9.eE+-]+) s", log_text, re.M)]


def _run_openfoam(application: str, box: "openfoam_case.SettlingBox", workdir: Path,
                  timeout_s: float, collisions: str) -> dict:
    """Run ``application`` on ``box`` for 2 x n_steps steps and time the second half;
    ``collisions`` describes the collision models for the notes.

    The profiling report is written at step n_steps and at 2 n_steps; the difference of their
    ``cloud::solve`` times is the particle part of the timed steps, which so excludes the first
    step's injection (locating every parcel in the mesh).
    """
    solver = _executable(application)
    _executable("blockMesh")
    case = _fresh_dir(Path(workdir) / f"{application}_{box.n_parcels}")
    timed = box.n_steps
    run_box = dataclasses.replace(box, n_steps=2 * timed)
    openfoam_case.write_case(run_box, case, application, write_every=timed)
    _run_logged(["blockMesh"], case, case / "log.blockMesh", timeout_s)
    wall_total, _ = _run_logged([solver], case, case / f"log.{application}", timeout_s)
    log_text = (case / f"log.{application}").read_text(errors="replace")

    def profile_at(step: int) -> dict:
        path = _time_dir(case, step * box.dt) / "uniform" / "profiling"
        if not path.is_file():
            raise PeerRunError(f"{application} wrote no profiling report at step {step} ({path})")
        return parse_openfoam_profiling(path.read_text())

    first, second = profile_at(timed), profile_at(2 * timed)
    cloud_s = _profiled_time(second, "cloud::solve") - _profiled_time(first, "cloud::solve")
    loop_s = _profiled_time(second, "time.run()") - _profiled_time(first, "time.run()")
    cpu_s = _execution_times(log_text)
    if len(cpu_s) != 2 * timed:
        raise PeerRunError(f"{application} logged {len(cpu_s)} steps, expected {2 * timed}")
    n_parcels = _parcel_count(log_text)
    if n_parcels != box.n_parcels:
        raise PeerRunError(f"{application} tracked {n_parcels} parcels, expected {box.n_parcels}")
    return {
        "particle_steps_per_s": n_parcels * timed / cloud_s,
        "wall_s": cloud_s,
        "n": n_parcels,
        "steps": timed,
        "version": _package_version("openfoam"),
        "n_procs": 1,
        "step_s": loop_s / timed,
        "particle_share": cloud_s / loop_s,
        "cells": "x".join(map(str, box.cells)),
        # the physics check: mean settling velocity over the single-sphere Stokes velocity
        "settling_over_stokes": _settling_velocity(log_text) / box.stokes_velocity,
        "phi": box.solid_fraction,
        "dt_s": box.dt,
        "run_wall_s": wall_total,
        # CPU over wall of the timed steps: OpenFOAM logs CPU time, profiling gives wall time
        "cpu_per_wall": (cpu_s[-1] - cpu_s[timed - 1]) / loop_s,
        "case_dir": str(case),
        "notes": (f"settling box {'x'.join(map(str, box.cells))} cells, "
                  f"{box.particles_per_parcel:.3g} spheres per parcel (phi {box.solid_fraction:.3g}); "
                  "ErgunWenYu drag + gravity + pressure gradient, analytical drag integration; "
                  f"{collisions}; particle part = profiled cloud::solve"),
    }


def run_mppicfoam(n_parcels: int, n_steps: int, workdir: Path = DEFAULT_WORKDIR, *,
                  phi: float = 0.05, timeout_s: float = 600.0, **box_options) -> dict:
    """Time MPPICFoam on the settling box (serial).

    Parameters
    ----------
    n_parcels : parcels tracked; each stands for as many spheres as give the volume fraction phi.
    n_steps : timed fluid steps (as many untimed steps run first).
    workdir : parent of the case directory.
    phi : mean particle volume fraction of the box.
    timeout_s : limit on each OpenFOAM command (s).
    box_options : overrides of ``openfoam_case.SettlingBox`` (cells, cell, dt, seed, ...).
    """
    _require_positive(n_parcels=n_parcels, n_steps=n_steps)
    if not 0.0 < phi < 0.6:
        raise ValueError(f"phi must lie in (0, 0.6), got {phi!r}")
    box = openfoam_case.SettlingBox(n_parcels=n_parcels, n_steps=n_steps, **box_options)
    box = dataclasses.replace(box, particles_per_parcel=phi / box.solid_fraction)
    return _run_openfoam("MPPICFoam", box, workdir, timeout_s,
                         "explicit Harris-Crighton packing, relaxation damping, stochastic isotropy")


def run_dpmfoam(n_particles: int, n_steps: int, workdir: Path = DEFAULT_WORKDIR, *,
                timeout_s: float = 600.0, **box_options) -> dict:
    """Time DPMFoam on the settling box (serial), one sphere per parcel, no collision model.

    Parameters are those of ``run_mppicfoam`` without phi: the volume fraction follows from
    ``n_particles`` and the box.
    """
    _require_positive(n_particles=n_particles, n_steps=n_steps)
    box = openfoam_case.SettlingBox(n_parcels=n_particles, n_steps=n_steps,
                                    particles_per_parcel=1.0, **box_options)
    return _run_openfoam("DPMFoam", box, workdir, timeout_s, "no collisions")


# ---------------------------------------------------------------- LIGGGHTS

def parse_liggghts_timing(text: str) -> dict:
    """Timing of the last ``run`` in a LIGGGHTS log: loop seconds, steps, atoms, processes and
    the breakdown {"Pair": s, "Neigh": s, ...}; also the neighbour-list builds of that run."""
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms",
                       text)
    if not loops:
        raise PeerRunError("the LIGGGHTS log has no 'Loop time' line")
    loop_s, procs, steps, atoms = loops[-1]
    tail = text[text.rfind("Loop time of"):]
    breakdown = {name: float(t) for name, t in
                 re.findall(r"^(\w+)\s+time \(%\) = ([0-9.eE+-]+)", tail, re.M)}
    builds = re.search(r"Neighbor list builds = (\d+)", tail)
    neighs = re.search(r"Ave neighs/atom = ([0-9.eE+-]+)", tail)
    return {"loop_s": float(loop_s), "n_procs": int(procs), "steps": int(steps),
            "atoms": int(atoms), "breakdown": breakdown,
            "neighbor_builds": int(builds.group(1)) if builds else None,
            "neighs_per_atom": float(neighs.group(1)) if neighs else None}


def run_liggghts(n_particles: int, n_steps: int, workdir: Path = DEFAULT_WORKDIR, n_procs: int = 1,
                 *, timeout_s: float = 600.0, **bed_options) -> dict:
    """Time LIGGGHTS on a packed bed of Hertzian spheres after it has settled.

    Parameters
    ----------
    n_particles : requested spheres (the lattice may hold a few more: see the returned "n").
    n_steps : timed DEM steps, after ``n_settle`` untimed settling steps.
    workdir : parent of the case directory.
    n_procs : MPI processes (mpirun when > 1); throughput is divided by them (per core).
    timeout_s : limit on the run (s).
    bed_options : overrides of ``liggghts_case.PackedBed`` (lattice_style "sc" or "fcc", n_settle,
        d_p, youngs_modulus, ...);
        ``positions=`` (n_particles, 3) and ``footprint=(lx, ly)`` run a given bed instead of
        the lattice.
    """
    _require_positive(n_particles=n_particles, n_steps=n_steps, n_procs=n_procs)
    liggghts = _executable("liggghts")
    bed = liggghts_case.PackedBed(n_particles=n_particles, n_steps=n_steps, **bed_options)
    case = _fresh_dir(Path(workdir) / f"liggghts_{bed.lattice_style}_{n_particles}_np{n_procs}")
    (case / "in.bed").write_text(liggghts_case.input_script(bed, "bed.data"))
    if bed.positions is not None:
        (case / "bed.data").write_text(liggghts_case.data_file(bed))
    # Unbuffered, so that an error message survives LIGGGHTS's MPI_Abort.
    cmd = ["stdbuf", "-o0", liggghts, "-in", "in.bed", "-log", "log.liggghts", "-screen", "none"]
    if n_procs > 1:
        cmd = [_executable("mpirun"), "-n", str(n_procs)] + cmd
    try:
        wall_total, cpu_total = _run_logged(cmd, case, case / "screen.txt", timeout_s)
    except PeerRunError as exc:
        errors = re.findall(r"^ERROR.*$", (case / "log.liggghts").read_text(errors="replace"), re.M)
        raise PeerRunError(f"{exc}\n{' '.join(errors)}") from exc
    timing = parse_liggghts_timing((case / "log.liggghts").read_text(errors="replace"))
    if timing["atoms"] != bed.n_actual or timing["steps"] != n_steps:
        raise PeerRunError(f"LIGGGHTS ran {timing['atoms']} atoms for {timing['steps']} steps, "
                           f"expected {bed.n_actual} for {n_steps}")
    breakdown = ", ".join(f"{k} {v:.3g} s" for k, v in timing["breakdown"].items())
    return {
        "particle_steps_per_s": bed.n_actual * n_steps / (timing["loop_s"] * timing["n_procs"]),
        "wall_s": timing["loop_s"],
        "n": bed.n_actual,
        "steps": n_steps,
        "version": _package_version("liggghts"),
        "n_procs": timing["n_procs"],
        "step_s": timing["loop_s"] / n_steps,
        "particle_share": 1.0,
        "dt_s": bed.dt,
        "neighbor_builds": timing["neighbor_builds"],
        "neighs_per_atom": timing["neighs_per_atom"],
        "breakdown_s": timing["breakdown"],
        "run_wall_s": wall_total,
        "cpu_per_wall": cpu_total / wall_total,
        "case_dir": str(case),
        "notes": (f"packed bed: {bed.description}, hertz + "
                  f"tangential history, e {bed.restitution:g}, mu {bed.friction:g}, "
                  f"dt {bed.dt_fraction:g} Rayleigh time, skin {bed.skin_fraction:g} d, settled "
                  f"{bed.n_settle} steps; loop time of the timed run ({breakdown})"),
    }


# ---------------------------------------------------------------- all peers, tables

#: Default timed steps per peer at 1e5 particles: each run stays near a minute on this machine.
DEFAULT_STEPS = {"MPPICFoam": 10, "DPMFoam": 10, "LIGGGHTS": 500}

#: Which path of the project each peer stands next to.
PROJECT_PATH = {"MPPICFoam": "MPPIC", "DPMFoam": "push (no collisions)", "LIGGGHTS": "DEM"}


def per_cpu_second(record: dict) -> float:
    """Particle-steps per CPU-second, an estimate of the throughput on an idle core: the
    per-core throughput over the CPU share of the run (CPU/wall per process), on the assumption
    that the share was the same in the particle part as in the whole run."""
    return record["particle_steps_per_s"] / (record["cpu_per_wall"] / record["n_procs"])


def run_all(n: int = 100_000, workdir: Path = DEFAULT_WORKDIR, *, steps: dict | None = None,
            dem_procs: tuple[int, ...] = (1,), dem_lattices: tuple[str, ...] = ("sc", "fcc"),
            skip_missing: bool = True) -> list[dict]:
    """Run every peer at ``n`` particles, one after the other: MPPICFoam and DPMFoam on the
    settling box, LIGGGHTS on a bed of each of ``dem_lattices`` with each of ``dem_procs`` MPI
    processes (the fcc bed on one only). One record per run with a "peer", a "case" and a "path"
    (the project path it compares with). A peer that is not installed gives a record with "status"
    "not installed" when ``skip_missing``, else raises."""
    steps = {**DEFAULT_STEPS, **(steps or {})}
    runs = [("MPPICFoam", "settling box", lambda: run_mppicfoam(n, steps["MPPICFoam"], workdir)),
            ("DPMFoam", "settling box", lambda: run_dpmfoam(n, steps["DPMFoam"], workdir))]
    for lattice in dem_lattices:
        for procs in dem_procs if lattice == dem_lattices[0] else (1,):
            runs.append(("LIGGGHTS", f"{lattice} bed",
                         lambda p=procs, lat=lattice: run_liggghts(
                             n, steps["LIGGGHTS"], workdir, n_procs=p, lattice_style=lat)))
    records = []
    for peer, case, run in runs:
        print(f"peers: {peer} ({case}) with {n} particles ...", flush=True)
        head = {"peer": peer, "case": case, "path": PROJECT_PATH[peer]}
        try:
            record = {**head, "status": "ok", **run()}
        except PeerNotInstalledError as exc:
            if not skip_missing:
                raise
            print(f"peers: {exc}", flush=True)
            record = {**head, "status": "not installed", "n": n}
        else:
            record["particle_steps_per_cpu_s"] = per_cpu_second(record)
            print(f"peers: {peer} {record['particle_steps_per_s']:.3g} particle-steps/s per core "
                  f"({record['n_procs']} proc, CPU/wall {record['cpu_per_wall']:.2f})", flush=True)
        records.append(record)
    return records


CSV_COLUMNS = ["peer", "case", "path", "status", "n", "steps", "n_procs", "particle_steps_per_s",
               "particle_steps_per_cpu_s", "wall_s",
               "step_s", "particle_share", "cpu_per_wall", "settling_over_stokes", "dt_s", "version",
               "notes"]


def records_csv(records: list[dict]) -> str:
    """The CSV table of ``records`` (the columns of ``CSV_COLUMNS``)."""
    out = io.StringIO()
    writer = csv.DictWriter(out, CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for record in records:
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in record.items()})
    return out.getvalue()


def records_markdown(records: list[dict], prov: dict) -> str:
    """The Markdown table of ``records`` with the machine, its load and the provenance."""
    lines = ["# Peer codes on this machine", "",
             "Particle-steps per second per core = particles x timed steps / (seconds of the "
             "particle part x processes); start-up excluded (see README.md). Measured by "
             "`python benchmarks/peers/run_peers.py`.", "",
             "| peer | case | project path | n | steps | procs | particle-steps/s per core "
             "| per CPU-second (est.) | particle part (s) | s per step | particle share | CPU/wall "
             "| v_settle / U_Stokes |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        if r["status"] != "ok":
            lines.append(f"| {r['peer']} | {r['case']} | {r['path']} | {r['n']} | {r['status']} "
                         "| | | | | | | | |")
            continue
        check = (f"{r['settling_over_stokes']:.3f}" if "settling_over_stokes" in r
                 else "(packed bed)")
        lines.append(f"| {r['peer']} | {r['case']} | {r['path']} | {r['n']} | {r['steps']} "
                     f"| {r['n_procs']} "
                     f"| {r['particle_steps_per_s']:.3g} | {r['particle_steps_per_cpu_s']:.3g} "
                     f"| {r['wall_s']:.3g} | {r['step_s']:.3g} "
                     f"| {r['particle_share']:.2f} | {r['cpu_per_wall']:.2f} | {check} |")
    lines += ["", "CPU/wall is the peer's CPU time over its wall time (OpenFOAM: of the timed steps; "
              "LIGGGHTS: of the whole run): below the process count, the run shared its cores "
              "with other load and its throughput is understated. Per CPU-second (est.) divides "
              "the throughput by that share, an estimate of an idle core's throughput; MPI ranks "
              "that spin while waiting count as busy, so it stays low for 2 ranks. "
              "v_settle / U_Stokes, the mean parcel velocity at the last step over the "
              "single-sphere Stokes velocity, checks that the peer ran the settling it was meant "
              "to (hindered settling lowers it below 1 as phi grows).", "",
              "## Cases", ""]
    lines += [f"- **{r['peer']}**, {r['case']} ({r.get('version', '')}, {r.get('n_procs', '')} proc): "
              f"{r.get('notes', r['status'])}" for r in records]
    lines += ["", "## Machine and provenance", ""]
    lines += [f"- {key}: {value}" for key, value in prov.items()]
    return "\n".join(lines) + "\n"


def _machine() -> dict:
    cpu = "unknown"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo")
                   if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {"cpu": cpu, "cores": os.cpu_count(),
            "load_average_1_5_15": " ".join(f"{x:.2f}" for x in os.getloadavg())}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=100_000, help="particles (parcels) per peer run")
    parser.add_argument("--mppic-steps", type=int, default=DEFAULT_STEPS["MPPICFoam"])
    parser.add_argument("--dpm-steps", type=int, default=DEFAULT_STEPS["DPMFoam"])
    parser.add_argument("--dem-steps", type=int, default=DEFAULT_STEPS["LIGGGHTS"])
    parser.add_argument("--dem-procs", type=int, nargs="+", default=[1],
                        help="MPI process counts for LIGGGHTS (e.g. 1 2)")
    parser.add_argument("--dem-lattices", nargs="+", default=["sc", "fcc"], choices=["sc", "fcc"],
                        help="LIGGGHTS bed lattices (the first also runs with every --dem-procs)")
    parser.add_argument("--workdir", type=Path, default=DEFAULT_WORKDIR)
    parser.add_argument("--out-dir", type=Path, default=HERE, help="where peers.csv/.md/.json go")
    args = parser.parse_args(argv)
    # Imported here: the run_* functions need nothing from the project.
    sys.path.insert(0, str(REPO))
    from vesuspend.provenance import atomic_write_json, atomic_write_text, provenance

    start = time.perf_counter()
    machine_before = _machine()
    try:
        records = run_all(args.n, args.workdir, dem_procs=tuple(args.dem_procs),
                          dem_lattices=tuple(args.dem_lattices),
                          steps={"MPPICFoam": args.mppic_steps, "DPMFoam": args.dpm_steps,
                                 "LIGGGHTS": args.dem_steps})
    except (ValueError, PeerRunError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    prov = provenance(**machine_before,
                      load_average_after=_machine()["load_average_1_5_15"],
                      parameters=" ".join(sys.argv[1:]) or "defaults",
                      seeds="OpenFOAM positions seed 0, LIGGGHTS jitter seed 0",
                      wall_time_s=round(time.perf_counter() - start, 1))
    atomic_write_text(args.out_dir / "peers.csv", records_csv(records))
    atomic_write_text(args.out_dir / "peers.md", records_markdown(records, prov))
    atomic_write_json(args.out_dir / "peers.json", {"provenance": prov, "runs": records})
    print(f"peers: wrote {args.out_dir / 'peers.md'}, peers.csv, peers.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
