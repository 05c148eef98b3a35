"""Volume-averaged incompressible flow on the MAC grid (seed Eqs. 16-18), one backward-Euler step at a time.

What is solved (:class:`FluidProblem`), how (:class:`FluidSolver`) and the state it advances
(:class:`FluidState`) are separate. Per step, with porosity eps at the new time level::

    d(eps)/dt + div(eps U) = 0                                                    (Eq. 16)
    rho (d(eps U)/dt + div(eps U U)) = -eps grad P + div(eps eta grad U) + div(eps tau_p) - S_p   (Eq. 17)

SI units: U in m/s, P in Pa (the dynamic pressure: the hydrostatic part rho_f g.x is removed, so the
fluid carries no gravity term and the particles feel buoyancy), eta in Pa s. The seed writes P per unit
density; here P is in Pa. The pressure force acts as ``-eps grad P`` on the fluid and ``-V_p grad P``
on each particle (Anderson & Jackson's "model A"), the form in which the drag of DESIGN.md section 5
is the drag of the DNS of section 2. The viscous term is the Laplacian form ``div(eps eta grad U)``
(the transpose part, which vanishes for uniform eps, is dropped). Inertia (the convective term,
explicit, first-order upwind) and the Oldroyd-B polymer stress (:mod:`dpm.fluid_polymer`: bounded
MUSCL advection, explicit force stabilised by both-sides diffusion) are switches; the time derivative is always kept, so momentum is accounted for exactly.

Velocity and pressure are solved together (a saddle-point system, :class:`SaddlePointSystem`), to a
relative residual ``rtol``: ``direct`` is a sparse LU (SuperLU) with iterative refinement, for small
grids (its fill grows fast in 3D: 2.2k unknowns 0.09 s, 17k unknowns 14 s); ``fieldsplit`` is
PETSc's FGMRES preconditioned by a Schur-complement field split (velocity block by hypre BoomerAMG,
the Schur complement by its "selfp" approximation D diag(A)^-1 G, also BoomerAMG); ``lsc``
(:mod:`dpm.fluid_krylov`) is FGMRES with a block-triangular preconditioner of banded Cholesky
factors and a least-squares-commutator Schur complement, for long narrow grids such as the
channel's; ``auto`` picks by size and bandwidth. The report gives the method, the iterations
(refinement sweeps for LU) and the residual reached. A
box without a pressure outlet has its pressure pinned in one fluid cell, whose continuity equation
follows from the others; what that cell is left with is the volume imbalance of the step (zero
when eps and the boundary fluxes are consistent).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from dpm.fluid_krylov import BandOrders, LSCPreconditioner, band_order, fgmres
from dpm.fluid_lattice import Lattice, lattices
from dpm.fluid_polymer import advance_polymer_stress, polymer_force
from dpm.grid import Grid

FACES = ("x-", "x+", "y-", "y+", "z-", "z+")
BOUNDARY_KINDS = ("wall", "inflow", "outflow", "periodic")


class FluidInputError(ValueError):
    """A fluid problem that cannot be solved as specified (names the parameter and the valid range)."""


@dataclass(frozen=True)
class Boundary:
    """One face of the box.

    Parameters
    ----------
    kind : {"wall", "inflow", "outflow", "periodic"}
        ``wall``: no slip. ``inflow``: uniform normal velocity carrying ``flow_rate`` into the box,
        no slip tangentially. ``outflow``: open, pressure ``pressure`` and zero normal gradient of U.
    flow_rate : float, m^3/s
        Volumetric flow rate of the suspension through an inflow face.
    volume_fraction : float
        Particle volume fraction of the inflowing suspension: the fluid enters with porosity
        ``1 - volume_fraction`` (the particles are injected by :mod:`dpm.injection`).
    pressure : float, Pa
        Dynamic pressure at an outflow face.
    """

    kind: str = "wall"
    flow_rate: float = 0.0
    volume_fraction: float = 0.0
    pressure: float = 0.0

    def __post_init__(self):
        if self.kind not in BOUNDARY_KINDS:
            raise FluidInputError(f"boundary kind must be one of {BOUNDARY_KINDS}, got {self.kind!r}")
        if not 0.0 <= self.volume_fraction < 1.0:
            raise FluidInputError(f"inflow volume_fraction must be in [0, 1), got {self.volume_fraction}")


@dataclass(frozen=True)
class FluidProperties:
    """Carrier fluid.

    Parameters
    ----------
    density : float, kg/m^3
    solvent_viscosity : float, Pa s
        eta_s.
    polymer_viscosity : float, Pa s
        eta_p; eta_0 = eta_s + eta_p. Without the polymer switch the fluid is Newtonian with eta_0.
    relaxation_time : float, s
        lambda of the Oldroyd-B model (Eq. 3).
    inertia : bool
        Keep the convective term div(eps U U).
    polymer : bool
        Solve the Oldroyd-B polymer stress (else tau_p = 0 and eta_p joins the Newtonian viscosity).
    stabilisation : float
        K >= 1 of both-sides diffusion (:mod:`dpm.fluid_polymer`): eta_s + K eta_p implicit and
        -K eta_p lap u^n explicit. The steady state does not depend on it; a larger K holds the
        explicit polymer force at higher Wi and longer steps but slows the elastic transients (on the
        seed channel's cross-section at dt 0.05 s: K 1 holds its clear flow, wall Wi ~ 12, and
        diverges at 1.3 times it; K 3 holds 1.6 times).
    """

    density: float
    solvent_viscosity: float
    polymer_viscosity: float = 0.0
    relaxation_time: float = 0.0
    inertia: bool = False
    polymer: bool = False
    stabilisation: float = 1.0

    def __post_init__(self):
        for name in ("density", "solvent_viscosity"):
            if not getattr(self, name) > 0:
                raise FluidInputError(f"fluid.{name} must be > 0, got {getattr(self, name)}")
        for name in ("polymer_viscosity", "relaxation_time"):
            if getattr(self, name) < 0:
                raise FluidInputError(f"fluid.{name} must be >= 0, got {getattr(self, name)}")
        if self.polymer and not (self.relaxation_time > 0 and self.polymer_viscosity > 0):
            raise FluidInputError("fluid.polymer needs relaxation_time > 0 and polymer_viscosity > 0")
        if not self.stabilisation >= 1:
            raise FluidInputError(f"fluid.stabilisation must be >= 1 (both-sides diffusion), got {self.stabilisation}")

    @property
    def zero_shear_viscosity(self) -> float:
        """eta_0 = eta_s + eta_p (Pa s)."""
        return self.solvent_viscosity + self.polymer_viscosity

    @property
    def implicit_viscosity(self) -> float:
        """The viscosity treated implicitly (Pa s): eta_0 without the polymer switch; with it eta_s + K
        eta_p, and :mod:`dpm.fluid_polymer` adds the explicit correction of both-sides diffusion."""
        if self.polymer:
            return self.solvent_viscosity + self.stabilisation * self.polymer_viscosity
        return self.zero_shear_viscosity


@dataclass
class FluidProblem:
    """What is solved: the grid, the fluid, the boundaries, the driving and the solid regions.

    Parameters
    ----------
    grid : Grid
    fluid : FluidProperties
    boundaries : dict face -> Boundary
        Faces ``x-, x+, y-, y+, z-, z+``; missing faces are walls, faces of periodic axes periodic.
    mean_pressure_gradient : (3,) float, Pa/m
        grad P of a periodic box beyond its periodic part: the fluid feels ``-eps G``, each particle
        ``-V_p G``. A flow in +x needs G_x < 0.
    solid : callable or None
        ``solid(x, y, z) -> signed distance`` (m) to the solid walls (the annulus), negative inside.
        Cells whose centre is inside are solid: their faces and the velocity nodes inside are held
        at zero and their pressure at 0 (volume penalisation in the limit of vanishing permeability).
        The viscous flux from a fluid node to a held node inside the solid is taken over the distance
        to the wall along that link (from the signed distances of the two nodes), so that the wall
        sits where it is rather than on the staircase; the accuracy is measured in
        tests/test_dpm_fluid.py (annular Poiseuille flow).
    """

    grid: Grid
    fluid: FluidProperties
    boundaries: dict = field(default_factory=dict)
    mean_pressure_gradient: tuple = (0.0, 0.0, 0.0)
    solid: object = None

    def __post_init__(self):
        bcs = {}
        for name in self.boundaries:
            if name not in FACES:
                raise FluidInputError(f"boundary face must be one of {FACES}, got {name!r}")
        for axis in range(3):
            for side in range(2):
                name = FACES[2 * axis + side]
                bc = self.boundaries.get(name, Boundary("periodic" if self.grid.periodic[axis] else "wall"))
                if (bc.kind == "periodic") != self.grid.periodic[axis]:
                    raise FluidInputError(f"boundary {name}: kind 'periodic' must match grid.periodic[{axis}]"
                                          f" = {self.grid.periodic[axis]}, got {bc.kind!r}")
                bcs[name] = bc
        self.boundaries = bcs
        self.face_lattices, self.cell_lattice = lattices(self.grid)

    def boundary(self, axis: int, side: int) -> Boundary:
        return self.boundaries[FACES[2 * axis + side]]

    @property
    def has_pressure_outlet(self) -> bool:
        return any(bc.kind == "outflow" for bc in self.boundaries.values())

    def face_area(self, axis: int) -> float:
        """Area (m^2) of a cell face normal to ``axis``."""
        return self.grid.cell_volume / self.grid.spacing[axis]

    def inflow_velocity(self, axis: int, side: int) -> float:
        """Normal velocity (m/s, along +axis) of the suspension at an inflow face."""
        bc = self.boundary(axis, side)
        shape = list(self.grid.shape)
        shape[axis] = 1
        area = np.prod(shape) * self.face_area(axis)
        return (1.0 if side == 0 else -1.0) * bc.flow_rate / area

    def solid_distance(self, lattice: Lattice) -> np.ndarray:
        """Signed distance (m) of each node of ``lattice`` to the solid walls, negative inside
        (flattened; +inf without solids)."""
        if self.solid is None:
            return np.full(lattice.size, np.inf)
        x, y, z = np.meshgrid(*(lattice.coordinates(a) for a in range(3)), indexing="ij")
        return np.asarray(self.solid(x, y, z), float).reshape(-1)

    def solid_mask(self, lattice: Lattice) -> np.ndarray:
        """True at the nodes of ``lattice`` that lie inside a solid (flattened)."""
        return self.solid_distance(lattice) < 0


@dataclass
class FluidState:
    """Fields at one time level, each flattened on its lattice.

    Attributes
    ----------
    velocity : list of 3 ndarrays, m/s
        u, v, w on their face lattices.
    pressure : ndarray, Pa
        Dynamic pressure at the cell centres.
    porosity_faces : list of 3 ndarrays
        eps_f on the face lattices (weights the pressure gradient, the viscous flux and the mass flux).
    porosity : ndarray
        eps_f at the cell centres (the continuity equation).
    polymer_stress : ndarray (n_cells, 6) or None, Pa
        tau_p at the cell centres, components xx, yy, zz, xy, xz, yz.
    time : float, s
    predicted_porosity : ndarray or None
        eps at the cell centres that the particles' volume flux of the step just solved leads to
        (:class:`ParticleCoupling`, ``displacement``); the next step's continuity equation takes
        the difference from the eps the particles then have. None: no prediction (``porosity``).
    """

    velocity: list
    pressure: np.ndarray
    porosity_faces: list
    porosity: np.ndarray
    polymer_stress: np.ndarray | None = None
    time: float = 0.0
    predicted_porosity: np.ndarray | None = None

    @classmethod
    def at_rest(cls, problem: FluidProblem) -> "FluidState":
        """Quiescent clear fluid (eps = 1), inflow faces at their velocity."""
        faces = problem.face_lattices
        state = cls([np.zeros(l.size) for l in faces], np.zeros(problem.cell_lattice.size),
                    [np.ones(l.size) for l in faces], np.ones(problem.cell_lattice.size),
                    np.zeros((problem.cell_lattice.size, 6)) if problem.fluid.polymer else None)
        return state

    def momentum(self, problem: FluidProblem) -> np.ndarray:
        """Fluid momentum rho * sum(eps_f U V_node) per component (kg m/s)."""
        rho = problem.fluid.density
        return np.array([rho * np.sum(e * u * l.node_volume.reshape(-1))
                         for e, u, l in zip(self.porosity_faces, self.velocity, problem.face_lattices)])

    def velocity_on_grid(self, problem: FluidProblem):
        """u, v, w as the Grid's MAC arrays (see :mod:`dpm.grid`)."""
        return [l.to_grid_array(u) for l, u in zip(problem.face_lattices, self.velocity)]


