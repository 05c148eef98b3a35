"""Oldroyd-B DNS of a ``FlowProblem`` (periodic box, duct, tube in 3D): the case runner's entry.

``solve(problem, case)`` marches Wi by continuation (``fem_dns.continuation``) on the monolithic
log-conformation DEVSS-G forms (``fem_dns.viscoelastic_forms``, 3D Cardano kernel) and returns
the Newtonian result keys (U, G, K, F, force balance, solver) plus the viscoelastic record.

In a periodic box the superficial velocity is imposed, U = 1, so that Wi = lambda U / a is the
requested one: the problem is nonlinear in the driving G, so G is a global scalar unknown of the
Newton solve, fixed by the constraint U(w) = 1 (``viscoelastic_newton.ScalarConstraint``, the
second option of DESIGN.md section 3; an outer rescaling of G needed a full Newton solve per
update). The U reached is recorded.

The per-sphere forces are the reaction forces of the discrete momentum equation (the velocity
rows of the monolithic residual at each sphere's dofs, ``forces.sphere_reaction_forces``), so
that their sum meets G V_box to solver tolerance and Wi -> 0 compares with the Newtonian K of
the same mesh; the direct traction quadrature with tau_p (``forces.sphere_forces``) is reported
as the independent check.

Case options, table ``[oldroyd_b]`` (all optional):
    wi_path           list of Wi before the requested one (default: 0.25, 0.5, 1, 2, ... below Wi)
    checkpoint        path stem for the continuation checkpoint (resume after a kill)
    max_pseudo_steps  pseudo-time steps per Wi (default 300)
    dt_initial        first pseudo-time step, units a/U (default 0.1); a step whose Newton solve
                      fails is rejected and retried at dt / 4
    newton_max_iterations         iterations of the steady Newton solve (default 25)
    pseudo_newton_max_iterations  iterations per pseudo-time step (default 8): a step that needs
                      more is taken as too long
    krylov_max_iterations  FGMRES iteration limit of the fieldsplit solver (default 400); a solve
                      that reaches it fails the Newton solve it belongs to (which then falls back)
    krylov_restart    FGMRES restart length (default 100): FGMRES keeps 2 vectors of full length
                      per iteration of a cycle, so up to 8 x 2 x restart bytes an unknown
    linear_solver     "fieldsplit" (default: FGMRES + block preconditioner) or "mumps"
                      (``linear_solvers.viscoelastic_ksp``; MUMPS took 35-55 s per factorisation of a
                      15k-unknown simple cubic cell here, the fieldsplit solve 1.7 s)
"""
from __future__ import annotations

from dataclasses import asdict, replace
import time

import numpy as np
import ufl
from dolfinx import fem

from fem_dns.case import wi_path
from fem_dns.continuation import (SteadyStateSettings, SteadyStateSolver, ViscoelasticSystem,
                                  continuation)
from fem_dns.errors import DnsError
from fem_dns.forces import drag_summary, sphere_forces, sphere_reaction_forces, superficial_velocity
from fem_dns.linear_solvers import VISCOELASTIC_METHODS, ViscoelasticLinearSettings
from fem_dns.periodic import periodic_constraint
from fem_dns.viscoelastic_forms import (Geometry, Parameters, conformation_spectrum, measure,
                                        mixed_element, oldroyd_b_residual, polymer_stress_of)
from fem_dns.viscoelastic_newton import ScalarConstraint
from fem_dns.viscoelastic_output import polymer_fields
from meshes import tags

GEOMETRY = Geometry("3d")
OPTIONS = {"wi_path": list, "checkpoint": str, "max_pseudo_steps": int, "linear_solver": str,
           "dt_initial": (int, float), "newton_max_iterations": int, "pseudo_newton_max_iterations": int,
           "krylov_max_iterations": int, "krylov_restart": int}


class OldroydBInputError(DnsError):
    """A fluid parameter or an [oldroyd_b] option outside its valid range."""


def validate_fluid(beta: float, Wi: float) -> None:
    """beta = eta_s / eta_0 must be in (0, 1) and Wi = lambda U / a >= 0 (0 is Newtonian)."""
    if not (isinstance(beta, (int, float)) and 0.0 < beta < 1.0):
        raise OldroydBInputError(f"beta (eta_s / eta_0) must be in (0, 1) for an Oldroyd-B fluid, "
                                 f"got {beta}")
    if not (isinstance(Wi, (int, float)) and np.isfinite(Wi) and Wi >= 0.0):
        raise OldroydBInputError(f"Wi (lambda U / a) must be >= 0, got {Wi}")


