"""The ``lsc`` fluid solve: FGMRES with a block-triangular preconditioner built from banded Cholesky
factors, for grids that are long and narrow (the seed's channel: 2000 x 4 x 10 cells).

The step's system (:class:`dpm.fluid.SaddlePointSystem`) is::

    [A  B] [u]   [f]      A = blockdiag(A_u, A_v, A_w)   rho eps V / dt + viscous + drag (N s/m)
    [D  P] [p] = [g]      B = W G,  D = Div diag(eps)    pressure weight x gradient, volume flux

The right preconditioner is the block upper triangle with the Schur complement S = -D A^-1 B
replaced by the least-squares commutator of Elman et al. (SIAM J. Sci. Comput. 27, 2006)::

    S^-1 ~ L^-1 (-D Q^-1 A Q^-1 B) L^-1,   L = -D Q^-1 B,   Q = diag(A)

L is a variable-coefficient pressure Laplacian. The particles' pressure weight C (in W = eps V + C)
spreads it by one cell and makes it slightly unsymmetric; its symmetric part is factored. Where the
particles' volume flux is implicit (D = Div (eps + C / V)), C / V is lumped by rows onto eps in D
(in full it would spread L by another cell). Measured on
the channel with a settled bed (300k parcels): 3-5 FGMRES iterations to 1e-8 from rest, against 9-16
with the "selfp" Schur approximation D Q^-1 B alone and 8-19 with C lumped onto the diagonal.

A_c (prescribed-velocity nodes removed) and L are symmetric positive definite, and after a reverse
Cuthill-McKee ordering banded: the bandwidth kd is about one cross-section (40-50 nodes for A_c, 91
cells for L on the channel), so LAPACK's banded Cholesky factors in O(n kd^2) and solves in O(n kd).
The factors are single precision: a solve reads the whole factor twice and is bound by memory, and
FGMRES corrects what float32 loses.
The factors serve several steps (``FluidSolver.preconditioner_reuse``); FGMRES keeps the
preconditioned directions, so a preconditioner from an earlier step (or any inexact one) still
converges to the true residual asked for.
"""
from __future__ import annotations

import numba
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee


_JIT = dict(cache=True, error_model="numpy")


def band_order(matrix, reorder: bool):
    """An ordering of a structurally symmetric sparse matrix and its bandwidth: as given, or reverse
    Cuthill-McKee with ``reorder``.

    Returns
    -------
    order : ndarray or None
        order[i] is the unknown placed i-th (None: as given).
    bandwidth : int
        max |i - j| over the nonzeros in that order.
    """
    pattern = sp.coo_matrix(matrix)
    if not reorder:
        return None, int(np.abs(pattern.row - pattern.col).max(initial=0))
    order = reverse_cuthill_mckee(sp.csr_matrix(matrix), symmetric_mode=True)
    at = np.argsort(order)   # the new position of each unknown
    return order, int(np.abs(at[pattern.row] - at[pattern.col]).max(initial=0))


def band_positions(keep: np.ndarray, order) -> np.ndarray:
    """Row of every unknown in the banded factor: -1 where ``keep`` is False, else its place among
    the kept unknowns, in ``order`` (a permutation of the kept ones, None: as given)."""
    position = np.full(keep.size, -1, np.int64)
    kept = np.flatnonzero(keep)
    position[kept if order is None else kept[order]] = np.arange(kept.size)
    return position


@numba.njit(**_JIT)
def _add_csr_to_band(indptr, indices, data, position, band):
    """band += the lower triangle of a symmetric CSR matrix, on the kept unknowns (LAPACK lower band
    storage: entry (i, j), i >= j, at band[i - j, j])."""
    for r in range(indptr.size - 1):
        pr = position[r]
        if pr < 0:
            continue
        for k in range(indptr[r], indptr[r + 1]):
            pc = position[indices[k]]
            if 0 <= pc <= pr:
                band[pr - pc, pc] += data[k]


