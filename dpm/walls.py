"""Walls the particles collide with: planes and cylinders, registered by name.

A scene lists its walls as tables, e.g. ``{type = "plane", point = [0, 0, 0], normal = [0, 0, 1]}``
or ``{type = "cylinder", point = [0, 0, 0], axis = [0, 0, 1], radius = 0.05, inside = true}``;
:func:`make_walls` turns the list into a :class:`Walls` set. Each wall knows the signed distance
from a point to its surface, positive on the side the particles live on, and the unit normal
pointing from the wall towards that side; the Numba contact kernels read both from one packed
array (``Walls.packed``, one row per wall) through :func:`wall_gap`. Adding a wall type means a
class here with a ``kind`` code and one branch in :func:`wall_gap`.

Box faces come from the grid (:meth:`Walls.box`): one plane for each non-periodic side.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numba import prange

from dpm.particles import ParticleError

_JIT = dict(cache=True, error_model="numpy")
_ROW = 9   # kind, point (3), direction (3), radius, side


class WallError(ValueError):
    """A wall specification that cannot be used (names the field and the valid range)."""


def _unit(name, vector):
    a = np.asarray(vector, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) == 0:
        raise WallError(f"wall {name} must be a finite, non-zero 3-vector, got {vector!r}")
    return a / np.linalg.norm(a)


@dataclass(frozen=True)
class Plane:
    """The plane through ``point`` (m) with unit ``normal`` pointing into the particles' side."""

    point: tuple
    normal: tuple
    kind = 0

    def packed(self) -> np.ndarray:
        return np.r_[self.kind, np.asarray(self.point, float), _unit("normal", self.normal), 0.0, 1.0]

    def largest_change(self, extent) -> float:
        """The most the signed distance (m) changes when a point moves less than ``extent[a]`` (m)
        along every axis a: the move's component along the normal."""
        return float(np.abs(_unit("normal", self.normal)) @ np.asarray(extent, np.float64))


@dataclass(frozen=True)
class Cylinder:
    """The cylinder of ``radius`` (m) around the axis through ``point`` along ``axis``;
    ``inside`` says whether the particles are inside it (outer wall of an annulus) or outside
    (inner wall)."""

    point: tuple
    axis: tuple
    radius: float
    inside: bool = True
    kind = 1

    def packed(self) -> np.ndarray:
        if not self.radius > 0:
            raise WallError(f"cylinder radius must be > 0 m, got {self.radius}")
        return np.r_[self.kind, np.asarray(self.point, float), _unit("axis", self.axis), self.radius,
                     1.0 if self.inside else -1.0]

    def largest_change(self, extent) -> float:
        """As :meth:`Plane.largest_change`: the distance from the axis changes by at most the
        length of the move."""
        return float(np.linalg.norm(extent))


#: wall types by the name a scene uses
WALL_TYPES = {"plane": Plane, "cylinder": Cylinder}


class Walls:
    """A set of walls; ``packed`` is the (n_walls, 9) float64 array the kernels read."""

    def __init__(self, walls=()):
        self.walls = tuple(walls)
        self.packed = np.ascontiguousarray(
            np.array([w.packed() for w in self.walls], np.float64).reshape(len(self.walls), _ROW))

    def __len__(self):
        return len(self.walls)

    def __add__(self, other: "Walls") -> "Walls":
        return Walls(self.walls + other.walls)

    @classmethod
    def box(cls, grid) -> "Walls":
        """Planes on the non-periodic faces of the grid's box, normals pointing inwards."""
        lower, upper = np.asarray(grid.origin), grid.upper
        planes = []
        for a in range(3):
            if not grid.periodic[a]:
                e = np.eye(3)[a]
                planes += [Plane(tuple(lower), tuple(e)), Plane(tuple(upper), tuple(-e))]
        return cls(planes)

    def distances(self, x) -> np.ndarray:
        """Signed distance (m) of each point ``x`` (n, 3) to each wall, shape (n, n_walls);
        positive on the particles' side."""
        out = np.empty((x.shape[0], len(self)))
        _distances(self.packed, np.ascontiguousarray(x, np.float64), out)
        return out

    def near_cells(self, grid, reach: float) -> np.ndarray:
        """(nx, ny, nz) bool: the cells of ``grid`` from which a point that moves less than one
        cell along every axis may end within ``reach`` (m) of a wall, so that a pass over parcels
        tests the walls for those alone (the six box walls tested for every parcel cost 1.5 ms a
        step at 1e5 parcels, benchmarks/dpm_particles.md).
        Such a point starts within half a cell of its cell's centre and moves less than a cell
        along each axis, 1.5 cells from the centre in all: a cell is marked where some wall is
        nearer its centre than reach plus the most that wall's distance changes over such a move
        (:meth:`Plane.largest_change`: 1.5 cells along a plane's normal, which marks 2 cells next
        to a box face, against 3 for a bound of 1.5 cell diagonals)."""
        if not len(self):
            return np.zeros(grid.shape, np.bool_)
        centres = np.stack(np.meshgrid(*(grid.cell_centres(a) for a in range(3)), indexing="ij"), axis=-1)
        travel = np.array([w.largest_change(1.5 * np.asarray(grid.spacing, np.float64)) for w in self.walls])
        gap = (self.distances(centres.reshape(-1, 3)) - travel).min(axis=1).reshape(grid.shape)
        return gap < reach

    def check_particles(self, particles, max_overlap: float) -> None:
        """Reject particles whose centre is behind a wall, or that overlap a wall by more than
        ``max_overlap`` times their diameter (beyond the range of a contact model)."""
        if not len(self) or not particles.n:
            return
        gap = self.distances(particles.x) - particles.radius[:, None]
        p, w = np.unravel_index(np.argmin(gap / particles.d[:, None]), gap.shape)
        if gap[p, w] + particles.radius[p] < 0:
            raise ParticleError(f"particle id {particles.ids[p]} at {particles.x[p].tolist()} m is inside "
                                f"wall {w} ({self.walls[w]}); particles must be on the wall's open side")
        if -gap[p, w] > max_overlap * particles.d[p]:
            raise ParticleError(f"particle id {particles.ids[p]} overlaps wall {w} by {-gap[p, w]:.3e} m = "
                                f"{-gap[p, w] / particles.d[p]:.3g} d; at most {max_overlap} d is allowed")


