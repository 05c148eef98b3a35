"""Newton with backtracking on the monolithic Oldroyd-B forms, and the pseudo-time fallback.

dolfinx 0.5.2's NewtonSolver has neither a line search nor a divergence stop (DESIGN.md section
3), so the loop is written here on the assembled residual and Jacobian. A failed solve leaves the
state where it started: nothing of a failed attempt is ever kept or written.

A periodic box driven at a prescribed superficial velocity adds one scalar unknown, the driving
gradient G, and one linear constraint, U(w) = U_target (``ScalarConstraint``). Newton then solves
the bordered system

    [ J    dF/dG ] [dw]   [F         ]
    [ c^T  0     ] [dG] = [U - target],     c_j = dU/dw_j,

by block elimination with two solves of J per iteration (one factorisation): G is found together
with the flow, with no outer iteration on G.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import dolfinx_mpc
import numpy as np
from dolfinx import fem
from dolfinx.fem import petsc as fem_petsc
from mpi4py import MPI
from petsc4py import PETSc

from fem_dns.errors import SolverDivergedError
from fem_dns.linear_solvers import ViscoelasticLinearSettings, checked_solve, viscoelastic_ksp
from fem_dns.sparsity import compact_matrix, component_coupling
from fem_dns.stokes import _field_index_sets


@dataclass
class NewtonSettings:
    """Stopping rules: ||F||_2 <= atol or <= rtol * ||F_0||; at most ``max_iterations``;
    backtracking halves the step down to ``min_step`` while ||F|| does not decrease by the
    Armijo factor (1 - 1e-4 s)."""

    atol: float = 1e-9
    rtol: float = 1e-10
    max_iterations: int = 25
    min_step: float = 1.0 / 64


@dataclass
class ScalarConstraint:
    """A scalar unknown g entering the residual through a Constant, fixed by a linear functional
    of the state: ell(w) = target (periodic box: g = G, ell = U, the superficial velocity).

    value : the dolfinx Constant g (changed in place by Newton)
    dF_dvalue : UFL linear form, the derivative of the residual with respect to g
    functional : UFL linear form whose assembled vector c gives ell(w) = c . w (ell linear in w)
    target : the value ell must take
    """

    value: object
    dF_dvalue: object
    functional: object
    target: float

    def get(self) -> float:
        return float(self.value.value)

    def set(self, g: float) -> None:
        self.value.value = float(g)


@dataclass
class NewtonReport:
    converged: bool
    iterations: int
    residuals: list = field(default_factory=list)
    reason: str = ""


class MonolithicNewton:
    """Newton on F(w) = 0 for the mixed state w with Dirichlet ``bcs`` (exact Jacobian J).

    The boundary values are imposed on the state before each solve, so the updates vanish on
    Dirichlet dofs and no lifting is needed; with a dolfinx_mpc constraint ``mpc`` (periodic
    box) the systems are assembled on the constrained space and the slaves back-substituted.
    With a ``ScalarConstraint`` the norm watched is sqrt(||F||^2 + (ell(w) - target)^2).
    ``linear`` chooses MUMPS or the fieldsplit Krylov solver (``linear_solvers``); every linear
    solve's iterations and converged reason are kept in ``linear_log``. A diverged one
    (``SolverDivergedError``) ends the solve as not converged, with the state restored: the caller
    falls back (steady Newton to pseudo-time, a pseudo-time step to a shorter one), never uses it.
    """

    def __init__(self, F, J, state: fem.Function, bcs, settings: NewtonSettings | None = None,
                 mpc=None, constraint: ScalarConstraint | None = None,
                 linear: ViscoelasticLinearSettings | None = None):
        self.state = state
        self.bcs = bcs
        self.mpc = mpc
        self.constraint = constraint
        self.settings = settings or NewtonSettings()
        self.F = fem.form(F)
        self.J = fem.form(J)
        self.A = self._assemble_matrix(None)
        self.b = self._assemble_vector(self.F)
        self.dx = self.b.duplicate()  # ghosted like b, so that the update can be scattered
        self.work = self.b.duplicate()
        imap = state.function_space.dofmap.index_map
        self.n_owned = imap.size_local * state.function_space.dofmap.index_map_bs
        self.comm = comm = state.function_space.mesh.comm
        if constraint is not None:
            # both constant: dF/dG = -(e_x, v) and c_j = (e_x, phi_j) / V_box
            self.column = self._assemble_vector(fem.form(constraint.dF_dvalue))
            fem_petsc.set_bc(self.column, bcs, scale=0.0)
            self.dz = self.b.duplicate()
            c = fem_petsc.assemble_vector(fem.form(constraint.functional))
            c.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
            self.c = c.array_r[:self.n_owned].copy()
            c.destroy()
            self.dvalue = 0.0
        self.linear = linear or ViscoelasticLinearSettings()
        fields = None
        if self.linear.method == "fieldsplit":
            W = state.function_space
            fields = _field_index_sets(W, W if mpc is None else mpc.function_space)
        self.ksp = viscoelastic_ksp(self.A, self.linear, fields)
        self.linear_log = []
        self.linear_solves = 0

    def destroy(self) -> None:
        """Free the PETSc objects (the KSP with its block preconditioner, the Jacobian, the
        vectors). PETSc holds the preconditioner's Python context, so they are not freed with
        this object: a sweep of chained Wi cases in one process grew by ~1.2 GB a case at 208k
        unknowns (issue 18, h_sphere 0.16) without this."""
        for name in ("ksp", "A", "b", "dx", "work", "column", "dz"):
            obj = getattr(self, name, None)
            if obj is not None:
                obj.destroy()
                setattr(self, name, None)

    def _create_matrix(self):
        """The Jacobian's matrix, on the compact pattern of ``fem_dns.sparsity`` (a third of
        dolfinx's entries on the periodic arrays, without its pattern's transient) where that
        applies, else dolfinx's (dolfinx_mpc's) own."""
        table = component_coupling(self.J, self.state.function_space)
        A = None if table is None else compact_matrix(self.J, self.state.function_space, table, self.mpc)
        if A is not None:
            return A
        return (fem_petsc.create_matrix(self.J) if self.mpc is None
                else dolfinx_mpc.assemble_matrix(self.J, self.mpc, bcs=self.bcs))

    def _assemble_matrix(self, A):
        if A is None:
            return self._create_matrix()
        if self.mpc is None:
            fem_petsc.assemble_matrix(A, self.J, bcs=self.bcs)
        else:
            dolfinx_mpc.assemble_matrix(self.J, self.mpc, bcs=self.bcs, A=A)
        return A

    def _assemble_vector(self, form, b=None):
        """The residual-like vector of ``form`` (ghost contributions added, owner's values)."""
        if b is None:
            b = (fem_petsc.create_vector(form) if self.mpc is None
                 else dolfinx_mpc.assemble_vector(form, self.mpc))
        with b.localForm() as b_local:
            b_local.set(0.0)
        if self.mpc is None:
            fem_petsc.assemble_vector(b, form)
        else:
            dolfinx_mpc.assemble_vector(form, self.mpc, b=b)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return b

    def functional_value(self, vector) -> float:
        """ell(w) = c . w over the owned dofs (slaves back-substituted), global."""
        return float(self.comm.allreduce(float(self.c @ vector[:self.n_owned]), op=MPI.SUM))

    def constraint_residual(self) -> float:
        """ell(w) - target (0 without a constraint)."""
        if self.constraint is None:
            return 0.0
        return self.functional_value(self.state.x.array) - self.constraint.target

    def _backsubstitute(self, vec) -> None:
        """Slave values from their masters. dolfinx_mpc's backsubstitution *adds* the masters'
        contribution to what the slave entry holds (zero after a constrained solve), so the
        slave entries are zeroed first: without this, a state that starts periodic (u = e_x)
        had every slave velocity at master + 1 (the corner region of the cell went wrong)."""
        with vec.localForm() as local:
            local.array[self.mpc.slaves] = 0.0
        self.mpc.backsubstitution(vec)

    def impose_boundary_values(self) -> None:
        fem_petsc.set_bc(self.state.vector, self.bcs)
        self.state.x.scatter_forward()
        if self.mpc is not None:
            # back-substitute on a vector of the constrained space: its ghosts hold the masters
            # a rank's slaves need, which the state's own ghosts (space W) may not
            n = self.n_owned
            with self.work.localForm() as local:
                local.array[:n] = self.state.x.array[:n]
            self.work.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
            self._backsubstitute(self.work)
            self.state.x.array[:n] = self.work.array_r[:n]
            self.state.x.scatter_forward()

    def residual_norm(self) -> float:
        """||F(w)||_2 over the free (and, with a constraint, master) dofs; with a scalar
        constraint, sqrt(||F||^2 + (ell(w) - target)^2)."""
        self._assemble_vector(self.F, self.b)
        fem_petsc.set_bc(self.b, self.bcs, scale=0.0)
        norm = float(np.hypot(self.b.norm(), self.constraint_residual()))
        return norm if np.isfinite(norm) else float("inf")

    def _solve(self, rhs, out) -> None:
        self.linear_log.append(checked_solve(self.ksp, rhs, out))
        out.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        if self.mpc is not None:
            self._backsubstitute(out)
        self.linear_solves += 1

    def _newton_direction(self) -> None:
        self.A.zeroEntries()
        self._assemble_matrix(self.A)
        self.A.assemble()
        self._solve(self.b, self.dx)  # b holds F(w) from the last residual_norm()
        if self.constraint is not None:
            # block elimination of the border: dw = y - dG z with J y = F, J z = dF/dG
            self._solve(self.column, self.dz)
            cy, cz = self.functional_value(self.dx.array_r), self.functional_value(self.dz.array_r)
            self.dvalue = (cy - self.constraint_residual()) / cz
            self.dx.axpy(-self.dvalue, self.dz)
            self.dx.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def _set(self, x0: np.ndarray, step: float, g0: float | None) -> None:
        # w = w0 - step * dx on the owned dofs, then the ghosts (and g = g0 - step * dg)
        n = self.n_owned
        self.state.x.array[:n] = x0[:n] - step * self.dx.array_r[:n]
        self.state.x.scatter_forward()
        if self.constraint is not None:
            self.constraint.set(g0 - step * self.dvalue)

    def solve(self) -> NewtonReport:
        s = self.settings
        self.impose_boundary_values()
        start = self.state.x.array.copy()
        g_start = self.constraint.get() if self.constraint is not None else None
        norm = self.residual_norm()
        report = NewtonReport(False, 0, [norm])
        if not np.isfinite(norm):
            report.reason = "residual not finite at the initial state"
            return report
        threshold = max(s.atol, s.rtol * norm)
        comm = self.comm
        for it in range(1, s.max_iterations + 1):
            if norm <= threshold:
                report.converged, report.iterations = True, it - 1
                return report
            try:
                self._newton_direction()
            except SolverDivergedError as err:  # the KSP's reason is the same on every rank
                report.reason = f"linear solve failed at iteration {it}: {err}"
                break
            if not comm.allreduce(bool(np.all(np.isfinite(self.dx.array_r))), op=MPI.LAND):
                report.reason = f"linear solve gave a non-finite update at iteration {it}"
                break
            x0 = self.state.x.array.copy()
            g0 = self.constraint.get() if self.constraint is not None else None
            step = 1.0
            while True:
                self._set(x0, step, g0)
                trial = self.residual_norm()
                if np.isfinite(trial) and trial <= (1 - 1e-4 * step) * norm:
                    break
                step /= 2
                if step < s.min_step:
                    break
            if step < s.min_step:
                report.reason = (f"line search failed at iteration {it} (||F|| = {norm:.3e}, "
                                 f"no decrease down to step {s.min_step:g})")
                break
            norm = trial
            report.residuals.append(norm)
        else:
            if norm <= threshold:
                report.converged, report.iterations = True, s.max_iterations
                return report
            report.reason = f"no convergence in {s.max_iterations} iterations (||F|| = {norm:.3e})"
        report.iterations = len(report.residuals) - 1
        self.state.x.array[:] = start  # a failed solve leaves the state as it found it
        if self.constraint is not None:
            self.constraint.set(g_start)
        return report
