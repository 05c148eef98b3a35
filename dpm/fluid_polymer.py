"""Oldroyd-B polymer stress on the grid (seed Eq. 3 in dimensional form) and what the fluid feels of it.

The upper-convected Maxwell part of the Oldroyd-B model, tau_p at the cell centres::

    d tau/dt + u . grad tau = L tau + tau L^T + (eta_p (L + L^T) - tau) / lambda,   L_ij = du_i/dx_j

Advection is explicit, in flux form ``div(u tau) - tau div(u)`` with MUSCL face values limited by
minmod (a bounded, TVD high-resolution scheme: no new extrema in tau); stretching explicit;
relaxation implicit. The step is sub-cycled so that the advective Courant number and dt |L| stay
below 0.4. Inflow faces bring tau = 0 (DESIGN.md section 3), walls carry no flux, outflow faces
take the upwind value.

The momentum equation gets ``div(eps tau_p)`` explicitly, stabilised by both-sides diffusion: the
solver treats eta_s + K eta_p implicitly and this module adds ``-div(eps K eta_p grad u^n)``
explicitly, which cancels at steady state (so steady flows are exactly Oldroyd-B).
``FluidProperties.stabilisation`` is K (1: the standard form). The explicit force still has a step
limit that falls with Wi: on the seed channel's cross-section (4 x 10 cells) at its flow, wall Wi ~
12, K 1 diverges at dt 0.07 s and holds at 0.05; at 1.3 times the flow K 1 diverges at 0.05 and K 2
holds; at 1.6 times K 3 holds (tests/test_dpm_fluid_polymer.py; NOTES.md, session 15). Stresses in Pa, velocities m/s, times s.

Components are stored as (xx, yy, zz, xy, xz, yz).

The stress update runs as one Numba kernel (:func:`_advance_cells`) over the cells and sub-steps: the
numpy form of the same scheme took 0.5 s of the channel's 1.3 s step (benchmarks/scenes_speed.md).
"""
from __future__ import annotations

import numba
import numpy as np

PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))
_ROWS, _COLS = (np.array(c) for c in zip(*PAIRS))   # (i, j) of each packed component


def _ghosted(field, axis, grid, kinds, low_value, high_value):
    """``field`` (cell-shaped, any trailing dims) with one ghost layer on each side of ``axis``.

    ``kinds`` (low, high) are boundary kinds; ``low_value/high_value``(first, second) give the ghost
    from the first and second interior layers for a bounded side."""
    if grid.periodic[axis]:
        return np.concatenate([np.take(field, [-1], axis=axis), field, np.take(field, [0], axis=axis)], axis=axis)
    first, second = np.take(field, [0], axis=axis), np.take(field, [min(1, field.shape[axis] - 1)], axis=axis)
    last, before = np.take(field, [-1], axis=axis), np.take(field, [max(-2, -field.shape[axis])], axis=axis)
    return np.concatenate([low_value(kinds[0], first, second), field, high_value(kinds[1], last, before)], axis=axis)


def _velocity_ghost(kind, edge, inner):
    # no slip half a cell away (walls, inflow tangential) is an odd reflection; an outlet is zero-gradient
    return edge if kind == "outflow" else -edge


def cell_velocity_gradient(problem, state) -> np.ndarray:
    """L_ij = du_i/dx_j at the cell centres (1/s), shape (n_cells, 3, 3)."""
    grid = problem.grid
    shape = grid.shape
    L = np.empty(shape + (3, 3))
    centre = []
    for i, lat in enumerate(problem.face_lattices):
        u = state.velocity[i].reshape(lat.shape)
        n = shape[i]
        nxt = np.roll(u, -1, axis=i) if grid.periodic[i] else np.take(u, np.arange(1, n + 1), axis=i)
        cur = u if grid.periodic[i] else np.take(u, np.arange(n), axis=i)
        L[..., i, i] = (nxt - cur) / grid.spacing[i]
        centre.append(0.5 * (nxt + cur))
    for i in range(3):
        for j in range(3):
            if i == j:
                continue
            kinds = (problem.boundary(j, 0).kind, problem.boundary(j, 1).kind)
            g = _ghosted(centre[i], j, grid, kinds, _velocity_ghost, _velocity_ghost)
            n = shape[j]
            L[..., i, j] = (np.take(g, np.arange(2, n + 2), axis=j) - np.take(g, np.arange(n), axis=j)) / (
                2 * grid.spacing[j])
    return L.reshape(-1, 3, 3)


def shear_rate(problem, state) -> np.ndarray:
    """gamma_dot = sqrt(2 D:D) at the cell centres (1/s), D = (L + L^T) / 2."""
    L = cell_velocity_gradient(problem, state)
    D = 0.5 * (L + np.swapaxes(L, 1, 2))
    return np.sqrt(2.0 * np.einsum("nij,nij->n", D, D))


