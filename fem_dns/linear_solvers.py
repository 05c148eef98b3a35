"""How the saddle-point systems are solved: a direct solver (MUMPS) for small problems, MINRES
with a block-diagonal preconditioner (algebraic multigrid on the velocity block, the pressure mass
matrix for the Schur complement) for large ones.

Every solve returns a record of what was done (method, tolerances, iterations, PETSc's converged
reason, the true relative residual); a solve that did not converge raises
:class:`~fem_dns.errors.SolverDivergedError` and is never a result.
"""
from __future__ import annotations

from dataclasses import dataclass, asdict
import itertools
import time

import numpy as np
from petsc4py import PETSc

from fem_dns.errors import DnsError, SolverDivergedError

METHODS = ("auto", "direct", "krylov")
VELOCITY_PCS = ("hypre", "gamg")
# A solve is accepted only if the true residual ||b - A x|| / ||b|| is below this.
MAX_TRUE_RESIDUAL = 1e-6
_prefix_counter = itertools.count()


@dataclass
class LinearSolverSettings:
    """Choice and tolerances of the linear solver.

    Attributes
    ----------
    method : {"auto", "direct", "krylov"}
        "auto" takes MUMPS up to ``direct_max_dofs`` unknowns and MINRES above.
    direct_max_dofs : int
        Size (global number of unknowns) up to which "auto" chooses the direct solver.
    rtol, atol : float
        Krylov tolerances on the preconditioned residual.
    max_it : int
        Krylov iteration limit; reaching it is a divergence.
    velocity_pc : {"hypre", "gamg"}
        Algebraic multigrid on the velocity block (BoomerAMG or PETSc GAMG).
    """
    method: str = "auto"
    direct_max_dofs: int = 10_000
    rtol: float = 1e-9
    atol: float = 1e-13
    max_it: int = 1000
    velocity_pc: str = "hypre"

    def __post_init__(self):
        if self.method not in METHODS:
            raise DnsError(f"solver.method must be one of {METHODS}, got {self.method!r}")
        if self.velocity_pc not in VELOCITY_PCS:
            raise DnsError(f"solver.velocity_pc must be one of {VELOCITY_PCS}, got {self.velocity_pc!r}")
        if not (0.0 < self.rtol < 1.0):
            raise DnsError(f"solver.rtol must be in (0, 1), got {self.rtol}")
        if not (self.atol >= 0.0):
            raise DnsError(f"solver.atol must be >= 0, got {self.atol}")
        if int(self.max_it) < 1 or int(self.direct_max_dofs) < 0:
            raise DnsError("solver.max_it must be >= 1 and solver.direct_max_dofs >= 0")

    def chosen_method(self, n_dofs: int) -> str:
        """"direct" or "krylov" for a system of ``n_dofs`` unknowns."""
        if self.method != "auto":
            return self.method
        return "direct" if n_dofs <= self.direct_max_dofs else "krylov"


def _configure_direct(ksp):
    ksp.setType("preonly")
    pc = ksp.getPC()
    pc.setType("lu")
    pc.setFactorSolverType("mumps")
    opts = PETSc.Options()
    prefix = ksp.getOptionsPrefix()
    # extra MUMPS workspace: the P2 fill-in of 3D meshes overruns the default estimate
    opts[f"{prefix}mat_mumps_icntl_14"] = 100


def _configure_krylov(ksp, settings, velocity_is, pressure_is):
    ksp.setType("minres")
    ksp.setTolerances(rtol=settings.rtol, atol=settings.atol, max_it=int(settings.max_it))
    ksp.setNormType(PETSc.KSP.NormType.PRECONDITIONED)
    pc = ksp.getPC()
    pc.setType("fieldsplit")
    pc.setFieldSplitType(PETSc.PC.CompositeType.ADDITIVE)
    pc.setFieldSplitIS(("u", velocity_is), ("p", pressure_is))
    opts = PETSc.Options()
    prefix = ksp.getOptionsPrefix()
    opts[f"{prefix}fieldsplit_u_ksp_type"] = "preonly"
    opts[f"{prefix}fieldsplit_p_ksp_type"] = "preonly"
    opts[f"{prefix}fieldsplit_p_pc_type"] = "jacobi"
    if settings.velocity_pc == "hypre":
        _set_boomeramg(opts, f"{prefix}fieldsplit_u_")
    else:
        opts[f"{prefix}fieldsplit_u_pc_type"] = "gamg"