def make_walls(specs) -> Walls:
    """Walls from a scene's list of tables, each with ``type`` one of :data:`WALL_TYPES`."""
    walls = []
    for i, spec in enumerate(specs):
        spec = dict(spec)
        kind = spec.pop("type", None)
        if kind not in WALL_TYPES:
            raise WallError(f"walls[{i}].type must be one of {sorted(WALL_TYPES)}, got {kind!r}")
        try:
            walls.append(WALL_TYPES[kind](**spec))
        except TypeError as exc:
            raise WallError(f"walls[{i}] ({kind}): {exc}") from None
    return Walls(walls)


@numba.njit(**_JIT)
def wall_gap(wall, x0, x1, x2):
    """Signed distance (m) of the point (x0, x1, x2) to the wall row ``wall`` and the unit normal
    pointing from the wall towards the particles' side."""
    r0, r1, r2 = x0 - wall[1], x1 - wall[2], x2 - wall[3]
    if wall[0] == 0.0:   # plane
        return r0 * wall[4] + r1 * wall[5] + r2 * wall[6], wall[4], wall[5], wall[6]
    along = r0 * wall[4] + r1 * wall[5] + r2 * wall[6]   # cylinder: radial part of r
    r0, r1, r2 = r0 - along * wall[4], r1 - along * wall[5], r2 - along * wall[6]
    rho = np.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    side = wall[8]
    inv = side / rho if rho > 0.0 else 0.0
    return side * (wall[7] - rho), -r0 * inv, -r1 * inv, -r2 * inv


@numba.njit(**_JIT)
def _distances(walls, x, out):
    for p in range(x.shape[0]):
        for w in range(walls.shape[0]):
            out[p, w] = wall_gap(walls[w], x[p, 0], x[p, 1], x[p, 2])[0]


@numba.njit(inline="always", **_JIT)
def reflect_one(walls, x, v, p, radius, restitution):
    """:func:`reflect` of parcel p alone, its sphere of ``radius`` (m); for kernels that move
    parcels and bounce them in the same pass."""
    for w in range(walls.shape[0]):
        dist, n0, n1, n2 = wall_gap(walls[w], x[p, 0], x[p, 1], x[p, 2])
        if dist < radius:
            push_back = radius - dist
            x[p, 0] += push_back * n0
            x[p, 1] += push_back * n1
            x[p, 2] += push_back * n2
            vn = v[p, 0] * n0 + v[p, 1] * n1 + v[p, 2] * n2
            if vn < 0.0:
                kick = -(1.0 + restitution) * vn
                v[p, 0] += kick * n0
                v[p, 1] += kick * n1
                v[p, 2] += kick * n2


@numba.njit(parallel=True, **_JIT)
def reflect(walls, x, v, radius, restitution):
    """Bounce point-like parcels (MPPIC, no collisions) off walls, in place: a parcel whose
    sphere crosses a wall is put back on it and its normal velocity, if towards the wall, is
    reversed and multiplied by ``restitution``; the tangential velocity is kept."""
    for p in prange(x.shape[0]):
        reflect_one(walls, x, v, p, radius[p], restitution)
