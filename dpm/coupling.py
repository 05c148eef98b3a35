"""Two-way coupling of particles and the MAC fluid: porosity, drag and the momentum exchange S_p.

Kernel. Every particle quantity goes to the grid and back through the trilinear (cloud-in-cell)
weights of :mod:`dpm.kernels` on the node lattice concerned (cell centres for eps, the face
lattices of :mod:`dpm.fluid_lattice` for velocity and force). Deposition is the transpose of
interpolation, so what is deposited is conserved to round-off.

Porosity. ``eps = 1 - sum_i w_i V_i / V_node`` on every lattice (cell-centred for Eq. 16, face
values for the momentum equation), floored at ``eps_min`` (each floored node counted).

Drag (DESIGN.md section 5), per parcel of mass m and volume V::

    F_d = beta (U_f - v),  beta = 3 pi eta_0 d eps <F>(phi, Wi) * weight,  1/tau = beta / m

Particle response times are far below the fluid step, so the particle equation
``m dv/dt = beta (U_f - v) + m a``, ``a = g (1 - rho_f/rho_p) + a_collisions - grad P / rho_p``
is integrated exactly over the step (:func:`dpm.kernels.push`) with U_f and grad P those of the
*new* fluid solution. The drag impulse over the step is then linear in them::

    J / dt = K (U_f - v) + (phi_1 - 1) m a,   K = m phi_1 / tau,  phi_1 = (1 - e^-r) / r,  r = dt / tau

and the fluid receives ``-J / dt`` spread with the same weights (Eq. 19, S_p = sum F_d / V_cell).
:func:`implicit_coupling` writes these terms as matrices of the fluid solve, so fluid and particles
are advanced together: stable for any dt / tau, never overshooting the fluid velocity, and the
momentum the fluid gains equals what the particles lose to drag, to round-off.

Held parcels. A collision model may hold a parcel's velocity component (MPPIC: the packing
limiter stops a parcel moving into a packed cell). Its drag is then beta (U_f - 0), a Darcy
resistance r = dt / tau times stiffer (1.3e4 on the channel) than the K ~ m / dt of a free
parcel; passed to the fluid as the felt-minus-given correction of the next step (step 5 of
:mod:`dpm.simulation`) it acted with a gain of ~beta / A on the fluid velocity, and the seed's
channel blew up as its bed formed (NOTES.md). So the components the model expects to hold
(:meth:`dpm.collisions.CollisionModel.predict_held`, under the last step's fluid) or held in its
last step are coupled at rest, ``J / dt = beta U_f`` (phi_1 = 1, v = 0; exact for the default
packing restitution 0), implicit in U_f: the bed is a porous medium. What they then feel is not
deferred but counted (a component released within the step is over-resisted once).

Volume flux. A parcel moves by ``dx = dt ((1 - phi_1)(U_f + a tau) + phi_1 v)`` over the step,
linear in U_f: :attr:`dpm.fluid.ParticleCoupling.displacement` and the matrix C make the
continuity equation that of the mixture, so the fluid makes room for the particles in the step
they move (:class:`dpm.fluid.ParticleCoupling`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import scipy.sparse as sp

from dpm import kernels
from dpm.fluid import FluidProblem, ParticleCoupling
from dpm.fluid_lattice import Lattice

_JIT = dict(cache=True, error_model="numpy")


@numba.njit(**_JIT)
def _stencils(x, origin, spacing, shape, offset, periodic, lattice_shape, index, weight):
    """Flat lattice index (n, 8) and trilinear weight (n, 8) of every particle."""
    ly, lz = np.uint64(lattice_shape[1]), np.uint64(lattice_shape[2])   # unsigned, as the node indices are
    inv_h = 1.0 / spacing
    for p in range(x.shape[0]):
        i0, i1, fx = kernels._stencil(x[p, 0], origin[0], inv_h[0], shape[0], offset[0], periodic[0])
        j0, j1, fy = kernels._stencil(x[p, 1], origin[1], inv_h[1], shape[1], offset[1], periodic[1])
        k0, k1, fz = kernels._stencil(x[p, 2], origin[2], inv_h[2], shape[2], offset[2], periodic[2])
        m = 0
        for i, wx in ((i0, 1.0 - fx), (i1, fx)):
            for j, wy in ((j0, 1.0 - fy), (j1, fy)):
                for k, wz in ((k0, 1.0 - fz), (k1, fz)):
                    index[p, m] = (i * ly + j) * lz + k
                    weight[p, m] = wx * wy * wz
                    m += 1


@numba.njit(**_JIT)
def _outer_by_stencil(index, weight, q, lattice_shape):
    """sum_i q_i w_i w_i^T as a CSR matrix (indptr, indices, data; columns sorted in each row).

    A particle's stencil is fixed by its first node and by the axes along which it is clamped
    (within half a cell of a wall both nodes of an axis are the wall node), so particles sharing
    both are summed into one 8 x 8 block first: the work after the particle loop scales with the
    occupied nodes, not the particles. Each block entry then lands in its row's slot for the
    neighbour offset (dx, dy, dz) in {-1, 0, 1}^3 (27 slots, in column order unless an axis
    wraps), and the rows are read out of the slots.
    """
    lx, ly, lz = lattice_shape[0], lattice_shape[1], lattice_shape[2]
    n_nodes = lx * ly * lz
    slot = -np.ones(8 * n_nodes, np.int64)
    block_of = np.empty(index.shape[0], np.int64)
    used = 0
    for p in range(index.shape[0]):
        clamped = ((index[p, 4] == index[p, 0]) * 4 + (index[p, 2] == index[p, 0]) * 2
                   + (index[p, 1] == index[p, 0]))
        base = 8 * index[p, 0] + clamped
        if slot[base] < 0:
            slot[base] = used
            used += 1
        block_of[p] = slot[base]
    blocks = np.zeros((used, 8, 8))
    nodes = np.empty((used, 8), np.int64)
    for p in range(index.shape[0]):
        b = block_of[p]
        nodes[b] = index[p]
        for a in range(8):
            qa = q[p] * weight[p, a]
            for c in range(8):
                blocks[b, a, c] += qa * weight[p, c]
    rows = np.zeros((n_nodes, 27))
    xyz = np.empty((8, 3), np.int64)
    for b in range(used):
        for a in range(8):
            node = nodes[b, a]
            xyz[a, 0], xyz[a, 1], xyz[a, 2] = node // (ly * lz), (node // lz) % ly, node % lz
        for a in range(8):
            for c in range(8):
                k = 0
                for axis, extent in ((0, lx), (1, ly), (2, lz)):
                    d = xyz[c, axis] - xyz[a, axis]
                    if d > 1:        # a periodic axis wrapped: the neighbour on the other side
                        d -= extent
                    elif d < -1:
                        d += extent
                    k = 3 * k + d + 1
                rows[nodes[b, a], k] += blocks[b, a, c]
    indptr = np.zeros(n_nodes + 1, np.int64)
    indices = np.empty(27 * n_nodes, np.int64)
    data = np.empty(27 * n_nodes)
    m = 0
    for r in range(n_nodes):
        row_start = m
        x, y, z = r // (ly * lz), (r // lz) % ly, r % lz
        for k in range(27):
            if rows[r, k] == 0.0:
                continue
            col = ((((x + k // 9 - 1) % lx) * ly + (y + (k // 3) % 3 - 1) % ly) * lz + (z + k % 3 - 1) % lz)
            # insert in column order, merging a column reached by two offsets (a 2-node periodic axis)
            j = m - 1
            while j >= row_start and indices[j] > col:
                j -= 1
            if j >= row_start and indices[j] == col:
                data[j] += rows[r, k]
                continue
            for i in range(m, j + 1, -1):
                indices[i], data[i] = indices[i - 1], data[i - 1]
            indices[j + 1], data[j + 1] = col, rows[r, k]
            m += 1
        indptr[r + 1] = m
    return indptr, indices[:m], data[:m]


@numba.njit(**_JIT)
def _response_factor(dt, inv_tau, out):
    """phi_1(dt / tau) of the exponential integrator, exactly as :func:`dpm.kernels.push` uses it."""
    for p in range(inv_tau.shape[0]):
        out[p] = kernels._exponential_factors(dt * inv_tau[p])[0]


@dataclass
class Stencil:
    """The trilinear weights of a set of positions on one lattice."""

    lattice: Lattice
    index: np.ndarray   # (n, 8) int64
    weight: np.ndarray  # (n, 8)

    @classmethod
    def of(cls, lattice: Lattice, x: np.ndarray) -> "Stencil":
        n = x.shape[0]
        index, weight = np.empty((n, 8), np.int64), np.empty((n, 8))
        _stencils(np.ascontiguousarray(x), *lattice.grid.as_arrays()[:2], lattice.grid.as_arrays()[2],
                  np.asarray(lattice.offset), lattice.grid.as_arrays()[3], np.asarray(lattice.shape, np.int64),
                  index, weight)
        return cls(lattice, index, weight)

    def interpolate(self, field: np.ndarray) -> np.ndarray:
        """Grid -> particle: sum_nodes w f (field flattened on the lattice)."""
        return np.einsum("ij,ij->i", self.weight, field[self.index])

    def deposit(self, q: np.ndarray) -> np.ndarray:
        """Particle -> grid: sum_particles w q per node (flattened lattice), the transpose of
        :meth:`interpolate`."""
        return np.bincount(self.index.ravel(), weights=(self.weight * q[:, None]).ravel(),
                           minlength=self.lattice.size)

    def outer(self, q: np.ndarray) -> sp.csr_matrix:
        """sum_i q_i w_i w_i^T: the lattice operator of a per-particle linear response."""
        n = self.lattice.size
        indptr, indices, data = _outer_by_stencil(self.index, self.weight, np.ascontiguousarray(q, np.float64),
                                                  np.asarray(self.lattice.shape, np.int64))
        return sp.csr_matrix((data, indices, indptr), shape=(n, n))


class ParticleGrid:
    """The stencils of the particles on the four lattices of a fluid problem, for one step.

    Parameters
    ----------
    problem : FluidProblem
    x : (n, 3) m
        Particle positions.
    """

    def __init__(self, problem: FluidProblem, x: np.ndarray):
        self.problem = problem
        self.faces = [Stencil.of(l, x) for l in problem.face_lattices]
        self.cells = Stencil.of(problem.cell_lattice, x)

    def porosity(self, volume: np.ndarray, eps_min: float):
        """eps on the cell lattice and on the three face lattices, and how many nodes were floored.

        Parameters
        ----------
        volume : (n,) m^3
            Parcel volumes.
        eps_min : float
            Floor of eps (a dense bed deposited onto too few nodes).
        """
        floored = 0
        fields = []
        for st in [self.cells] + self.faces:
            eps = 1.0 - st.deposit(volume) / st.lattice.node_volume.reshape(-1)
            floored += int(np.count_nonzero(eps < eps_min))
            fields.append(np.maximum(eps, eps_min))
        return fields[0], fields[1:], floored

    def at_particles(self, face_fields) -> np.ndarray:
        """Three face fields (velocity, pressure gradient: one per component) at the particles, (n, 3)."""
        return np.stack([st.interpolate(f) for st, f in zip(self.faces, face_fields)], axis=1)


def drag_coefficient(eta0: float, d, eps, F, weight) -> np.ndarray:
    """beta = 3 pi eta_0 d eps <F> * weight (N s/m per parcel): F_d = beta (U_f - v)."""
    return 3.0 * np.pi * eta0 * d * eps * F * weight


def response_factor(dt: float, inv_tau: np.ndarray) -> np.ndarray:
    """phi_1 = (1 - e^-r) / r, r = dt / tau, per particle."""
    out = np.empty_like(inv_tau)
    _response_factor(dt, np.ascontiguousarray(inv_tau, np.float64), out)
    return out


def implicit_coupling(pg: ParticleGrid, mass, volume, inv_tau, v, accel, dt, held=None, shift=None) -> ParticleCoupling:
    """The drag impulse of the step as terms of the fluid momentum equation (module docstring).

    Parameters
    ----------
    pg : ParticleGrid
    mass, volume : (n,) kg, m^3
        Parcel mass and volume.
    inv_tau : (n,) 1/s
        beta / m.
    v : (n, 3) m/s
        Particle velocity at the start of the step.
    accel : (n, 3) m/s^2
        Accelerations other than drag and the pressure gradient (gravity with buoyancy, collisions).
    dt : float, s
    held : (n, 3) bool, optional
        Components coupled as held at rest (module docstring, "Held parcels"): phi_1 = 1, v = 0.
    shift : (n, 3) m/s^2, optional
        An acceleration that moves the parcels but is not felt by the fluid (MPPIC's implicit
        packing beyond what carries a parcel's weight, :meth:`dpm.collisions.mppic.MPPIC.packing_acceleration`):
        in the displacement, not in the force.

    Returns
    -------
    ParticleCoupling
        Per face lattice: ``K = sum K_i w w^T`` (N s/m), ``C = sum V_i (1 - phi_1) w w^T`` (m^3, it
        multiplies the face pressure gradient), ``b = sum w (K_i v_i + m_i (1 - phi_1) a_i)`` (N)
        and the displacement ``q = sum w V_i ((1 - phi_1) a_i tau_i + phi_1 v_i)`` (m^4/s; module
        docstring, "Volume flux").
    """
    phi1 = response_factor(dt, inv_tau)
    # tau = 1 / inv_tau; without drag (tau -> inf) (1 - phi_1) tau -> dt / 2, the ballistic a dt^2 / 2
    tau = np.where(inv_tau > 0, 1.0 / np.maximum(inv_tau, 1e-300), 0.0)
    drag, pressure, force, displacement = [], [], [], []
    for c, st in enumerate(pg.faces):
        phi = phi1 if held is None else np.where(held[:, c], 1.0, phi1)
        k = mass * inv_tau * phi
        lag = 1.0 - phi
        drag.append(st.outer(k))
        pressure.append(st.outer(volume * lag))
        free = k * v[:, c] + mass * lag * accel[:, c]
        force.append(st.deposit(free if held is None else np.where(held[:, c], 0.0, free)))
        # the part of dx / dt = (1 - phi_1)(U_f + a tau) + phi_1 v not proportional to U_f
        pushed = accel[:, c] if shift is None else accel[:, c] + shift[:, c]
        moved = volume * (np.where(inv_tau > 0, lag * tau, 0.5 * dt) * pushed + phi * v[:, c])
        displacement.append(st.deposit(moved if held is None else np.where(held[:, c], 0.0, moved)))
    return ParticleCoupling(drag, pressure, force, displacement)


def particle_force_on_fluid(coupling: ParticleCoupling, velocity, gradient, fixed) -> list:
    """The force (N per node, one array per face lattice) the fluid received from the particles in
    the solve, ``b - K U - C g``; zero on nodes with a prescribed velocity (a wall takes it)."""
    return [np.where(fixed[c], 0.0, coupling.force[c] - coupling.drag[c] @ velocity[c]
                     - coupling.pressure[c] @ gradient[c]) for c in range(3)]