def _set_boomeramg(opts, prefix):
    """BoomerAMG on the block whose options start with ``prefix``."""
    opts[f"{prefix}pc_type"] = "hypre"
    opts[f"{prefix}pc_hypre_type"] = "boomeramg"
    # the usual settings for 3D elliptic blocks: aggressive HMIS coarsening with
    # long-range interpolation; fewer, cheaper V-cycles than the default Falgout
    # (simple cubic c = 0.216, 91k unknowns: 158 MINRES iterations in 50 s instead of 119 in 88 s)
    boomeramg = f"{prefix}pc_hypre_boomeramg"
    opts[f"{boomeramg}_strong_threshold"] = 0.5
    opts[f"{boomeramg}_coarsen_type"] = "HMIS"
    opts[f"{boomeramg}_interp_type"] = "ext+i"
    opts[f"{boomeramg}_P_max"] = 4
    opts[f"{boomeramg}_agg_nl"] = 1


def solve_saddle_point(A, b, x, settings: LinearSolverSettings, P=None,
                       velocity_is=None, pressure_is=None) -> dict:
    """Solve ``A x = b`` as ``settings`` say and return what was done.

    Parameters
    ----------
    A, P : petsc4py.PETSc.Mat
        System matrix and (Krylov only) the block preconditioner matrix.
    b, x : petsc4py.PETSc.Vec
        Right-hand side and solution (overwritten).
    velocity_is, pressure_is : petsc4py.PETSc.IS
        Global indices of the velocity and pressure unknowns (Krylov only).

    Returns
    -------
    dict
        method, ksp/pc types, tolerances, iterations, converged_reason (PETSc code and name),
        true relative residual, global size, solve wall time (s).

    Raises
    ------
    SolverDivergedError
        PETSc reports divergence, or the true relative residual exceeds ``MAX_TRUE_RESIDUAL``.
    """
    n = A.getSize()[0]
    method = settings.chosen_method(n)
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOptionsPrefix(f"fem_dns_{next(_prefix_counter)}_")
    if method == "direct":
        ksp.setOperators(A)
        _configure_direct(ksp)
    else:
        if P is None or velocity_is is None or pressure_is is None:
            raise DnsError("the Krylov solver needs the preconditioner matrix and the field index sets")
        ksp.setOperators(A, P)
        _configure_krylov(ksp, settings, velocity_is, pressure_is)
    ksp.setFromOptions()
    t0 = time.perf_counter()
    ksp.solve(b, x)
    wall = time.perf_counter() - t0
    reason = ksp.getConvergedReason()
    r = b.duplicate()
    A.mult(x, r)
    r.aypx(-1.0, b)
    b_norm = b.norm()
    true_residual = r.norm() / b_norm if b_norm > 0 else r.norm()
    info = {
        "method": method,
        "ksp_type": ksp.getType(),
        "pc_type": ksp.getPC().getType(),
        "factor": "mumps" if method == "direct" else None,
        "velocity_pc": settings.velocity_pc if method == "krylov" else None,
        "rtol": settings.rtol if method == "krylov" else None,
        "atol": settings.atol if method == "krylov" else None,
        "max_it": int(settings.max_it) if method == "krylov" else None,
        "iterations": int(ksp.getIterationNumber()),
        "converged_reason": int(reason),
        "converged_reason_name": reason_name(reason),
        "true_relative_residual": float(true_residual),
        "global_size": int(n),
        "solve_wall_s": wall,
    }
    ksp.destroy()
    r.destroy()
    if reason < 0 or not np.isfinite(true_residual) or true_residual > MAX_TRUE_RESIDUAL:
        raise SolverDivergedError(
            f"linear solve did not converge: {info['ksp_type']}/{info['pc_type']} reason "
            f"{info['converged_reason_name']} ({reason}) after {info['iterations']} iterations, "
            f"true relative residual {true_residual:.3e} (must be <= {MAX_TRUE_RESIDUAL:g})")
    return info


