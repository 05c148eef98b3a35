"""Particle state as a structure of arrays.

Every quantity is its own C-contiguous numpy array with one row per parcel, the form the Numba
kernels in :mod:`dpm.kernels` take without copying:

========  ==========  =======  ====================================================================
name      shape       dtype    meaning (SI)
========  ==========  =======  ====================================================================
x         (n, 3)      float64  centre position, m
v         (n, 3)      float64  translational velocity, m/s
omega     (n, 3)      float64  angular velocity, rad/s
d         (n,)        float64  diameter of one physical particle, m
rho       (n,)        float64  material density, kg/m^3
weight    (n,)        float64  physical particles the parcel stands for (1 for resolved DEM spheres)
ids       (n,)        int64    unique, never reused identity (follows the parcel through sorting)
flags     (n,)        int32    bit field, see the ``FLAG_*`` constants
========  ==========  =======  ====================================================================

A parcel's volume and mass count all the particles it stands for (``parcel_volume``,
``parcel_mass``); forces computed for one particle are multiplied by ``weight`` when deposited.

``epoch`` increases whenever rows are reordered, added or removed, so that models holding
per-particle or per-pair data (the DEM contact history) know to re-map it by ``ids``.
"""
from __future__ import annotations

import numpy as np

from dpm import kernels

#: the particle's centre has left a non-periodic side of the box (set by :meth:`Particles.locate`)
FLAG_LEFT_DOMAIN = 1
#: the collision model held the parcel's velocity along x, y or z in its last step (MPPIC: the packing
#: force capped its motion there); bits FLAG_HELD << c for c = 0, 1, 2 (:func:`held_components`)
FLAG_HELD = 2

_VECTORS = ("x", "v", "omega")

_SCALARS = ("d", "rho", "weight")


def held_components(flags: np.ndarray) -> np.ndarray:
    """(n, 3) bool: whether each parcel's velocity component was held in the last step (FLAG_HELD)."""
    return (flags[:, None] & (FLAG_HELD << np.arange(3))) != 0


class ParticleError(ValueError):
    """Invalid particle data (names the array and the valid range)."""