@numba.njit(**_JIT)
def _add_commutator_laplacian(dt_ptr, dt_idx, dt_val, s, g_ptr, g_idx, g_val, diag, w_ptr, w_idx, w_val, position,
                              band):
    """band += the symmetric part of -Div diag(s) (diag(``diag``) + C) G of one face lattice, in lower
    band storage over the kept cells. Div^T and G (faces x cells) and C (faces x faces, or no rows)
    are given as CSR arrays."""
    for f in range(dt_ptr.size - 1):
        if s[f] == 0.0:
            continue
        weights = w_ptr[f + 1] - w_ptr[f] if w_ptr.size > 1 else 0
        for k in range(dt_ptr[f], dt_ptr[f + 1]):
            pa = position[dt_idx[k]]
            if pa < 0:
                continue
            left = -dt_val[k] * s[f]
            for m in range(-1, weights):     # W[f, g] over g: the diagonal (m = -1), then C's row f
                if m < 0:
                    g, w = f, diag[f]
                else:
                    g, w = w_idx[w_ptr[f] + m], w_val[w_ptr[f] + m]
                for j in range(g_ptr[g], g_ptr[g + 1]):
                    pb = position[g_idx[j]]
                    if pb >= 0:
                        band[abs(pa - pb), min(pa, pb)] += left * w * g_val[j] * (1.0 if pa == pb else 0.5)


def neighbour_graph(shape, periodic) -> sp.csr_matrix:
    """Nodes of a lattice within one node of each other along every axis (the 27-point
    neighbourhood, wrapping along periodic axes), as a sparse pattern."""
    n = int(np.prod(shape))
    index = np.arange(n).reshape(shape)
    graph = sp.identity(n, format="csr")
    for d in range(3):
        if shape[d] < 2:
            continue
        lo, hi = index, np.roll(index, -1, axis=d)
        if not periodic[d]:
            lo, hi = (np.take(a, np.arange(shape[d] - 1), axis=d) for a in (lo, hi))
        step = sp.csr_matrix((np.ones(lo.size), (lo.ravel(), hi.ravel())), shape=(n, n))
        graph = graph @ (sp.identity(n) + step + step.T)
    return graph.tocsr()


class BandedCholesky:
    """Cholesky factor of a symmetric positive definite matrix in LAPACK lower band storage.

    Parameters
    ----------
    band : (kd + 1, n)
        The matrix's lower band (entry (i, j), i >= j, at band[i - j, j]); overwritten.
    order : ndarray or None
        order[i] is the unknown placed i-th in ``band`` (None: as given).
    single : bool
        Factor and solve in float32 (LAPACK spbtrf/spbtrs), with right-hand sides and solutions
        in float64. Half the memory traffic of a solve, which is bound by reading the factor; an
        inexact factor costs FGMRES nothing (it converges to the true residual). A band whose
        float32 factorisation breaks down is factored in float64 instead (``single`` then False).

    Raises
    ------
    numpy.linalg.LinAlgError
        The matrix is not positive definite.
    """

    def __init__(self, band: np.ndarray, order=None, single: bool = False):
        self.order, self.bandwidth, self.single = order, band.shape[0] - 1, single
        info = 1
        if single:
            self.factor, info = lapack.spbtrf(band.astype(np.float32), lower=1, overwrite_ab=1)
            self.single = info == 0
        if info != 0:
            self.factor, info = lapack.dpbtrf(band, lower=1, overwrite_ab=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"banded Cholesky: leading minor {info} is not positive definite")

    @classmethod
    def of_matrix(cls, matrix, reorder: bool = False, single: bool = False) -> "BandedCholesky":
        """The factor of a sparse symmetric positive definite matrix, banded as given or in reverse
        Cuthill-McKee order (:func:`band_order`)."""
        order, bandwidth = band_order(matrix, reorder)
        m = sp.csr_matrix(matrix)
        band = np.zeros((bandwidth + 1, m.shape[0]))
        _add_csr_to_band(m.indptr, m.indices, m.data, band_positions(np.ones(m.shape[0], bool), order), band)
        return cls(band, order, single)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """x with matrix @ x = rhs (float64)."""
        b = rhs if self.order is None else rhs[self.order]
        if self.single:
            x = lapack.spbtrs(self.factor, b.astype(np.float32), lower=1)[0].astype(np.float64)
        else:
            x = lapack.dpbtrs(self.factor, b, lower=1)[0]
        if self.order is None:
            return x
        out = np.empty_like(x)
        out[self.order] = x
        return out