def reason_name(reason: int) -> str:
    """PETSc's name of a KSP converged reason code (``CONVERGED_RTOL``, ``DIVERGED_ITS``, ...)."""
    names = {v: k for k, v in vars(PETSc.KSP.ConvergedReason).items() if isinstance(v, int)}
    return names.get(int(reason), "UNKNOWN")


# The monolithic Oldroyd-B Jacobian (u, p, G, Psi; fem_dns.viscoelastic_forms): MUMPS, or FGMRES
# preconditioned by a block Gauss-Seidel sweep over (u, p) -> G -> Psi (BlockGaussSeidel), with an upper Schur
# factorisation on (u, p): BoomerAMG on the velocity block and on the Schur complement
# approximation B diag(A_uu)^-1 B^T ("selfp"), Jacobi on the G block (the DEVSS projection's
# P1 mass matrix) and ILU(0) (block Jacobi + ILU in parallel) on the advection-dominated Psi
# block. DESIGN.md section 3; measured against MUMPS in benchmarks/oldroyd_arrays.md.
VISCOELASTIC_METHODS = ("mumps", "fieldsplit")


@dataclass
class ViscoelasticLinearSettings:
    """Linear solver of the Newton steps of the Oldroyd-B solver.

    method : "mumps" (direct) or "fieldsplit" (FGMRES with the block preconditioner above)
    rtol, atol : FGMRES tolerances on the unpreconditioned residual (right preconditioning)
    max_it : FGMRES iteration limit (reaching it is a divergence); restart : FGMRES restart length
        (FGMRES keeps 2 restart vectors of full length: 200 was 3.2 kB an unknown, 100 is 1.6 kB;
        30 (0.48 kB) cost 24% more Krylov iterations at Wi 1 and lost steady Newton at Wi 4 on
        the simple cubic cell within 400 iterations; benchmarks/oldroyd_memory.md)
    """
    method: str = "mumps"
    rtol: float = 1e-8
    atol: float = 1e-14
    max_it: int = 400
    restart: int = 100

    def __post_init__(self):
        if self.method not in VISCOELASTIC_METHODS:
            raise DnsError(f"the Oldroyd-B linear solver must be one of {VISCOELASTIC_METHODS}, "
                           f"got {self.method!r}")
        if not (0.0 < self.rtol < 1.0) or self.atol < 0 or int(self.max_it) < 1 or int(self.restart) < 1:
            raise DnsError("Oldroyd-B linear solver: need 0 < rtol < 1, atol >= 0, max_it >= 1, "
                           "restart >= 1")


def viscoelastic_ksp(A, settings: ViscoelasticLinearSettings, fields=None):
    """A KSP on the monolithic Oldroyd-B Jacobian ``A``.

    Parameters
    ----------
    A : petsc4py.PETSc.Mat (assembled in place before every solve; the KSP follows it)
    settings : ViscoelasticLinearSettings
    fields : the four PETSc index sets (u, p, G, Psi) of the owned unknowns (fieldsplit only)
    """
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOptionsPrefix(f"fem_dns_ve_{next(_prefix_counter)}_")
    ksp.setOperators(A)
    prefix = ksp.getOptionsPrefix()
    opts = PETSc.Options()
    if settings.method == "mumps":
        _configure_direct(ksp)
        ksp.setFromOptions()
        return ksp
    if fields is None or len(fields) != 4:
        raise DnsError("the fieldsplit solver needs the index sets of u, p, G and Psi")
    u, p, G, Psi = fields
    up = u.expand(p)
    up.sort()
    ksp.setType("fgmres")
    ksp.setTolerances(rtol=settings.rtol, atol=settings.atol, max_it=int(settings.max_it))
    ksp.setGMRESRestart(int(settings.restart))
    pc = ksp.getPC()
    pc.setType("python")
    pc.setPythonContext(BlockGaussSeidel((("up", up), ("G", G), ("Psi", Psi)), prefix))
    for name in ("up", "G", "Psi"):
        opts[f"{prefix}fieldsplit_{name}_ksp_type"] = "preonly"
    inner = f"{prefix}fieldsplit_up_"
    opts[f"{inner}pc_type"] = "fieldsplit"
    opts[f"{inner}pc_fieldsplit_detect_saddle_point"] = "true"  # zero pressure diagonal
    opts[f"{inner}pc_fieldsplit_type"] = "schur"
    opts[f"{inner}pc_fieldsplit_schur_fact_type"] = "upper"
    opts[f"{inner}pc_fieldsplit_schur_precondition"] = "selfp"
    for split in ("0", "1"):
        opts[f"{inner}fieldsplit_{split}_ksp_type"] = "preonly"
    _set_boomeramg(opts, f"{inner}fieldsplit_0_")
    opts[f"{inner}fieldsplit_1_pc_type"] = "hypre"
    opts[f"{inner}fieldsplit_1_pc_hypre_type"] = "boomeramg"
    opts[f"{prefix}fieldsplit_G_pc_type"] = "jacobi"
    opts[f"{prefix}fieldsplit_Psi_pc_type"] = "ilu" if A.getComm().getSize() == 1 else "bjacobi"
    ksp.setFromOptions()
    return ksp