@dataclass
class SolveReport:
    """How one fluid step went: the linear solve and the balance checks."""

    residual: float        # ||A x - b|| / ||b|| reached
    iterations: int        # FGMRES iterations, or refinement sweeps after the LU solve
    method: str            # "direct" or "fieldsplit"
    unknowns: int
    volume_imbalance: float  # m^3/s: net volume the box gains beyond eps's change (closed boxes)
    max_divergence: float  # 1/s: max |d(eps)/dt + div(eps U)| over the cells after the solve


@dataclass
class ParticleCoupling:
    """The particle terms of the fluid momentum equation, linear in the new velocity and pressure.

    On each face lattice c the fluid feels ``-(K_c U_c + C_c g_c) + b_c`` (N per node), with g_c the
    face pressure gradient (Pa/m, the mean gradient included): the drag impulse of
    :mod:`dpm.coupling`, exactly what the particles gain over the step divided by dt.

    The particles' volume flux over the step is ``(C_c U_c + q_c) / V_c`` (m/s, superficial, V_c
    the node volume; q_c = ``displacement``, m^4/s): the continuity equation is that of the
    mixture, ``div(eps U_f + that flux) = 0``, so the fluid makes room for the particles in the
    step they move, not one step later (Eq. 16 with d(eps)/dt implicit). With it lagged, a bed
    above eps ~ 0.5 swung from step to step (the fluid's displacement flow, phi / eps times the
    particles' own, carried the stiff particles back), and grew.
    """

    drag: list       # 3 sparse (n_c, n_c), N s/m
    pressure: list   # 3 sparse (n_c, n_c), m^3
    force: list      # 3 ndarrays (n_c,), N
    displacement: list = None   # 3 ndarrays (n_c,), m^4/s; None: d(eps)/dt from the last step