def validate_options(options: dict | None) -> dict:
    options = dict(options or {})
    for key, value in options.items():
        if key not in OPTIONS:
            raise OldroydBInputError(f"unknown [oldroyd_b] option {key!r}; valid: {sorted(OPTIONS)}")
        wanted = OPTIONS[key]
        if not isinstance(value, wanted) or isinstance(value, bool):
            name = "number" if isinstance(wanted, tuple) else wanted.__name__
            raise OldroydBInputError(f"[oldroyd_b] {key} must be a {name}, got {value!r}")
    for key in ("max_pseudo_steps", "newton_max_iterations", "pseudo_newton_max_iterations",
                "krylov_max_iterations", "krylov_restart"):
        if key in options and options[key] < 1:
            raise OldroydBInputError(f"[oldroyd_b] {key} must be >= 1, got {options[key]}")
    if "dt_initial" in options and not options["dt_initial"] > 0:
        raise OldroydBInputError(f"[oldroyd_b] dt_initial must be > 0 (units a/U), got {options['dt_initial']}")
    if options.get("linear_solver", "fieldsplit") not in VISCOELASTIC_METHODS:
        raise OldroydBInputError(f"[oldroyd_b] linear_solver must be one of {VISCOELASTIC_METHODS}, "
                                 f"got {options['linear_solver']!r}")
    return options