def _csr(matrix):
    """(indptr, indices, data) of a sparse matrix in canonical CSR form (sorted, no duplicates), as
    the kernels take them. Canonical first: scipy sorts a matrix's arrays in place on first use (in
    abs() or a product, say), which would leave copied int64 indices out of step with shared data."""
    m = sp.csr_matrix(matrix)
    m.sum_duplicates()
    return m.indptr.astype(np.int64), m.indices.astype(np.int64), m.data


_NO_WEIGHT = (np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0))


class BandOrders:
    """Where each unknown sits in the lsc factors of one fluid problem, and the factors' bandwidths,
    fixed for the run so that a build depends only on the step's system. The order is the lattice's,
    or reverse Cuthill-McKee of each lattice's 27-point neighbour graph; the bandwidths are those of
    the widest couplings the terms can make: 27 points for the viscous and drag terms, Div N G for the
    commutator Laplacian (N the face lattices' 27-point graphs, through the pressure weight C).

    Parameters
    ----------
    problem : dpm.fluid.FluidProblem
    operators : dpm.fluid._StaticOperators
    reorder : bool
    """

    def __init__(self, problem, operators, reorder: bool):
        self.divergence_t = [_csr(div.T) for div in operators.divergence]
        self.gradient = [_csr(g) for g in operators.gradient]
        self.positions, self.bandwidths = [], []
        graphs = [neighbour_graph(lat.shape, problem.grid.periodic) for lat in problem.face_lattices]
        graphs.append(sum(abs(div) @ g @ abs(grad) for div, g, grad in
                          zip(operators.divergence, graphs, operators.gradient)).tocsr())
        for graph, keep in zip(graphs, [~f for f in operators.fixed] + [~operators.pinned]):
            order = None
            if reorder:
                kept = np.flatnonzero(keep)
                order = reverse_cuthill_mckee(graph[kept][:, kept], symmetric_mode=True)
            position = band_positions(keep, order)
            self.positions.append((position, order))
            rows, cols = position[np.repeat(np.arange(graph.shape[0]), np.diff(graph.indptr))], position[graph.indices]
            kept = (rows >= 0) & (cols >= 0)
            self.bandwidths.append(int(np.abs(rows[kept] - cols[kept]).max(initial=0)))


class LSCPreconditioner:
    """The block-triangular preconditioner of the module docstring, built from one step's system.

    Prescribed velocities and pinned pressures are unknowns whose rows are identities: the
    preconditioner returns them unchanged and factors only the rest. The banded factors are filled
    straight from the system's parts (viscous, mass, drag, pressure weight), without forming A_c or L.

    Parameters
    ----------
    system : dpm.fluid.SaddlePointSystem
    orders : BandOrders
    single : bool
        Factors in float32 (:class:`BandedCholesky`).
    """

    def __init__(self, system, orders: BandOrders, single: bool = True):
        self.system = system
        self.free, self.velocity, self.inverse_diagonal = [], [], []
        for c, fixed in enumerate(system.fixed):
            position, order = orders.positions[c]
            band = np.zeros((orders.bandwidths[c] + 1, fixed.size - fixed.sum()))
            for part in [system.viscous[c]] + ([] if system.drag[c] is None else [system.drag[c]]):
                _add_csr_to_band(*_csr(part), position, band)
            free = np.flatnonzero(~fixed)
            band[0, position[free]] += system.mass[c][free]
            diagonal = np.ones(fixed.size)
            diagonal[free] = band[0, position[free]]
            self.free.append(free)
            self.inverse_diagonal.append(1.0 / diagonal)
            self.velocity.append(BandedCholesky(band, order, single))
        position, order = orders.positions[3]
        band = np.zeros((orders.bandwidths[3] + 1, int(np.count_nonzero(position >= 0))))
        for c, fixed in enumerate(system.fixed):
            eps = system.eps[c]
            s = np.where(fixed, 0.0, system.lumped_flux_weight(c) * self.inverse_diagonal[c])
            weight = _NO_WEIGHT if system.particle_weight[c] is None else _csr(system.particle_weight[c])
            _add_commutator_laplacian(*orders.divergence_t[c], s, *orders.gradient[c],
                                      eps * system.operators.node_volume[c], *weight, position, band)
        self.free_cells = np.flatnonzero(~system.pinned)
        self.laplacian = BandedCholesky(band, order, single)

    def velocity_solve(self, c: int, r: np.ndarray) -> np.ndarray:
        """A_c^-1 r: prescribed values as they are, the free nodes from the Cholesky factor."""
        fixed, free = self.system.fixed[c], self.free[c]
        x = np.where(fixed, r, 0.0)
        rhs = r[free]
        if np.any(x):       # A_c x: the prescribed values' pull on the free rows (a whole matvec: skip it at 0)
            rhs = rhs - self.system.momentum(c, x)[free]
        x[free] = self.velocity[c].solve(rhs)
        return x

    def schur_solve(self, r: np.ndarray) -> np.ndarray:
        """The least-squares commutator S^-1 r on the free cells; pinned cells keep r."""
        s, free = self.system, self.free_cells
        y = np.zeros_like(r)
        y[free] = self.laplacian.solve(r[free])
        z = -sum(s.flux(c, q * s.momentum(c, q * s.pressure_force(c, y)))
                 for c, q in enumerate(self.inverse_diagonal))
        x = r.copy()
        x[free] = self.laplacian.solve(z[free])
        return x

    def __call__(self, r: np.ndarray) -> np.ndarray:
        s = self.system
        ru, rp = s.split(r)
        p = self.schur_solve(rp)
        u = [self.velocity_solve(c, ru[c] - s.pressure_force(c, p)) for c in range(3)]
        return np.concatenate(u + [p])


