"""Oldroyd-B polymer stress on the grid (seed Eq. 3 in dimensional form) and what the fluid feels of it.

The upper-convected Maxwell part of the Oldroyd-B model, tau_p at the cell centres::

    d tau/dt + u . grad tau = L tau + tau L^T + (eta_p (L + L^T) - tau) / lambda,   L_ij = du_i/dx_j

Advection is explicit, in flux form ``div(u tau) - tau div(u)`` with MUSCL face values limited by
minmod (a bounded, TVD high-resolution scheme: no new extrema in tau); stretching explicit;
relaxation implicit. The step is sub-cycled so that the advective Courant number and dt |L| stay
below 0.4. Inflow faces bring tau = 0 (DESIGN.md section 3), walls carry no flux, outflow faces
take the upwind value.

The momentum equation gets ``div(eps tau_p)`` explicitly, stabilised by both-sides diffusion: the
solver treats eta_0 = eta_s + eta_p implicitly and this module adds ``-div(eps eta_p grad u^n)``
explicitly, which cancels at steady state (so steady flows are exactly Oldroyd-B) and lets the
polymer force be explicit for any time step. Stresses in Pa, velocities m/s, times s.

Components are stored as (xx, yy, zz, xy, xz, yz).
"""
from __future__ import annotations

import numpy as np

PAIRS = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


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


def _packed(t):
    rows, cols = zip(*PAIRS)
    return t[..., rows, cols]


def _minmod(a, b):
    # the argument nearer zero if both have one sign, else 0: without the products and signs
    return np.maximum(np.minimum(a, b), 0.0) + np.minimum(np.maximum(a, b), 0.0)


def _along(a, start, stop, axis):
    """``a[start:stop]`` along ``axis``, a view."""
    index = [slice(None)] * a.ndim
    index[axis] = slice(start, stop)
    return a[tuple(index)]


def _advection(problem, state, tau):
    """u . grad tau (Pa/s) at the cells, limited MUSCL upwind fluxes minus tau div u."""
    grid = problem.grid
    shape = grid.shape
    t = tau.reshape(shape + (6,))
    out = np.zeros_like(t)
    div_u = np.zeros(shape)
    for d, lat in enumerate(problem.face_lattices):
        kinds = (problem.boundary(d, 0).kind, problem.boundary(d, 1).kind)

        def ghost(kind, edge, inner):  # inflow brings tau = 0; elsewhere the flux is zero or upwind
            return np.zeros_like(edge) if kind == "inflow" else edge
        g1 = _ghosted(t, d, grid, kinds, ghost, ghost)
        g2 = _ghosted(g1, d, grid, kinds, ghost, ghost)     # two ghost layers
        n = shape[d]
        u = state.velocity[d].reshape(lat.shape)
        if grid.periodic[d]:
            u = np.concatenate([u, np.take(u, [0], axis=d)], axis=d)   # faces 0..n
        # face k (0..n) lies between ghosted cells k+1 and k+2
        c_left, c_right = _along(g2, 1, n + 2, d), _along(g2, 2, n + 3, d)
        left = c_left + 0.5 * _minmod(c_left - _along(g2, 0, n + 1, d), c_right - c_left)
        right = c_right - 0.5 * _minmod(c_right - c_left, _along(g2, 3, n + 4, d) - c_right)
        un = u[..., None]
        flux = un * np.where(un > 0, left, right)
        h = grid.spacing[d]
        out += (_along(flux, 1, n + 1, d) - _along(flux, 0, n, d)) / h
        div_u += (_along(u, 1, n + 1, d) - _along(u, 0, n, d)) / h
    return (out - t * div_u[..., None]).reshape(-1, 6)


def advance_polymer_stress(problem, state, tau, dt: float) -> np.ndarray:
    """tau_p after dt (s) in the velocity of ``state`` (module docstring), (n_cells, 6) Pa."""
    fluid = problem.fluid
    lam, eta_p = fluid.relaxation_time, fluid.polymer_viscosity
    L = cell_velocity_gradient(problem, state)
    speed = max(np.abs(u).max() / h for u, h in zip(state.velocity, problem.grid.spacing))
    rate = np.abs(L).max()
    n_sub = max(1, int(np.ceil(max(speed, rate) * dt / 0.4)))
    h = dt / n_sub
    source = eta_p * (L + np.swapaxes(L, 1, 2)) / lam
    for _ in range(n_sub):
        full = _full(tau)
        stretch = L @ full + full @ np.swapaxes(L, 1, 2)
        explicit = full + h * (stretch + source - _full(_advection(problem, state, tau)))
        tau = _packed(explicit / (1.0 + h / lam))
    return tau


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
        stabilise = viscous_operator(lat, state.porosity_faces[c], problem.fluid.polymer_viscosity) @ state.velocity[c]
        forces.append(volume * div.reshape(-1) + stabilise)
    return forces