class BlockGaussSeidel:
    """A PCPYTHON context: one forward block Gauss-Seidel sweep over ``splits`` (name, IS),

        y = 0;  for each split i in order:  y_i = K_i^-1 (x - A y)_i,

    K_i the split's KSP on the diagonal block A_ii (options under ``prefix`` +
    ``fieldsplit_<name>_``). This is PCFIELDSPLIT's multiplicative sweep without its copy of
    the row blocks of A (``Afield``: every split's rows, all columns, a second Jacobian of
    1.5-1.6 kB an unknown on the arrays, benchmarks/oldroyd_memory.md); the residual costs one
    MatMult of A per split after the first instead of one of its rows.
    """

    def __init__(self, splits, prefix):
        self.splits = list(splits)
        self.prefix = prefix
        self.ksps, self.blocks, self.work = [], [], None

    def setUp(self, pc):
        """Extract the diagonal blocks (in place after the first time: A is re-assembled)."""
        A, _ = pc.getOperators()
        if self.ksps:
            for (_, iset), block in zip(self.splits, self.blocks):
                A.createSubMatrix(iset, iset, submat=block)
            return
        self.work = A.createVecLeft()
        for name, iset in self.splits:
            block = A.createSubMatrix(iset, iset)
            ksp = PETSc.KSP().create(A.getComm())
            ksp.setOptionsPrefix(f"{self.prefix}fieldsplit_{name}_")
            ksp.setOperators(block)
            ksp.setFromOptions()
            self.blocks.append(block)
            self.ksps.append(ksp)

    def destroy(self, pc):
        """Called by PCDestroy: the blocks are copies of the Jacobian's diagonal blocks (most of a
        solve's memory), freed with their KSPs."""
        for obj in self.ksps + self.blocks + ([self.work] if self.work is not None else []):
            obj.destroy()
        self.ksps, self.blocks, self.work = [], [], None

    def apply(self, pc, x, y):
        A, _ = pc.getOperators()
        y.set(0.0)
        for k, ((_, iset), ksp) in enumerate(zip(self.splits, self.ksps)):
            r = x
            if k > 0:
                A.mult(y, self.work)
                self.work.aypx(-1.0, x)
                r = self.work
            r_k, y_k = r.getSubVector(iset), y.getSubVector(iset)
            ksp.solve(r_k, y_k)
            r.restoreSubVector(iset, r_k)
            y.restoreSubVector(iset, y_k)


def checked_solve(ksp, b, x) -> dict:
    """``ksp.solve(b, x)`` with its record (iterations, converged reason and its name, wall s).

    Raises
    ------
    SolverDivergedError
        PETSc reports divergence (a diverged Krylov solve is never used as a Newton step).
    """
    t0 = time.perf_counter()
    ksp.solve(b, x)
    reason = int(ksp.getConvergedReason())
    info = {"ksp_type": ksp.getType(), "iterations": int(ksp.getIterationNumber()),
            "converged_reason": reason, "converged_reason_name": reason_name(reason),
            "solve_wall_s": time.perf_counter() - t0}
    if reason < 0:
        raise SolverDivergedError(
            f"linear solve did not converge: {info['ksp_type']}/{ksp.getPC().getType()} reason "
            f"{info['converged_reason_name']} ({reason}) after {info['iterations']} iterations")
    return info


def settings_dict(settings: LinearSolverSettings) -> dict:
    """The settings as a plain dict for the result record."""
    return asdict(settings)