@dataclass
class SaddlePointSystem:
    """One step's linear system by blocks: the velocities u_c (c = 0, 1, 2), then the pressure p::

        [A_c  B_c] [u_c]   [f_c]       A_c = K_c (M_c + V_c + R_c) + I_fixed   (N s/m)
        [D_c  P  ] [p  ] = [g  ]       B_c = K_c W_c G_c,  D_c = K_p Div_c diag(eps_c)   (m^2)

    with M_c = rho eps_c V / dt (the mass), V_c the viscous operator, R_c the particles' drag, W_c =
    diag(eps_c V) + C_c the pressure weight (m^3), G_c the face gradient (1/m) and Div_c the
    face-to-cell flux balance (m^2). The rows of prescribed velocities and pinned cells are
    identities: K_c and K_p zero them in the blocks, I_fixed and P are the identities there.

    The parts are kept apart, so that a step costs only their values and the matrix-vector product
    applies them one by one; the blocks are assembled as matrices only for a factorisation.

    Attributes
    ----------
    viscous : list of 3 csr_matrix
        V_c, N s/m.
    mass : list of 3 ndarrays
        Diagonal of M_c, N s/m (0 for a steady solve).
    drag, particle_weight : list of 3 sparse or None
        R_c (N s/m) and C_c (m^3); None without particles.
    solid_flux : list of 3 sparse or None
        C_c again where the particles' volume flux is implicit in the continuity equation
        (D_c = K_p Div_c (diag(eps_c) + C_c / V_c), :class:`ParticleCoupling`); None otherwise.
    eps : list of 3 ndarrays
        eps_f on the face lattices.
    operators : _StaticOperators
        G_c, Div_c, the prescribed nodes and the pinned cells.
    rhs : ndarray
        [f_0, f_1, f_2, g]: N on free velocity rows, m/s on prescribed ones, m^3/s on the cells.
    """

    viscous: list
    mass: list
    drag: list
    particle_weight: list
    eps: list
    operators: object
    rhs: np.ndarray
    solid_flux: list = (None, None, None)

    @property
    def fixed(self) -> list:
        return self.operators.fixed

    @property
    def pinned(self) -> np.ndarray:
        return self.operators.pinned

    @property
    def size(self) -> int:
        return self.rhs.size

    def split(self, x: np.ndarray):
        """Three velocity parts and the pressure part of a vector of unknowns (views)."""
        ends = np.cumsum([0] + [m.size for m in self.mass])
        return [x[ends[c]:ends[c + 1]] for c in range(3)], x[ends[3]:]

    def momentum(self, c: int, u: np.ndarray) -> np.ndarray:
        """A_c u."""
        force = self.viscous[c] @ u + self.mass[c] * u
        if self.drag[c] is not None:
            force += self.drag[c] @ u
        return np.where(self.fixed[c], u, force)

    def pressure_force(self, c: int, p: np.ndarray) -> np.ndarray:
        """B_c p."""
        g = self.operators.gradient[c] @ p
        force = self._volume(c) * g
        if self.particle_weight[c] is not None:
            force += self.particle_weight[c] @ g
        return np.where(self.fixed[c], 0.0, force)

    def flux(self, c: int, u: np.ndarray) -> np.ndarray:
        """D_c u."""
        return np.where(self.pinned, 0.0, self.operators.divergence[c] @ self.face_flux(c, u))

    def lumped_flux_weight(self, c: int) -> np.ndarray:
        """eps_c plus the particles' flux weight C_c / V_c lumped by rows onto the diagonal (the
        preconditioner's D_c, :mod:`dpm.fluid_krylov`)."""
        if self.solid_flux[c] is None:
            return self.eps[c]
        lumped = np.asarray(self.solid_flux[c].sum(axis=1)).ravel() / self.operators.node_volume[c]
        return self.eps[c] + np.where(self.fixed[c], 0.0, lumped)

    def face_flux(self, c: int, u: np.ndarray) -> np.ndarray:
        """The mixture's superficial velocity on lattice c (m/s) for fluid velocity u: eps_c u, plus
        the particles' C_c u / V_c where their flux is implicit (:class:`ParticleCoupling`)."""
        flux = self.eps[c] * u
        if self.solid_flux[c] is not None:
            flux = flux + np.where(self.fixed[c], 0.0, self.solid_flux[c] @ u / self.operators.node_volume[c])
        return flux

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """The system matrix times ``x``, block by block."""
        u, p = self.split(x)
        rows = [self.momentum(c, u[c]) + self.pressure_force(c, p) for c in range(3)]
        rows.append(sum(self.flux(c, u[c]) for c in range(3)) + np.where(self.pinned, p, 0.0))
        return np.concatenate(rows)

    def row_scale(self) -> np.ndarray:
        """Per row, the factor that puts its residual in m/s: 1 / diag(A_c) on the free momentum rows
        (N -> m/s), 1 / (a cell's mean face area, V^(2/3)) on the continuity rows (m^3/s -> m/s), 1 on
        prescribed velocities (m/s) and pinned pressures. The solvers' tolerance applies to the scaled
        residual: unscaled, the inflow rows (m/s) dominate ||b|| so much that a solve could meet its
        rtol with the continuity rows (~1e-10 m^3/s) not converged at all (a divergence of 0.3-0.8 1/s
        on the channel, which then blew up)."""
        scale = []
        for c, fixed in enumerate(self.fixed):
            diagonal = self.viscous[c].diagonal() + self.mass[c]
            if self.drag[c] is not None:
                diagonal = diagonal + self.drag[c].diagonal()
            scale.append(np.where(fixed, 1.0, 1.0 / np.where(fixed, 1.0, diagonal)))
        area = self.operators.cell_volume ** (2.0 / 3.0)
        scale.append(np.where(self.pinned, 1.0, 1.0 / area))
        return np.concatenate(scale)

    def momentum_matrix(self, c: int) -> sp.csr_matrix:
        """A_c as a sparse matrix."""
        a = self.viscous[c] + sp.diags(self.mass[c])
        if self.drag[c] is not None:
            a = a + self.drag[c]
        return (_zero_rows(a, self.fixed[c]) + sp.diags(self.fixed[c].astype(float))).tocsr()

    def pressure_blocks(self):
        """B_c and D_c as sparse matrices."""
        B, D = [], []
        for c, (G, div) in enumerate(zip(self.operators.gradient, self.operators.divergence)):
            W = sp.diags(self._volume(c))
            if self.particle_weight[c] is not None:
                W = W + self.particle_weight[c]
            B.append(_zero_rows(W @ G, self.fixed[c]))
            E = sp.diags(self.eps[c])
            if self.solid_flux[c] is not None:
                E = E + _zero_rows(sp.diags(1.0 / self.operators.node_volume[c]) @ self.solid_flux[c], self.fixed[c])
            D.append(_zero_rows(div @ E, self.pinned))
        return B, D

    def matrix(self) -> sp.csc_matrix:
        """The whole system as one sparse matrix."""
        A = [self.momentum_matrix(c) for c in range(3)]
        B, D = self.pressure_blocks()
        rows = [[A[0], None, None, B[0]],
                [None, A[1], None, B[1]],
                [None, None, A[2], B[2]],
                [D[0], D[1], D[2], sp.diags(self.pinned.astype(float))]]
        return sp.bmat(rows, format="csc")

    def _volume(self, c: int) -> np.ndarray:
        """eps_c V on lattice c (m^3)."""
        return self.eps[c] * self.operators.node_volume[c]