def fgmres(matvec, rhs: np.ndarray, guess: np.ndarray, preconditioner, rtol: float, max_iterations: int,
           restart: int = 40):
    """Flexible GMRES with right preconditioning (modified Gram-Schmidt, Givens rotations).

    Stops when the true relative residual ||rhs - matvec(x)|| / ||rhs|| is at most ``rtol`` (it is
    recomputed from x at every restart and at the end, not taken from the Krylov estimate).

    Returns
    -------
    x : ndarray
    residual : float
        ||rhs - matvec(x)|| / ||rhs||.
    iterations : int
        Preconditioned matrix-vector products.
    """
    scale = np.linalg.norm(rhs) or 1.0
    x = guess.copy()
    iterations = 0
    while True:
        r = rhs - matvec(x)
        beta = np.linalg.norm(r)
        if beta <= rtol * scale or iterations >= max_iterations:
            return x, float(beta / scale), iterations
        basis, directions = [r / beta], []
        hessenberg = np.zeros((restart + 1, restart))
        g = np.zeros(restart + 1)
        g[0] = beta
        cos, sin = np.zeros(restart), np.zeros(restart)
        for j in range(restart):
            z = preconditioner(basis[j])
            w = matvec(z)
            directions.append(z)
            for i, v in enumerate(basis):
                hessenberg[i, j] = np.dot(w, v)
                w -= hessenberg[i, j] * v
            hessenberg[j + 1, j] = np.linalg.norm(w)
            basis.append(w / hessenberg[j + 1, j] if hessenberg[j + 1, j] > 0 else w)   # 0: x is exact
            for i in range(j):
                a, b = hessenberg[i, j], hessenberg[i + 1, j]
                hessenberg[i, j], hessenberg[i + 1, j] = cos[i] * a + sin[i] * b, -sin[i] * a + cos[i] * b
            norm = np.hypot(hessenberg[j, j], hessenberg[j + 1, j])
            cos[j], sin[j] = hessenberg[j, j] / norm, hessenberg[j + 1, j] / norm
            hessenberg[j, j], hessenberg[j + 1, j] = norm, 0.0
            g[j + 1], g[j] = -sin[j] * g[j], cos[j] * g[j]
            iterations += 1
            # the estimate |g| tracks the true residual until round-off; stop a little below rtol
            if abs(g[j + 1]) <= 0.5 * rtol * scale or iterations >= max_iterations:
                break
        k = len(directions)
        y = sla.solve_triangular(hessenberg[:k, :k], g[:k])
        x = x + np.column_stack(directions) @ y
