"""Run one case: mesh -> problem -> solve -> diagnostics -> record (and outputs when asked).

The Newtonian model is solved here with :func:`fem_dns.stokes.solve_stokes`; ``model =
"oldroyd_b"`` is handed to ``fem_dns.oldroyd_b.solve(problem, case, log=...)``, which returns the
result keys of :func:`newtonian_result`'s ``"result"`` (at least ``U``, ``G``, ``K``, ``F``,
``F_per_sphere``) plus ``"solver"`` (its solver record), ``"wall_s"`` (seconds per phase) and
optionally ``"fields"``; the runner adds the mesh, provenance and total wall time.

Nothing is written unless the whole case succeeded.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import resource
from pathlib import Path
import time

import numpy as np
from mpi4py import MPI

from fem_dns.case import build_configuration, expand_sweep
from fem_dns.errors import DnsError
from fem_dns.forces import (consistent_sphere_forces, drag_summary, inlet_pressure_force, sphere_forces,
                            superficial_velocity)
from fem_dns.linear_solvers import LinearSolverSettings, settings_dict
from fem_dns.problem import load_problem
from fem_dns.records import (aggregate, append_run_csv, case_entry, check_no_conflicting_records, check_run_csv,
                             record_path, run_row, write_record, write_table)
from vesuspend.provenance import provenance


def prepare_mesh(case: dict, comm) -> tuple[Path, float, bool]:
    """The case's mesh file: the given one, or one built (on rank 0) and cached under a name
    that hashes the configuration and sizes. Returns (path, build wall time s, reused)."""
    mesh = case["mesh"]
    if mesh["file"] is not None:
        return Path(mesh["file"]), 0.0, True
    spec = {"configuration": mesh["configuration"], "h_sphere": mesh["h_sphere"], "h_bulk": mesh["h_bulk"]}
    digest = hashlib.sha1(json.dumps(spec, sort_keys=True).encode()).hexdigest()[:10]
    name = f"{mesh['configuration']['kind']}_{digest}"
    path = Path(mesh["out_dir"]) / f"{name}.msh"
    t0 = time.perf_counter()
    reused, error = True, None
    if comm.rank == 0:
        path.parent.mkdir(parents=True, exist_ok=True)
        # one builder at a time: the tasks of a Slurm array that share a mesh build it once
        with open(path.with_name(f".{name}.lock"), "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            reused = path.is_file() and path.with_suffix(".json").is_file()
            if not reused:
                from meshes import build_mesh
                try:
                    build_mesh(build_configuration(mesh["configuration"]), mesh["h_sphere"], mesh["h_bulk"],
                               mesh["out_dir"], name)
                except ValueError as err:  # ConfigurationError, MeshingError, DnsError
                    error = str(err)
    reused, error = comm.bcast((reused, error), root=0)
    if error:
        raise DnsError(f"building the mesh failed: {error}")
    return path, time.perf_counter() - t0, reused


def newtonian_result(problem, settings: LinearSolverSettings, U_target=None) -> dict:
    """Solve Stokes flow and measure: per-sphere forces (consistent, and by direct traction
    quadrature as the check), U, K, <F>, force balance.

    In a periodic box a target superficial velocity ``U_target`` is met by linearity: the flow
    for the given G is rescaled by U_target / U (u, p, forces and G together)."""
    from dolfinx import fem
    from fem_dns.stokes import solve_stokes

    W, w, info, wall = solve_stokes(problem, settings)
    t0 = time.perf_counter()
    u, p = w.split()
    body_force = fem.Constant(problem.mesh, np.array([problem.G, 0.0, 0.0]))
    forces = consistent_sphere_forces(problem, W, w, body_force)
    traction = sphere_forces(problem, u, p)
    if problem.kind == "periodic":
        U = superficial_velocity(problem, u)
        scale = U_target / U if U_target else 1.0
        G, U, forces, traction = problem.G * scale, U * scale, forces * scale, traction * scale
        w.x.array[:] *= scale
        summary = drag_summary(forces[:, 0], U, problem.phi, problem.radius, G=G, V_box=problem.V_box,
                               F_x_traction=traction[:, 0])
        summary["K_force_balance"] = G * problem.V_box / (problem.n_spheres * 6 * np.pi * problem.radius * U)
    else:
        U, G = problem.U_inflow, 0.0
        # an isolated sphere (tube): <F> is K, the phi correction belongs to arrays
        phi = 0.0 if problem.kind == "tube" else problem.phi
        balance = inlet_pressure_force(problem, p) if problem.kind == "duct" else None
        summary = drag_summary(forces[:, 0], U, phi, problem.radius, F_x_traction=traction[:, 0],
                               balance=balance)
    wall["post_s"] = time.perf_counter() - t0
    result = {"U": float(U), "G": float(G), "forces": forces.tolist(),
              "forces_traction": traction.tolist(), **summary}
    return {"result": result, "solver": info, "wall_s": wall, "fields": (w, u, p)}


def run_case(case: dict, comm=MPI.COMM_WORLD, progress=print, checkpoint: str | None = None) -> dict:
    """Run one validated case (see :mod:`fem_dns.case`), write its record and outputs, append
    to the run CSV; return the record. ``checkpoint``: the Oldroyd-B continuation's checkpoint
    stem, in place of the case's ``[oldroyd_b] checkpoint``.

    Raises
    ------
    DnsError
        Bad input or a diverged solve; then nothing is written.
    """
    t_start = time.perf_counter()
    name = case["case"]["name"]
    say = progress if comm.rank == 0 else (lambda *a, **k: None)
    run_csv = case["output"]["run_csv"] or Path(case["output"]["dir"]) / "runs.csv"
    check_run_csv(run_csv)  # refuse before computing, not after
    say(f"[{name}] mesh ...", flush=True)
    mesh_path, build_s, reused = prepare_mesh(case, comm)
    drive, fluid = case["drive"], case["fluid"]
    meta_kind = json.loads(Path(mesh_path).with_suffix(".json").read_text()).get("kind") \
        if Path(mesh_path).with_suffix(".json").is_file() else None
    periodic = meta_kind not in ("duct", "tube")
    if not periodic and drive["G"] is not None:
        raise DnsError(f"{name}: drive.G applies to a periodic box only; the {meta_kind} is driven by drive.U")
    eta_s = fluid["beta"] if fluid["model"] == "oldroyd_b" else 1.0
    problem = load_problem(mesh_path, eta_s=eta_s, G=(drive["G"] or 1.0) if periodic else 0.0,
                           U_inflow=0.0 if periodic else (drive["U"] or 1.0), phi=case["mesh"]["phi"],
                           comm=comm)
    settings = LinearSolverSettings(**case["solver"])
    n_dofs_hint = problem.mesh.topology.index_map(3).size_global
    say(f"[{name}] {problem.kind}, {problem.n_spheres} spheres, {n_dofs_hint} cells, "
        f"{comm.size} rank(s): solving ...", flush=True)
    if fluid["model"] == "oldroyd_b":
        from fem_dns import oldroyd_b
        result = oldroyd_b.solve(problem, case, log=say, checkpoint=checkpoint)
        result.pop("fields", None)  # polymer fields: written by fem_dns.viscoelastic_output
        out = {"solver": result.pop("solver"), "wall_s": result.pop("wall_s")}
        fields = None
    else:
        out = newtonian_result(problem, settings, U_target=drive["U"] if periodic else None)
        fields, result = out.pop("fields"), out["result"]
    wall = dict(out["wall_s"])
    wall["mesh_build_s"] = build_s
    wall["mesh_read_s"] = problem.timings["mesh_read_s"]

    t0 = time.perf_counter()
    out_dir = Path(case["output"]["dir"])
    outputs = {}
    if fields is not None and (case["output"]["fields"] or case["output"]["cut_png"]):
        from fem_dns.output import plot_velocity_cut, write_fields
        _, u, p = fields
        if case["output"]["fields"]:
            outputs["fields"] = write_fields(problem, u, p, out_dir / "fields", name)
        if case["output"]["cut_png"]:
            outputs["cut_png"] = plot_velocity_cut(problem, u.collapse(), result["U"], out_dir / f"{name}_cut.png")
    if case["output"]["histogram_png"] and comm.rank == 0:
        from fem_dns.output import plot_force_histogram
        outputs["histogram_png"] = plot_force_histogram(result["F_per_sphere"], result["F"],
                                                        out_dir / f"{name}_forces.png")
    wall["output_s"] = time.perf_counter() - t0
    wall["total"] = time.perf_counter() - t_start

    meta = problem.meta
    record = {
        "case": case_entry(case),
        "mesh": {"path": str(mesh_path), "reused": reused, "kind": problem.kind,
                 "configuration_kind": meta.get("kind"), "n_spheres": problem.n_spheres,
                 "phi": problem.phi, "phi_nominal": meta.get("phi_nominal"), "seed": meta.get("seed"),
                 "h_sphere": meta.get("h_sphere"), "h_bulk": meta.get("h_bulk"),
                 "geometry_order": problem.geometry_order, "n_cells": int(n_dofs_hint),
                 "V_box": problem.V_box, "gap_min": meta.get("gap_min")},
        "n_ranks": comm.size,
        # peak resident memory summed over the ranks (Linux ru_maxrss is in KiB)
        "peak_memory_mb": comm.allreduce(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, op=MPI.SUM) / 1024,
        "solver": out["solver"],
        "solver_settings": settings_dict(settings),
        "result": result,
        "outputs": outputs,
        "wall_s": wall,
        "provenance": provenance(stage="fem_dns", n_ranks=comm.size, case_file=case.get("source", "")),
    }
    if comm.rank == 0:
        path = record_path(case)
        row = run_row(record, path)
        write_record(path, record)
        append_run_csv(run_csv, row)
        msg = f"K = {result['K']:.5g}, <F> = {result['F']:.5g}"
        if "force_balance_rel_diff" in result:
            msg += f", force balance rel. diff {result['force_balance_rel_diff']:.2e}"
        say(f"[{name}] {msg}; {wall['total']:.1f} s -> {path}", flush=True)
    comm.barrier()
    return record


def finished_record(case: dict) -> dict | None:
    """The record a previous run wrote for exactly this case (same case table, sweep expanded),
    or None. Records are written whole or not at all, so one that parses is complete."""
    path = record_path(case)
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return record if record.get("case") == case_entry(case) and "result" in record else None


def write_tables(cases: list[dict], records: list[dict]) -> None:
    """Write each distinct ``output.table_csv`` of ``cases`` as the closure table
    (:func:`fem_dns.records.aggregate`) over the records of the cases that name it."""
    tables: dict[str, list[dict]] = {}
    for c, record in zip(cases, records):
        if c["output"]["table_csv"]:
            tables.setdefault(c["output"]["table_csv"], []).append(run_row(record))
    for table_csv, rows in tables.items():
        write_table(table_csv, aggregate(rows),
                    comment="fem_dns closure table: <F> (seed Eq. 6) averaged over nc "
                            "configurations, std_err by seed Eq. 7")


def run_cases(cases: list[dict], comm=MPI.COMM_WORLD, progress=print, resume: bool = True) -> list[dict]:
    """Run every case (sweeps expanded); afterwards write each distinct ``output.table_csv`` as
    the closure table (:func:`write_tables`) over the cases of this call that name it.

    With ``resume`` a case whose record from an earlier run of the identical case exists is not
    recomputed (a killed sweep restarts where it stopped and gives the same table). A sweep whose
    record path holds a record of a different case definition is refused before anything runs
    (:func:`fem_dns.records.check_no_conflicting_records`).
    """
    expanded = [c for case in cases for c in expand_sweep(case)]
    if any(case.get("sweep") for case in cases):
        check_no_conflicting_records(expanded)
    say = progress if comm.rank == 0 else (lambda *a, **k: None)
    records = []
    for c in expanded:
        done = finished_record(c) if resume else None
        if done is not None:
            say(f"[{c['case']['name']}] done in an earlier run: <F> = {done['result']['F']:.5g} (kept)", flush=True)
        records.append(done if done is not None else run_case(c, comm, progress))
    if comm.rank == 0:
        write_tables(expanded, records)
    return records