def _predicted(state: FluidState) -> np.ndarray:
    """The cell porosity the last step's particle volume flux led to (its own porosity without one)."""
    return state.porosity if state.predicted_porosity is None else state.predicted_porosity


def _zero_rows(matrix, rows: np.ndarray) -> sp.csr_matrix:
    """``matrix`` (sparse) with the rows where ``rows`` is True set to zero."""
    m = sp.csr_matrix(matrix)
    out = sp.csr_matrix((m.data * np.repeat(~rows, np.diff(m.indptr)), m.indices, m.indptr), m.shape)
    out.eliminate_zeros()
    return out


class FluidSolver:
    """Advances a :class:`FluidProblem` by backward-Euler steps.

    Parameters
    ----------
    problem : FluidProblem
    method : {"auto", "direct", "fieldsplit", "lsc"}
        Linear solver (module docstring); ``auto``: direct up to ``direct_limit`` unknowns, then
        ``lsc`` if the grid is narrow enough (``band_limit``), else fieldsplit.
    rtol : float
        Relative residual ||S (A x - b)|| / ||S b|| the solve must reach, S the row scaling that puts
        every row in m/s (:meth:`SaddlePointSystem.row_scale`).
    max_iterations : int
        FGMRES iterations (or LU refinement sweeps) allowed before the solve is declared failed.
    direct_limit : int
        Largest system ``auto`` solves directly.
    band_limit : int
        Largest bandwidth (cells) of the grid's pressure Laplacian, in reverse Cuthill-McKee order,
        that ``auto`` solves with ``lsc``: its banded factors cost O(n kd^2) (the channel: kd = 40).
    preconditioner_reuse : int
        Steps a fieldsplit or lsc preconditioner serves before it is rebuilt from the current matrix
        (the matrix changes a little every step as the particles move); FGMRES starts from the last step.
    fallback_limit : int
        Largest system an lsc solve that does not converge is handed to the direct solver for that
        step (counted in ``fallbacks``); beyond it the step fails.
    rebuild_iterations : int
        FGMRES iterations a reused lsc preconditioner is given. A solve it has not finished by then
        goes on, from where it got, with a preconditioner built from the step's own system, and lsc
        then builds one every step until the next scheduled build. (On the channel the parcels move
        about a cell along x a step and the drag rows change by O(1): at t = 80 s a preconditioner one
        step old needed 280 iterations against 20 fresh.) The decision depends only on the history
        since the last scheduled build, so a resumed run still repeats the straight one.
    """

    METHODS = ("auto", "direct", "fieldsplit", "lsc")

    def __init__(self, problem: FluidProblem, method: str = "auto", rtol: float = 1e-10, max_iterations: int = 500,
                 direct_limit: int = 1500, band_limit: int = 200, preconditioner_reuse: int = 10,
                 rebuild_iterations: int = 10, fallback_limit: int = 1_000_000):
        if method not in self.METHODS:
            raise FluidInputError(f"solver.method must be one of {self.METHODS}, got {method!r}")
        if not 0 < rtol < 1:
            raise FluidInputError(f"solver.rtol must be in (0, 1), got {rtol}")
        self.problem = problem
        self.method = method
        self.rtol = rtol
        self.max_iterations = max_iterations
        self.direct_limit = direct_limit
        self.band_limit = band_limit
        if not preconditioner_reuse >= 1:
            raise FluidInputError(f"solver.preconditioner_reuse must be >= 1 step, got {preconditioner_reuse}")
        self.preconditioner_reuse = int(preconditioner_reuse)
        self.rebuild_iterations = rebuild_iterations
        self.fallback_limit = int(fallback_limit)
        #: steps whose lsc solve did not converge and were solved directly
        self.fallbacks = 0
        self._rebuild_every_step = False
        self._preconditioner = None          # a PETSc KSP (fieldsplit) or an LSCPreconditioner
        self._preconditioner_for = None      # (method, unknowns) it was built for
        self._band_orders = None             # the lsc factors' orderings, made at the first lsc build
        self._operators = _StaticOperators(problem)
        self._viscous = [ViscousOperator(problem, lat) for lat in problem.face_lattices]

    # ---- the step ------------------------------------------------------------------------------
    def step(self, state: FluidState, dt: float, porosity=None, porosity_faces=None,
             coupling: ParticleCoupling | None = None, forces=None):
        """One step of Eqs. 16-17 from ``state`` to a new state at ``state.time + dt``.

        Parameters
        ----------
        porosity, porosity_faces : ndarray, list of 3 ndarrays, optional
            eps at the new time level (cells, faces); default: unchanged.
        coupling : ParticleCoupling, optional
            Implicit particle terms.
        forces : list of 3 ndarrays, optional, N
            Explicit forces per face node (polymer stress divergence, inertia).

        Returns
        -------
        FluidState, SolveReport

        ``dt = np.inf`` drops the time derivatives: the steady (Stokes or Navier-Stokes) problem.
        """
        if not dt > 0:
            raise FluidInputError(f"time step dt must be > 0 (np.inf for a steady solve), got {dt}")
        p = self.problem
        eps_c = state.porosity if porosity is None else np.asarray(porosity, float)
        eps_f = state.porosity_faces if porosity_faces is None else [np.asarray(e, float) for e in porosity_faces]
        eps_f = self._inflow_porosity(eps_f)
        forces = list(forces) if forces is not None else [np.zeros(l.size) for l in p.face_lattices]
        if p.fluid.inertia:
            forces = [f + g for f, g in zip(forces, convective_force(p, state))]
        if p.fluid.polymer:
            if not np.isfinite(dt):
                raise FluidInputError("a steady solve (dt = inf) is not available with the polymer switch")
            elastic = polymer_force(p, state, lambda lat, eps, eta: self._viscous[lat.component](eps, eta))
            forces = [f + g for f, g in zip(forces, elastic)]
        system = self._assemble(state, dt, eps_c, eps_f, coupling, forces)
        method = self.resolved_method(system.size)
        if method == "direct":
            solution, residual, iterations = self._solve_scaled_direct(system)
        else:
            guess = np.concatenate(state.velocity + [state.pressure])   # warm start from the last step
            step_index = int(round((state.time + dt) / dt)) if np.isfinite(dt) else 1
            solve = self._solve_fieldsplit if method == "fieldsplit" else self._solve_lsc
            try:
                solution, residual, iterations = solve(system, guess, step_index)
            except FluidSolveError:
                if method != "lsc" or system.size > self.fallback_limit:
                    raise
                # a step whose lsc iteration stagnates is solved directly (channel bed at t = 90 s:
                # 500 FGMRES iterations to 7e-3, splu 17-60 s to 3e-11), and counted
                self.fallbacks += 1
                method, self._rebuild_every_step = "direct", True   # fresh factors until the next scheduled build
                solution, residual, iterations = self._solve_scaled_direct(system)
        sizes = np.cumsum([0] + [l.size for l in p.face_lattices])
        velocity = [solution[sizes[c]:sizes[c + 1]] for c in range(3)]
        pressure = solution[sizes[3]:sizes[3] + p.cell_lattice.size]
        tau = None
        if p.fluid.polymer:
            moved = FluidState(velocity, pressure, eps_f, eps_c, None, state.time + dt)
            tau = advance_polymer_stress(p, moved, state.polymer_stress, dt)
        new = FluidState(velocity, pressure, eps_f, eps_c, tau, state.time + dt)
        if any(flux is not None for flux in system.solid_flux):
            solid = sum(self._operators.divergence[c] @ (system.face_flux(c, velocity[c]) - eps_f[c] * velocity[c]
                                                         + self._solid_explicit(coupling, c)) for c in range(3))
            new.predicted_porosity = eps_c + dt * solid / p.grid.cell_volume   # d(eps)/dt = div(solid flux)
            div = self.divergence(new) + (eps_c - _predicted(state)) / dt + solid / p.grid.cell_volume
        else:
            div = self.divergence(new) + (eps_c - state.porosity) / dt
        # with the pressure pinned, that cell carries the volume imbalance of the whole box
        ops = self._operators
        imbalance = 0.0 if ops.reference_cell is None else float(div[ops.reference_cell] * p.grid.cell_volume)
        div[ops.pinned] = 0.0
        report = SolveReport(residual, iterations, method, system.size, imbalance, float(np.max(np.abs(div))))
        return new, report

    def stop_inflow(self) -> None:
        """Set every inflow face's flow rate to zero (a flow stop, :mod:`dpm.simulation`). The faces
        stay prescribed (no slip), so only the prescribed values change, not the matrix."""
        p, ops = self.problem, self._operators
        p.boundaries = {name: replace(bc, flow_rate=0.0) if bc.kind == "inflow" else bc
                        for name, bc in p.boundaries.items()}
        for c, lat in enumerate(p.face_lattices):
            ops.fixed_value[c] = np.where(ops.fixed[c], _prescribed_velocity(p, lat)[1], 0.0)

    @property
    def fixed_nodes(self):
        """Per face lattice, True where the velocity is prescribed (walls, inflow, solid)."""
        return self._operators.fixed

    def resolved_method(self, unknowns: int) -> str:
        """The solver ``method`` stands for on a system of ``unknowns``."""
        if self.method != "auto":
            return self.method
        if unknowns <= self.direct_limit:
            return "direct"
        return "lsc" if self._operators.pressure_banding()[1] <= self.band_limit else "fieldsplit"

    def divergence(self, state: FluidState) -> np.ndarray:
        """div(eps U) per cell (1/s)."""
        ops = self._operators
        flux = sum(ops.divergence[c] @ (state.porosity_faces[c] * state.velocity[c]) for c in range(3))
        return flux / self.problem.grid.cell_volume

    def pressure_gradient(self, state: FluidState, component: int) -> np.ndarray:
        """Face pressure gradient g_c (Pa/m) on lattice ``component``, the mean gradient included
        (zero on faces with a prescribed velocity)."""
        ops = self._operators
        return ops.gradient[component] @ state.pressure + ops.gradient_const[component]

    # ---- assembly ------------------------------------------------------------------------------
    def _inflow_porosity(self, eps_f):
        p = self.problem
        eps_f = [e.copy() for e in eps_f]
        for axis in range(3):
            for side in range(2):
                bc = p.boundary(axis, side)
                if bc.kind == "inflow":
                    lat = p.face_lattices[axis]
                    slab = lat.index()[lat.boundary_slab(axis, side)].reshape(-1)
                    eps_f[axis][slab] = 1.0 - bc.volume_fraction
        return eps_f

    def _assemble(self, state, dt, eps_c, eps_f, coupling, forces) -> "SaddlePointSystem":
        p, ops = self.problem, self._operators
        rho, eta = p.fluid.density, p.fluid.implicit_viscosity
        viscous, mass, rhs_u = [], [], []
        for c, lat in enumerate(p.face_lattices):
            volume = ops.node_volume[c]
            viscous.append(self._viscous[c](eps_f[c], eta))
            mass.append(rho * eps_f[c] * volume / dt)
            b = rho * state.porosity_faces[c] * state.velocity[c] * volume / dt + forces[c]
            b = b - eps_f[c] * volume * ops.gradient_const[c]
            if coupling is not None:
                b = b + coupling.force[c] - coupling.pressure[c] @ ops.gradient_const[c]
            rhs_u.append(np.where(ops.fixed[c], ops.fixed_value[c], b))
        implicit = coupling is not None and coupling.displacement is not None
        if implicit:   # d(eps)/dt by the particles' flux of this step, plus what the last prediction missed
            rhs_p = -(eps_c - _predicted(state)) * p.grid.cell_volume / dt - sum(
                ops.divergence[c] @ self._solid_explicit(coupling, c) for c in range(3))
        else:
            rhs_p = -(eps_c - state.porosity) * p.grid.cell_volume / dt
        # pinned cells (solid cells, and one reference cell of a box without a pressure outlet, whose
        # continuity equation follows from the others) get p = 0 instead of their continuity equation
        rhs_p[ops.pinned] = 0.0
        none = [None] * 3
        return SaddlePointSystem(viscous, mass, coupling.drag if coupling else none,
                                 coupling.pressure if coupling else none, eps_f, ops, np.concatenate(rhs_u + [rhs_p]),
                                 coupling.pressure if implicit else none)

    def _solid_explicit(self, coupling, c):
        """q_c / V_c, zero on prescribed nodes (no particle flux through a wall or an inflow face)."""
        ops = self._operators
        return np.where(ops.fixed[c], 0.0, coupling.displacement[c] / ops.node_volume[c])

    def _solve_scaled_direct(self, system):
        scale = system.row_scale()
        return self._solve_direct(sp.diags(scale) @ system.matrix(), scale * system.rhs)

    def _solve_direct(self, matrix, rhs):
        scale = np.linalg.norm(rhs) or 1.0
        lu = spla.splu(matrix, permc_spec="COLAMD")
        x = lu.solve(rhs)
        for sweep in range(self.max_iterations + 1):
            r = rhs - matrix @ x
            residual = float(np.linalg.norm(r) / scale)
            if residual <= self.rtol:
                return x, residual, sweep
            x = x + lu.solve(r)
        raise FluidSolveError(f"fluid solve (direct): residual {residual:.3e} above solver.rtol {self.rtol:.1e} "
                              f"after {self.max_iterations} refinements (ill-conditioned: check dt and the grid)")

    def _rebuild_due(self, method: str, unknowns: int, step_index: int) -> bool:
        """Whether the preconditioner is rebuilt on this step: on steps 1, 1 + k, 1 + 2k, ...
        (k = preconditioner_reuse), so that a run resumed from a checkpoint at a multiple of k
        repeats the straight run exactly, and whenever there is none for this method and size."""
        return self._preconditioner_for != (method, unknowns) or (step_index - 1) % self.preconditioner_reuse == 0

    def _solve_lsc(self, system, guess, step_index):
        scheduled = self._rebuild_due("lsc", system.size, step_index)
        if scheduled:
            self._rebuild_every_step = False
        fresh = scheduled or self._rebuild_every_step
        if fresh:
            self._build_lsc(system)
        scale = system.row_scale()
        limit = self.max_iterations if fresh else min(self.rebuild_iterations, self.max_iterations)
        solution, residual, iterations = self._lsc_fgmres(system, guess, scale, limit)
        if not fresh and residual > self.rtol:
            # old factors too far from this step's system: on from there with factors of its own
            self._rebuild_every_step = True
            self._build_lsc(system)
            solution, residual, more = self._lsc_fgmres(system, solution, scale, self.max_iterations)
            iterations += more
        if residual > self.rtol:
            raise FluidSolveError(f"fluid solve (lsc): residual {residual:.3e} after {iterations} iterations, "
                                  f"solver.rtol {self.rtol:.1e}")
        return solution, residual, iterations

    def _build_lsc(self, system):
        """A fresh LSCPreconditioner of ``system``; the old factors go before the new ones are made."""
        self._preconditioner = None
        if self._band_orders is None:
            self._band_orders = BandOrders(self.problem, self._operators, self._operators.pressure_banding()[0])
        self._preconditioner = LSCPreconditioner(system, self._band_orders)
        self._preconditioner_for = ("lsc", system.size)

    def _lsc_fgmres(self, system, guess, scale, max_iterations):
        preconditioner = self._preconditioner
        return fgmres(lambda x: scale * system.matvec(x), scale * system.rhs, guess,
                      lambda r: preconditioner(r / scale), self.rtol, max_iterations)

    def _solve_fieldsplit(self, system, guess, step_index):
        from petsc4py import PETSc

        scale = system.row_scale()
        matrix = (sp.diags(scale) @ system.matrix()).tocsr()
        rhs = scale * system.rhs
        comm = PETSc.COMM_SELF
        A = PETSc.Mat().createAIJ(size=matrix.shape, csr=(matrix.indptr.astype(PETSc.IntType),
                                                          matrix.indices.astype(PETSc.IntType), matrix.data), comm=comm)
        if self._rebuild_due("fieldsplit", system.size, step_index):
            if self._preconditioner is not None and self._preconditioner_for[0] == "fieldsplit":
                self._preconditioner.destroy()
            self._preconditioner = self._fieldsplit_ksp(A, matrix.shape[0])
            self._preconditioner_for = ("fieldsplit", system.size)
        else:
            self._preconditioner.setOperators(A)
            self._preconditioner.getPC().setReusePreconditioner(True)
        ksp = self._preconditioner
        b = PETSc.Vec().createWithArray(rhs.copy(), comm=comm)
        x = PETSc.Vec().createWithArray(guess.copy(), comm=comm)
        ksp.solve(b, x)
        solution = x.getArray().copy()
        residual = float(np.linalg.norm(rhs - matrix @ solution) / (np.linalg.norm(rhs) or 1.0))
        iterations = ksp.getIterationNumber()
        reason = ksp.getConvergedReason()
        for obj in (A, b, x):
            obj.destroy()
        if reason <= 0 or residual > 10 * self.rtol:
            raise FluidSolveError(f"fluid solve (fieldsplit): residual {residual:.3e} after {iterations} iterations, "
                                  f"solver.rtol {self.rtol:.1e} (reason {reason})")
        return solution, residual, iterations

    def _fieldsplit_ksp(self, A, size):
        from petsc4py import PETSc

        comm = PETSc.COMM_SELF
        n_u = sum(l.size for l in self.problem.face_lattices)
        ksp = PETSc.KSP().create(comm)
        ksp.setOperators(A)
        ksp.setType("fgmres")
        ksp.setGMRESRestart(100)
        ksp.setTolerances(rtol=self.rtol, atol=0.0, max_it=self.max_iterations)
        ksp.setInitialGuessNonzero(True)
        pc = ksp.getPC()
        pc.setType("fieldsplit")
        fields = [("u", PETSc.IS().createGeneral(np.arange(n_u, dtype=PETSc.IntType), comm=comm)),
                  ("p", PETSc.IS().createGeneral(np.arange(n_u, size, dtype=PETSc.IntType), comm=comm))]
        pc.setFieldSplitIS(*fields)
        pc.setFieldSplitType(PETSc.PC.CompositeType.SCHUR)
        pc.setFieldSplitSchurFactType(PETSc.PC.SchurFactType.FULL)
        pc.setFieldSplitSchurPreType(PETSc.PC.SchurPreType.SELFP)
        ksp.setUp()
        for sub in pc.getFieldSplitSubKSP():
            sub.setType("preonly")
            sub.getPC().setType("hypre")
        return ksp