class Particles:
    """Structure-of-arrays particle (parcel) state; see the module docstring for the arrays.

    Parameters
    ----------
    x : (n, 3) array_like, m
        Centre positions.
    d : (n,) array_like or float, m
        Diameters (> 0).
    rho : (n,) array_like or float, kg/m^3
        Material densities (> 0).
    v, omega : (n, 3) array_like, optional
        Velocities (m/s) and angular velocities (rad/s); zero by default.
    weight : (n,) array_like or float, optional
        Physical particles per parcel (> 0); 1 by default.
    """

    def __init__(self, x, d, rho, v=None, omega=None, weight=1.0):
        x = _vector_array("x", x)
        n = x.shape[0]
        self.x = x
        self.v = _vector_array("v", np.zeros((n, 3)) if v is None else v, n)
        self.omega = _vector_array("omega", np.zeros((n, 3)) if omega is None else omega, n)
        self.d = _positive_array("d", d, n)
        self.rho = _positive_array("rho", rho, n)
        self.weight = _positive_array("weight", weight, n)
        self.ids = np.arange(n, dtype=np.int64)
        self.flags = np.zeros(n, dtype=np.int32)
        self.next_id = n
        self.epoch = 0

    # --- sizes and derived quantities -------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of parcels."""
        return self.x.shape[0]

    @property
    def radius(self) -> np.ndarray:
        """Radius of one particle (m)."""
        return 0.5 * self.d

    @property
    def particle_volume(self) -> np.ndarray:
        """Volume of one physical particle, pi d^3 / 6 (m^3)."""
        return np.pi / 6.0 * self.d ** 3

    @property
    def parcel_volume(self) -> np.ndarray:
        """Volume of all the particles a parcel stands for (m^3)."""
        return self.particle_volume * self.weight

    @property
    def parcel_mass(self) -> np.ndarray:
        """Mass of all the particles a parcel stands for (kg)."""
        return self.rho * self.parcel_volume

    def momentum(self) -> np.ndarray:
        """Total translational momentum, sum of parcel_mass * v (kg m/s), shape (3,)."""
        return self.parcel_mass @ self.v

    def kinetic_energy(self) -> float:
        """Total translational plus rotational kinetic energy (J); spheres, I = m d^2 / 10."""
        m = self.parcel_mass
        return float(0.5 * m @ np.einsum("ij,ij->i", self.v, self.v)
                     + 0.5 * (m * self.d ** 2 / 10.0) @ np.einsum("ij,ij->i", self.omega, self.omega))

    # --- changing the set of rows -----------------------------------------------------------
    def append(self, x, d, rho, v=None, omega=None, weight=1.0) -> np.ndarray:
        """Add parcels (injection); returns their new ids. Arguments as for the constructor."""
        new = Particles(x, d, rho, v=v, omega=omega, weight=weight)
        new.ids += self.next_id
        for name in _VECTORS + _SCALARS + ("ids", "flags"):
            setattr(self, name, np.ascontiguousarray(np.concatenate([getattr(self, name), getattr(new, name)])))
        self.next_id += new.n
        self.epoch += 1
        return new.ids

    def remove(self, mask) -> int:
        """Remove the parcels where ``mask`` is true (outlet); returns how many were removed."""
        mask = np.asarray(mask, bool)
        if mask.shape != (self.n,):
            raise ParticleError(f"remove: mask must have shape ({self.n},), got {mask.shape}")
        removed = int(mask.sum())
        if removed:
            self.permute(np.flatnonzero(~mask))
        return removed

    def permute(self, order) -> None:
        """Reorder (or subset) every array by the row indices ``order``."""
        order = np.asarray(order, np.int64)
        for name in _VECTORS + _SCALARS + ("ids", "flags"):
            # np.take, not fancy indexing: 1.2 against 3.5 ms for these 8 arrays at 1e5 parcels here
            setattr(self, name, np.take(getattr(self, name), order, axis=0))
        self.epoch += 1

    # --- grid relations ---------------------------------------------------------------------
    def locate(self, grid) -> np.ndarray:
        """Linear index ``(i * ny + j) * nz + k`` of each parcel's cell, shape (n,), int64.

        Parcels outside a non-periodic side get index -1 and the ``FLAG_LEFT_DOMAIN`` bit.
        """
        cell = np.empty(self.n, np.int64)
        kernels.locate(self.x, *grid.as_arrays(), cell)
        self.flags[cell < 0] |= FLAG_LEFT_DOMAIN
        return cell

    def sort_by_cell(self, grid) -> np.ndarray:
        """Reorder the parcels by cell (stable counting sort), so that neighbours in space are
        neighbours in memory; returns ``cell_start`` (n_cells + 2,): the parcels of cell c are rows
        ``cell_start[c]:cell_start[c + 1]``, those outside the box come last.

        Worth doing every 10-50 steps (DESIGN.md section 5): it speeds up every grid pass 2-3x.
        """
        cell = self.locate(grid)
        order, start = kernels.counting_sort(cell, grid.n_cells)
        self.permute(order)
        return start

    def wrap_periodic(self, grid) -> None:
        """Map positions back into the box along the grid's periodic directions (none: no pass)."""
        if any(grid.periodic):
            kernels.wrap_periodic(self.x, *grid.as_arrays())


def _vector_array(name, value, n=None) -> np.ndarray:
    a = np.ascontiguousarray(value, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or (n is not None and a.shape[0] != n):
        want = "(n, 3)" if n is None else f"({n}, 3)"
        raise ParticleError(f"particle array {name!r} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParticleError(f"particle array {name!r} must be finite")
    return a


def _positive_array(name, value, n) -> np.ndarray:
    a = np.ascontiguousarray(np.broadcast_to(np.asarray(value, np.float64), (n,)))
    if not np.all(np.isfinite(a) & (a > 0)):
        raise ParticleError(f"particle array {name!r} must be finite and > 0, got min {a.min() if n else None}")
    return a