_FULL = np.array([[0, 3, 4], [3, 1, 5], [4, 5, 2]])   # the packed component of each (i, j)


def _full(tau):
    return tau[..., _FULL]


@numba.njit(cache=True, error_model="numpy", inline="always")
def _minmod(a, b):
    """The argument nearer zero if both have one sign, else 0."""
    return max(min(a, b), 0.0) + min(max(a, b), 0.0)


@numba.njit(cache=True, error_model="numpy")
def _neighbour(i, offset, n, periodic, inflow_low, inflow_high):
    """Index of the cell ``offset`` from cell i along an axis of n cells, and whether it holds the
    stress (False: a ghost beyond an inflow face, which brings tau = 0). Beyond other bounded faces
    the ghosts repeat the edge cell (the flux there is zero or upwind)."""
    j = i + offset
    if periodic:
        return j % n, True
    if j < 0:
        return 0, not inflow_low
    if j >= n:
        return n - 1, not inflow_high
    return j, True


@numba.njit(cache=True, error_model="numpy")
def _upwind_cells(base, stride, n, periodic, inflow_low, inflow_high, face, upwind_low):
    """The cells of a face's limited MUSCL value, far, near (the upwind cell) and other (across the
    face), for the face between cells face - 1 and face along an axis of n cells (the row starts at
    cell ``base``, cells ``stride`` apart); -1 for a ghost beyond an inflow face (tau = 0 there)."""
    sign = 1 if upwind_low else -1
    first = face - 2 if upwind_low else face + 1
    j0, h0 = _neighbour(first, 0, n, periodic, inflow_low, inflow_high)
    j1, h1 = _neighbour(first, sign, n, periodic, inflow_low, inflow_high)
    j2, h2 = _neighbour(first, 2 * sign, n, periodic, inflow_low, inflow_high)
    return (base + j0 * stride if h0 else -1, base + j1 * stride if h1 else -1, base + j2 * stride if h2 else -1)


