"""The ``lsc`` fluid solve: FGMRES with a block-triangular preconditioner built from banded Cholesky
factors, for grids that are long and narrow (the seed's channel: 2000 x 4 x 10 cells).

The step's system (:class:`dpm.fluid.SaddlePointSystem`) is::

    [A  B] [u]   [f]      A = blockdiag(A_u, A_v, A_w)   rho eps V / dt + viscous + drag (N s/m)
    [D  P] [p] = [g]      B = W G,  D = Div diag(eps)    pressure weight x gradient, volume flux

The right preconditioner is the block upper triangle with the Schur complement S = -D A^-1 B
replaced by the least-squares commutator of Elman et al. (SIAM J. Sci. Comput. 27, 2006)::

    S^-1 ~ L^-1 (-D Q^-1 A Q^-1 B) L^-1,   L = -D Q^-1 B,   Q = diag(A)

L is a variable-coefficient pressure Laplacian. The particles' pressure weight C (in W = eps V + C)
spreads it by one cell and makes it slightly unsymmetric; its symmetric part is factored. Measured on
the channel with a settled bed (300k parcels): 3-5 FGMRES iterations to 1e-8 from rest, against 9-16
with the "selfp" Schur approximation D Q^-1 B alone and 8-19 with C lumped onto the diagonal.

A_c (prescribed-velocity nodes removed) and L are symmetric positive definite, and after a reverse
Cuthill-McKee ordering banded: the bandwidth kd is about one cross-section (40-50 nodes for A_c, 91
cells for L on the channel), so LAPACK's banded Cholesky factors in O(n kd^2) and solves in O(n kd).
The factors serve several steps (``FluidSolver.preconditioner_reuse``); FGMRES keeps the
preconditioned directions, so a preconditioner from an earlier step (or any inexact one) still
converges to the true residual asked for.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.linalg import lapack
from scipy.sparse.csgraph import reverse_cuthill_mckee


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


class BandedCholesky:
    """Cholesky factor of a sparse symmetric positive definite matrix in LAPACK band storage.

    Parameters
    ----------
    matrix : sparse (n, n)
        Symmetric positive definite.
    reorder : bool
        Band it in reverse Cuthill-McKee order rather than as given (:func:`band_order`).

    Raises
    ------
    numpy.linalg.LinAlgError
        The matrix is not positive definite.
    """

    def __init__(self, matrix, reorder: bool = False):
        self.order, self.bandwidth = band_order(matrix, reorder)
        lower = sp.tril(matrix).tocoo()
        row, col = lower.row, lower.col
        if self.order is not None:
            at = np.argsort(self.order)
            row, col = at[row], at[col]
            upper = row < col      # an entry of the lower triangle that the ordering moved above the diagonal
            row[upper], col[upper] = col[upper], row[upper]
        band = np.zeros((self.bandwidth + 1, matrix.shape[0]))
        band[row - col, col] = lower.data
        self.factor, info = lapack.dpbtrf(band, lower=1, overwrite_ab=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"banded Cholesky: leading minor {info} is not positive definite")

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """x with matrix @ x = rhs."""
        if self.order is None:
            return lapack.dpbtrs(self.factor, rhs, lower=1)[0]
        x, _ = lapack.dpbtrs(self.factor, rhs[self.order], lower=1)
        out = np.empty_like(x)
        out[self.order] = x
        return out


class LSCPreconditioner:
    """The block-triangular preconditioner of the module docstring, built from one step's system.

    Prescribed velocities and pinned pressures are unknowns whose rows are identities: the
    preconditioner returns them unchanged and factors only the rest.

    Parameters
    ----------
    system : dpm.fluid.SaddlePointSystem
    reorder : bool
        Band the factors in reverse Cuthill-McKee order (:func:`band_order`).
    """

    def __init__(self, system, reorder: bool = False):
        self.system = system
        self.free, self.to_fixed, self.velocity, self.inverse_diagonal = [], [], [], []
        for c, fixed in enumerate(system.fixed):
            A = system.momentum_matrix(c)
            free = np.flatnonzero(~fixed)
            rows = A[free]
            self.free.append(free)
            self.to_fixed.append(rows[:, fixed])
            self.velocity.append(BandedCholesky(rows[:, free], reorder))
            self.inverse_diagonal.append(1.0 / A.diagonal())
        self.free_cells = np.flatnonzero(~system.pinned)
        B, D = system.pressure_blocks()
        L = -sum(d @ sp.diags(q) @ b for d, q, b in zip(D, self.inverse_diagonal, B))
        L = L.tocsr()[self.free_cells][:, self.free_cells]
        self.laplacian = BandedCholesky(0.5 * (L + L.T), reorder)

    def velocity_solve(self, c: int, r: np.ndarray) -> np.ndarray:
        """A_c^-1 r: prescribed values as they are, the free nodes from the Cholesky factor."""
        x = r.copy()
        fixed = self.system.fixed[c]
        free = self.free[c]
        x[free] = self.velocity[c].solve(r[free] - self.to_fixed[c] @ r[fixed])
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