class FluidSolveError(RuntimeError):
    """The linear solve did not reach its tolerance."""


class _StaticOperators:
    """Operators that depend only on the grid and the boundaries: gradient, divergence pattern,
    prescribed-velocity nodes."""

    def __init__(self, problem: FluidProblem):
        self.gradient, self.gradient_const, self.divergence = [], [], []
        self.fixed, self.fixed_value = [], []
        self.node_volume = [lat.node_volume.reshape(-1) for lat in problem.face_lattices]
        self.cell_volume = problem.grid.cell_volume
        G = np.asarray(problem.mean_pressure_gradient, float)
        solid_cells = problem.solid_mask(problem.cell_lattice)
        for c, lat in enumerate(problem.face_lattices):
            grad, const, div = _gradient_and_divergence(problem, lat)
            fixed, value = _prescribed_velocity(problem, lat)
            # a face of a solid cell is a wall (staircase volume penalisation): no flux into the solid
            fixed = fixed | (abs(div).T @ solid_cells.astype(float) > 0)
            grad = sp.diags((~fixed).astype(float)) @ grad
            self.gradient.append(grad)
            self.gradient_const.append(np.where(fixed, 0.0, const + G[c]))
            self.divergence.append(div)
            self.fixed.append(fixed)
            self.fixed_value.append(np.where(fixed, value, 0.0))
        self._pressure_banding = None
        self.pinned = solid_cells.copy()
        self.reference_cell = None
        if not problem.has_pressure_outlet:
            self.reference_cell = int(np.argmin(solid_cells))   # the first fluid cell
            self.pinned[self.reference_cell] = True

    def pressure_banding(self):
        """(reorder, bandwidth): whether the pressure Laplacian's pattern has the narrower band in
        reverse Cuthill-McKee order than in the lattice's (x slowest), and that band (cells). The
        lattice order wins on the channel (one cross-section per band), RCM on a grid periodic along
        its longest axis; the lsc factors follow the same choice."""
        if self._pressure_banding is None:
            laplacian = sum(abs(div) @ abs(div).T for div in self.divergence)
            widths = [band_order(laplacian, reorder)[1] for reorder in (False, True)]
            self._pressure_banding = (widths[1] < widths[0], min(widths))
        return self._pressure_banding