def solve(problem, case: dict, log=print, checkpoint: str | None = None) -> dict:
    """Steady Oldroyd-B flow of ``problem`` at the case's (beta, Wi), reached by continuation.

    Parameters
    ----------
    problem : fem_dns.problem.FlowProblem (periodic, duct or tube; eta_s = beta)
    case : validated case dict (``fem_dns.case``): ``fluid.beta``, ``fluid.Wi`` and the optional
        ``[oldroyd_b]`` table.
    log : progress callback (print-like); only rank 0's messages are passed to it.
    checkpoint : path stem of the continuation checkpoint, in place of ``[oldroyd_b] checkpoint``
        (a Slurm task shares one between the cases of a configuration, ``fem_dns.slurm``).

    Returns
    -------
    dict with U, G, K, F, F_per_sphere, force_balance_rel_diff (periodic), solver
    (method, iterations, global_size), viscoelastic (Wi path records with residual and <F>
    histories, largest eigenvalue of c), the fields (Functions u, p, tau_p, N1) under "fields",
    and wall times.

    Raises
    ------
    OldroydBInputError for a bad beta, Wi or option; ContinuationStopped when the requested Wi
    has no converged path (it says where and why).
    """
    t0 = time.perf_counter()
    fluid = case["fluid"]
    beta, Wi = float(fluid["beta"]), float(fluid["Wi"])
    validate_fluid(beta, Wi)
    if Wi == 0.0:
        raise OldroydBInputError("Wi = 0 is Newtonian: use [fluid] model = 'newtonian'")
    options = validate_options(case.get("oldroyd_b"))
    if abs(problem.eta_s - beta) > 1e-12:
        raise OldroydBInputError(f"the problem's solvent viscosity eta_s = {problem.eta_s} must equal "
                                 f"beta = {beta} (load_problem(..., eta_s=beta))")
    domain = problem.mesh
    W = fem.FunctionSpace(domain, mixed_element(domain, GEOMETRY))
    params = Parameters.create(domain, beta, Wi)
    state, state_old = fem.Function(W), fem.Function(W)
    U_scale = problem.U_inflow if problem.kind != "periodic" else 1.0
    state.sub(0).interpolate(lambda x: np.vstack([np.full(x.shape[1], U_scale),
                                                  np.zeros(x.shape[1]), np.zeros(x.shape[1])]))
    state.x.scatter_forward()
    state_old.x.array[:] = state.x.array
    bcs = problem.dirichlet_bcs(W)
    if problem.kind != "periodic":
        S, _ = W.sub(3).collapse()
        inlet = fem.locate_dofs_topological((W.sub(3), S), domain.topology.dim - 1,
                                            problem.facet_tags.find(tags.INLET))
        bcs.append(fem.dirichletbc(fem.Function(S), inlet, W.sub(3)))
    mpc, constraint, body_force = None, None, None
    G_const = fem.Constant(domain, float(problem.G))
    if problem.kind == "periodic":
        mpc = periodic_constraint(W, problem.box_min, problem.box_max, problem.periodic_axes, bcs)
        body_force = ufl.as_vector([G_const, 0, 0])
        v, dx = ufl.TestFunctions(W)[0], measure(domain)
        constraint = ScalarConstraint(G_const, -v[0] * dx, v[0] / problem.V_box * dx, target=1.0)
    F, J = oldroyd_b_residual(state, state_old, params, GEOMETRY, body_force=body_force)
    F_compiled = fem.form(F)

    def forces():
        """Reaction forces of the momentum rows (eta_0 U a), G V_s e_x included."""
        problem.G = float(G_const.value)
        return sphere_reaction_forces(problem, W, F_compiled)

    def mean_drag():
        """K = <F_t,i . e_x> / (6 pi a U) at the current state (U = 1 in a periodic box)."""
        return float(forces()[:, 0].mean() / (6 * np.pi * problem.radius))

    system = ViscoelasticSystem(state, state_old, params, F, J, bcs, mean_drag,
                                lambda: conformation_spectrum(state, GEOMETRY, domain.comm), mpc=mpc,
                                constraint=constraint)
    linear = ViscoelasticLinearSettings(method=options.get("linear_solver", "fieldsplit"),
                                        max_it=options.get("krylov_max_iterations",
                                                           ViscoelasticLinearSettings.max_it),
                                        restart=options.get("krylov_restart",
                                                            ViscoelasticLinearSettings.restart))
    defaults = SteadyStateSettings()
    settings = SteadyStateSettings(
        max_pseudo_steps=options.get("max_pseudo_steps", defaults.max_pseudo_steps),
        dt_initial=float(options.get("dt_initial", defaults.dt_initial)),
        newton=replace(defaults.newton, max_iterations=options.get("newton_max_iterations",
                                                                    defaults.newton.max_iterations)),
        pseudo_newton=replace(defaults.pseudo_newton, max_iterations=options.get(
            "pseudo_newton_max_iterations", defaults.pseudo_newton.max_iterations)),
        linear=linear)
    # every rank runs the same continuation: one progress log, not one per rank
    solver = SteadyStateSolver(system, settings, log if domain.comm.rank == 0 else (lambda *a, **k: None))
    path = wi_path(case)
    # a checkpoint names dofs by coordinate: it resumes on any number of ranks
    key = {"mesh": problem.mesh_path, "beta": beta,
           "dofs": W.dofmap.index_map.size_global * W.dofmap.index_map_bs}
    try:
        records = continuation(solver, path, checkpoint or options.get("checkpoint"), key)
    finally:
        solver.newton.destroy()

    reaction = forces()
    u, p = ufl.split(state)[:2]
    traction = sphere_forces(problem, u, p, polymer_stress_of(ufl.split(state)[3], params, GEOMETRY))
    periodic = problem.kind == "periodic"
    U = superficial_velocity(problem, u) if periodic else problem.U_inflow
    summary = drag_summary(reaction[:, 0], U, problem.phi if problem.kind != "tube" else 0.0,
                           problem.radius, G=problem.G if periodic else 0.0,
                           V_box=problem.V_box if periodic else None, F_x_traction=traction[:, 0])
    final = records[-1]
    return {"U": float(U), "G": float(problem.G), "forces": reaction.tolist(),
            "forces_traction": traction.tolist(), **summary,
            "solver": {"method": f"monolithic Newton ({linear.method}) + pseudo-time + Wi "
                                 "continuation" + (", G bordered by U = 1" if periodic else ""),
                       "linear_settings": asdict(linear),
                       "ksp_iterations": [i for r in records for i in r.get("ksp_iterations", [])],
                       "iterations": int(sum(r["newton_iterations"] for r in records)),
                       "linear_solves": int(sum(r["linear_solves"] for r in records)),
                       "global_size": key["dofs"]},
            "viscoelastic": {"beta": beta, "Wi": Wi, "wi_path": path,
                             "records": records, "c_max_eigenvalue":
                                 final["conformation"]["c_max_eigenvalue"],
                             "c_min_eigenvalue": final["conformation"]["c_min_eigenvalue"],
                             "spd": final["conformation"]["spd"]},
            "fields": polymer_fields(state, params, GEOMETRY),
            "wall_s": {"oldroyd_b": time.perf_counter() - t0}}