@numba.njit(cache=True, error_model="numpy")
def _advance_cells(tau, u0, u1, u2, grad, shape, spacing, periodic, inflow, lam, eta_p, h, n_sub):
    """``n_sub`` sub-steps of ``h`` (s) of the module docstring's update, in place on tau
    (n_cells, 6) Pa, cells x-major (the grid's order); u_d the face velocities (their lattices,
    flattened), grad L (n_cells, 3, 3) 1/s; inflow (3, 2) flags of the faces that bring tau = 0.
    Each face's upwind flux is computed once and given to the cells on both sides."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    strides = np.array([ny * nz, nz, 1])
    rows, cols = _ROWS, _COLS
    n_cells = tau.shape[0]
    rate = np.empty((n_cells, 6))      # d tau / dt from advection, Pa/s
    div_u = np.empty(n_cells)
    full = np.empty((3, 3))
    fshape = np.empty(3, np.int64)
    for _ in range(n_sub):
        rate[:] = 0.0
        div_u[:] = 0.0
        for d in range(3):
            u = u0 if d == 0 else (u1 if d == 1 else u2)
            n, stride, inv_h = shape[d], strides[d], 1.0 / spacing[d]
            fshape[0], fshape[1], fshape[2] = nx, ny, nz
            if not periodic[d]:
                fshape[d] += 1
            for face_index in range(u.shape[0]):
                fx = face_index // (fshape[1] * fshape[2])
                fy = face_index // fshape[2] % fshape[1]
                fz = face_index % fshape[2]
                f = fx if d == 0 else (fy if d == 1 else fz)
                base = (fx * ny + fy) * nz + fz - f * stride     # the row's cell 0 (the face's cell index minus f)
                un = u[face_index]
                # the cells below (f - 1) and above (f) the face; a periodic face 0 also bounds cell n - 1
                low = base + (f - 1) * stride if f > 0 else (base + (n - 1) * stride if periodic[d] else -1)
                high = base + f * stride if f < n else -1
                far, near, other = _upwind_cells(base, stride, n, periodic[d], inflow[d, 0], inflow[d, 1], f, un > 0)
                for q in range(6):
                    t_far = tau[far, q] if far >= 0 else 0.0
                    t_near = tau[near, q] if near >= 0 else 0.0
                    t_other = tau[other, q] if other >= 0 else 0.0
                    flux = un * inv_h * (t_near + 0.5 * _minmod(t_near - t_far, t_other - t_near))
                    if low >= 0:
                        rate[low, q] += flux
                    if high >= 0:
                        rate[high, q] -= flux
                if low >= 0:
                    div_u[low] += un * inv_h
                if high >= 0:
                    div_u[high] -= un * inv_h
        for cell in range(n_cells):
            for q in range(6):
                full[rows[q], cols[q]] = tau[cell, q]
                full[cols[q], rows[q]] = tau[cell, q]
            for q in range(6):
                a, b = rows[q], cols[q]
                stretch = 0.0
                for m in range(3):
                    stretch += grad[cell, a, m] * full[m, b] + full[a, m] * grad[cell, b, m]
                source = eta_p * (grad[cell, a, b] + grad[cell, b, a]) / lam
                advection = rate[cell, q] - full[a, b] * div_u[cell]
                tau[cell, q] = (full[a, b] + h * (stretch + source - advection)) / (1.0 + h / lam)


class PolymerStressDiverged(ValueError):
    """The polymer stress ran away: its explicit force is unstable at this time step (time.dt)."""

    def __init__(self, time: float, dt: float):
        super().__init__(
            f"the polymer stress diverged at t = {time:.4g} s: its force on the fluid is explicit (both-sides "
            f"diffusion) and unstable at time.dt = {dt:.4g} s here; reduce time.dt (the seed's channel, lambda = "
            f"0.366 s, wall shear rate ~34 1/s: 0.05 s holds, 0.07 s and 0.1 s diverge)")


#: more sub-steps than this means the velocity has run away, not that the flow is fast
_MAX_SUBSTEPS = 10 ** 6


def advance_polymer_stress(problem, state, tau, dt: float) -> np.ndarray:
    """tau_p after dt (s) in the velocity of ``state`` (at the new time; module docstring),
    (n_cells, 6) Pa.

    Raises
    ------
    PolymerStressDiverged
        The stress or the velocity it is advanced in is no longer finite (or needs more than a
        million sub-steps).
    """
    fluid, grid = problem.fluid, problem.grid
    L = cell_velocity_gradient(problem, state)
    speed = max(np.abs(u).max() / h for u, h in zip(state.velocity, grid.spacing))
    rate = np.abs(L).max()
    substeps = max(speed, rate) * dt / 0.4
    if not substeps <= _MAX_SUBSTEPS:
        raise PolymerStressDiverged(state.time, dt)
    n_sub = max(1, int(np.ceil(substeps)))
    inflow = np.array([[problem.boundary(d, side).kind == "inflow" and not grid.periodic[d] for side in range(2)]
                       for d in range(3)])
    out = np.array(tau, dtype=float, order="C")
    _advance_cells(out, *(np.ascontiguousarray(u, float) for u in state.velocity), np.ascontiguousarray(L),
                   np.asarray(grid.shape, np.int64), np.asarray(grid.spacing, float), np.asarray(grid.periodic),
                   inflow, fluid.relaxation_time, fluid.polymer_viscosity, dt / n_sub, n_sub)
    if not np.all(np.isfinite(out)):
        raise PolymerStressDiverged(state.time, dt)
    return out


def polymer_force(problem, state, viscous_operator) -> list:
    """Per face node (N): V div(eps tau_p) plus the explicit half of both-sides diffusion,
    ``+A_p u`` with ``A_p`` the viscous operator at eta_p (``viscous_operator(lattice, eps, eta)``)."""
    grid = problem.grid
    shape = grid.shape
    eps = state.porosity.reshape(shape)
    t = _full(state.polymer_stress.reshape(shape + (6,))) * eps[..., None, None]
    forces = []
    for c, lat in enumerate(problem.face_lattices):
        n = shape[c]
        kinds_c = (problem.boundary(c, 0).kind, problem.boundary(c, 1).kind)

        def same(kind, edge, inner):  # beyond a boundary face: the adjacent cell's stress
            return edge
        g = _ghosted(t, c, grid, kinds_c, same, same)          # cells -1..n along c
        count = lat.shape[c]
        k = np.arange(count) if grid.periodic[c] else np.arange(n + 1)
        before, after = np.take(g, k, axis=c), np.take(g, k + 1, axis=c)   # cells k-1 and k
        div = (after[..., c, c] - before[..., c, c]) / grid.spacing[c]
        face_tau = 0.5 * (before + after)                                  # tau at the c-faces
        for j in range(3):
            if j == c:
                continue
            kinds_j = (problem.boundary(j, 0).kind, problem.boundary(j, 1).kind)

            def linear(kind, edge, inner):  # one-sided at a bounded side
                return 2 * edge - inner
            gj = _ghosted(face_tau[..., c, j], j, grid, kinds_j, linear, linear)
            m = shape[j]
            div = div + (np.take(gj, np.arange(2, m + 2), axis=j) - np.take(gj, np.arange(m), axis=j)) / (
                2 * grid.spacing[j])
        volume = lat.node_volume.reshape(-1)
        fluid = problem.fluid
        stabilise = viscous_operator(lat, state.porosity_faces[c], fluid.stabilisation * fluid.polymer_viscosity
                                     ) @ state.velocity[c]
        forces.append(volume * div.reshape(-1) + stabilise)
    return forces