def _gradient_and_divergence(problem: FluidProblem, lat: Lattice):
    """Face pressure gradient (n_c x n_cells, Pa/m per Pa) with its boundary constant, and the
    face-to-cell flux balance (n_cells x n_c, m^2: outflow positive)."""
    c, grid = lat.component, problem.grid
    n, h, area = grid.shape[c], grid.spacing[c], problem.face_area(c)
    cells = problem.cell_lattice.index()
    faces = lat.index()
    rows, cols, vals, drows, dcols, dvals = [], [], [], [], [], []
    const = np.zeros(lat.size)
    for k in range(lat.shape[c]):
        f = np.take(faces, k, axis=c).reshape(-1)
        left = k - 1 if (k > 0 or grid.periodic[c]) else None  # cell on the - side
        right = k if k < n else None                              # cell on the + side
        if left is not None:
            cl = np.take(cells, left % n, axis=c).reshape(-1)
            drows.append(cl); dcols.append(f); dvals.append(np.full(f.size, area))
        if right is not None:
            cr = np.take(cells, right, axis=c).reshape(-1)
            drows.append(cr); dcols.append(f); dvals.append(np.full(f.size, -area))
        if left is not None and right is not None:
            rows += [f, f]; cols += [cr, cl]; vals += [np.full(f.size, 1 / h), np.full(f.size, -1 / h)]
        else:
            side = 0 if left is None else 1
            bc = problem.boundary(c, side)
            if bc.kind == "outflow":
                # half-cell control volume: gradient over h/2 to the outlet pressure
                cell = cr if left is None else cl
                sign = 1.0 if left is None else -1.0
                rows.append(f); cols.append(cell); vals.append(np.full(f.size, sign * 2 / h))
                const[f] = -sign * 2 / h * bc.pressure
    grad = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(lat.size, cells.size))
    div = sp.csr_matrix((np.concatenate(dvals), (np.concatenate(drows), np.concatenate(dcols))),
                        shape=(cells.size, lat.size))
    return grad, const, div


def _prescribed_velocity(problem: FluidProblem, lat: Lattice):
    """Nodes whose velocity is prescribed (walls, inflow faces, solid) and their values (m/s)."""
    c = lat.component
    fixed = np.zeros(lat.shape, bool)
    value = np.zeros(lat.shape)
    if not problem.grid.periodic[c]:
        for side in range(2):
            bc = problem.boundary(c, side)
            slab = lat.boundary_slab(c, side)
            if bc.kind in ("wall", "inflow"):
                fixed[slab] = True
                if bc.kind == "inflow":
                    value[slab] = problem.inflow_velocity(c, side)
    fixed = fixed.reshape(-1) | problem.solid_mask(lat)
    return fixed, np.where(fixed, value.reshape(-1), 0.0)


def _wall_fraction(da, db):
    """Fraction of a link from node a to node b lying on the fluid side of a wall between them
    (1 when both are in the fluid or both in the solid), at least 0.1 (a wall almost on a node)."""
    cut = (da >= 0) != (db >= 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        theta = np.where(da >= 0, da, db) / (np.abs(da) + np.abs(db))
    return np.where(cut, np.clip(theta, 0.1, 1.0), 1.0)


class ViscousOperator:
    """-div(eps eta grad u_c) integrated over each node's control volume (N per m/s) on one lattice.

    Fluxes between neighbouring nodes use the mean eps of the pair, so they cancel in pairs (the
    term conserves momentum). A tangential wall (or inflow face) half a cell away contributes
    ``2 eta eps A / h (u - 0)``; an outflow face contributes nothing (zero normal gradient).

    Every entry is ``eta sum_k w_k (eps_a + eps_b) / 2`` over the links k (node pairs a, b) it
    collects, linear in eps: the sparsity pattern and the link weights w_k (m) are assembled once,
    and each call computes only the values, as one sparse product with eps.

    Parameters
    ----------
    problem : FluidProblem
    lat : Lattice
        The face lattice of one velocity component.
    """

    def __init__(self, problem: FluidProblem, lat: Lattice):
        grid = problem.grid
        idx = lat.index()
        distance = None if problem.solid is None else problem.solid_distance(lat)
        rows, cols, a, b, w = [], [], [], [], []
        for d in range(3):
            h, area = grid.spacing[d], problem.face_area(d)
            lo, hi = neighbour_pairs(lat.shape, d, grid.periodic[d])
            if lo is not None:
                i, j = idx[lo].reshape(-1), idx[hi].reshape(-1)
                coef = np.full(i.size, area / h)
                if distance is not None:
                    coef = coef / _wall_fraction(distance[i], distance[j])
                rows += [i, j, i, j]; cols += [i, j, j, i]; a += [i] * 4; b += [j] * 4
                w += [coef, coef, -coef, -coef]
            if not grid.periodic[d] and d != lat.component:
                for side in range(2):
                    if problem.boundary(d, side).kind != "outflow":
                        slab = idx[lat.boundary_slab(d, side)].reshape(-1)
                        rows.append(slab); cols.append(slab); a.append(slab); b.append(slab)
                        w.append(np.full(slab.size, 2 * area / h))
        rows, cols, a, b, w = (np.concatenate(v) for v in (rows, cols, a, b, w))
        n = lat.size
        entries, slot = np.unique(rows * n + cols, return_inverse=True)   # row-major: CSR order
        self.shape = (n, n)
        self.indices = entries % n
        self.indptr = np.searchsorted(entries // n, np.arange(n + 1))
        self.weights = sp.csr_matrix((np.concatenate([0.5 * w, 0.5 * w]),
                                      (np.concatenate([slot, slot]), np.concatenate([a, b]))),
                                     shape=(entries.size, n))

    def __call__(self, eps: np.ndarray, eta: float) -> sp.csr_matrix:
        """The operator at face porosity ``eps`` (flattened on the lattice) and viscosity ``eta`` (Pa s)."""
        return sp.csr_matrix((eta * (self.weights @ eps), self.indices, self.indptr), shape=self.shape)


def convective_force(problem: FluidProblem, state: FluidState):
    """-rho div(eps U u_c) per face node (N), explicit, with first-order upwind fluxes.

    The carrying flux eps U through the side shared by two neighbouring c-nodes is interpolated
    from the d-faces around that side (the usual MAC averages); the transported u_c is the upwind
    node's. Each side's flux leaves one node and enters the other, so the term conserves momentum.
    Walls carry no convective flux; at an outlet the momentum flux out is neglected (Re << 1 scenes).
    """
    grid, rho = problem.grid, problem.fluid.density
    out = []
    for c, lat in enumerate(problem.face_lattices):
        uc = state.velocity[c].reshape(lat.shape)
        force = np.zeros(lat.shape)
        for d in range(3):
            lo, hi = neighbour_pairs(lat.shape, d, grid.periodic[d])
            if lo is None:
                continue
            carrier = _side_flux(problem, state, c, d)
            flux = rho * problem.face_area(d) * carrier * np.where(carrier > 0, uc[lo], uc[hi])
            np.subtract.at(force, lo, flux)
            np.add.at(force, hi, flux)
        out.append(force.reshape(-1))
    return out


def neighbour_pairs(shape, axis: int, periodic: bool):
    """Index tuples (lo, hi) of every pair of nodes adjacent along ``axis`` (wrapping if periodic);
    ``(None, None)`` when there is no pair (a single periodic layer)."""
    n = shape[axis]
    if periodic and n == 1 or not periodic and n < 2:
        return None, None
    grids = np.meshgrid(*(np.arange(s) for s in shape), indexing="ij")
    count = n if periodic else n - 1
    lo = [np.take(g, np.arange(count), axis=axis) for g in grids]
    hi = [l.copy() for l in lo]
    hi[axis] = (hi[axis] + 1) % n
    return tuple(lo), tuple(hi)


def _side_flux(problem, state, c, d):
    """eps u_d (m/s) on the side between c-nodes adjacent along d, shaped like the pairs of
    :func:`neighbour_pairs`."""
    grid = problem.grid
    lat_d = problem.face_lattices[d]
    q = (state.porosity_faces[d] * state.velocity[d]).reshape(lat_d.shape)
    n = q.shape[d]
    if c == d:  # the side is the cell between two d-faces: their mean
        count = n if grid.periodic[d] else n - 1
        return 0.5 * (np.take(q, np.arange(count), axis=d) + np.take(q, (np.arange(count) + 1) % n, axis=d))
    # the side between c-nodes j and j+1 along d lies on d-face j+1, half a cell along c from the
    # d-faces of the two cells next to it along c: average those
    on_side = np.roll(q, -1, axis=d) if grid.periodic[d] else np.take(q, np.arange(1, n), axis=d)
    m = on_side.shape[c]
    if grid.periodic[c]:
        return 0.5 * (on_side + np.roll(on_side, 1, axis=c))
    before = np.take(on_side, np.clip(np.arange(m + 1) - 1, 0, m - 1), axis=c)
    after = np.take(on_side, np.clip(np.arange(m + 1), 0, m - 1), axis=c)
    return 0.5 * (before + after)
