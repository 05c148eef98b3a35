"""Numba kernels between particles and the Cartesian grid: locate, sort, interpolate, deposit, push.

One smooth kernel serves both directions: **trilinear (cloud-in-cell) weights** on the nodes of the
field in question. Grid -> particle interpolation and particle -> grid deposition use exactly the
same weights, so deposition is the transpose of interpolation and conserves what is deposited to
round-off (the weights of every particle sum to 1).

Node positions. A field is described by a per-axis ``offset``: node ``i`` along axis ``a`` sits at
``origin[a] + (i + offset[a]) * spacing[a]``. Cell-centred fields (shape ``(nx, ny, nz)``) have
offset 0.5 on every axis; the MAC face field of component ``a`` (shape ``nx + 1`` along ``a``) has
offset 0 along ``a`` and 0.5 across, as documented in :mod:`dpm.grid`.

Stacked fields. :func:`gather` and :func:`scatter` take kc cell-centred fields stacked on a
trailing axis, ``(nx, ny, nz, kc)``, and km MAC vector fields as three face stacks
``(nx + 1, ny, nz, km)``, ``(nx, ny + 1, nz, km)``, ``(nx, ny, nz + 1, km)``, all in one pass over
the particles: each particle's cell-centred and face stencils are computed once (one multiplication per
axis) for every field (DESIGN.md section 5: separate passes per field cost a stencil, a sweep of
the particles and a launch each). The wrappers at the end of the module take plain
``(nx, ny, nz)`` and MAC face arrays.

Boundaries. Along a periodic axis node indices wrap modulo the number of cells; a face field
there has ``n + 1`` faces of which face ``n`` is the image of face 0: deposition writes faces
``0 .. n - 1`` and then copies face 0 onto face ``n``. Along a non-periodic axis, weight that
would fall on a node beyond the last one (half a cell from a wall, for cell-centred fields) is
folded onto the last node, which keeps the deposit conservative; interpolation of a linear field
is therefore exact everywhere except in that half cell next to a wall for cell-centred fields.

Speed (DESIGN.md section 5). Kernels are compiled with ``cache=True`` and
``error_model="numpy"``; particle passes run in ``prange``. Deposition is parallel without atomics
by colouring: parcels are binned into x-slabs two cells wide (a stable counting sort), and even
slabs, then odd slabs, are deposited in parallel -- a parcel in slab s writes only cells
2s-1 .. 2s+2, so slabs of one colour never write the same node. The summation order depends only
on the positions and the grid, never on the thread count, so results are bit-identical for any
``NUMBA_NUM_THREADS``.
"""
from __future__ import annotations

import contextlib

import numba
import numpy as np
from numba import prange

#: below this many particles a parallel launch costs more than it saves (thread wake-up and
#: barrier, ~0.1-3 ms per kernel on a loaded 2-core machine), so :func:`threads_for` runs serially
PARALLEL_MIN_PARTICLES = 20000

_JIT = dict(cache=True, error_model="numpy")
_JIT_PAR = dict(cache=True, error_model="numpy", parallel=True)
_JIT_GRID = dict(cache=True, error_model="numpy", parallel=True, fastmath=True)
_JIT_FAST = dict(cache=True, error_model="numpy", fastmath=True)
_U = numba.uint64    # node indices (:func:`_nodes`)


@contextlib.contextmanager
def threads_for(n_particles: int):
    """Run the enclosed kernels on one thread when ``n_particles`` is too few to pay for more."""
    saved = numba.get_num_threads()
    if n_particles < PARALLEL_MIN_PARTICLES:
        numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(saved)


# --- locating and sorting -------------------------------------------------------------------
@numba.njit(inline="always", **_JIT)
def _coordinate(xa, o, inv_h):
    """Coordinate xa (m) in cell sizes from the origin o along one axis, ``inv_h`` = 1 / h (1/m).
    Every kernel that places a particle on the grid computes it here, so that the slab of
    :func:`slab_bins` and the cells that :func:`scatter` writes agree to the last bit (the colouring
    rests on it); by multiplication: a gather dividing per particle and axis took 2.94 ms against
    2.59 at 1e5 particles (benchmarks/dpm_particles.md)."""
    return (xa - o) * inv_h


@numba.njit(**_JIT)
def _cell_along(xa, o, h, inv_h, n, periodic):
    """Cell index of coordinate xa along one axis of cells of size h (``inv_h`` = 1 / h); -1 if
    outside a non-periodic axis."""
    i = int(np.floor(_coordinate(xa, o, inv_h)))
    if periodic:
        return i % n
    if i < 0 or i >= n:
        # a centre exactly on the upper wall still belongs to the last cell (tested in metres: the
        # product by inv_h may round a point on the wall past it)
        return n - 1 if (i == n and xa <= o + n * h) else -1
    return i


@numba.njit(**_JIT_PAR)
def locate(x, origin, spacing, shape, periodic, cell):
    """Linear cell index ``(i * ny + j) * nz + k`` of every particle into ``cell`` (n,), int64;
    -1 for a particle outside a non-periodic side of the box."""
    ny, nz = shape[1], shape[2]
    inv_h = 1.0 / spacing
    for p in prange(x.shape[0]):
        i = _cell_along(x[p, 0], origin[0], spacing[0], inv_h[0], shape[0], periodic[0])
        j = _cell_along(x[p, 1], origin[1], spacing[1], inv_h[1], shape[1], periodic[1])
        k = _cell_along(x[p, 2], origin[2], spacing[2], inv_h[2], shape[2], periodic[2])
        cell[p] = -1 if (i < 0 or j < 0 or k < 0) else (i * ny + j) * nz + k


@numba.njit(**_JIT)
def counting_sort(key, n_keys):
    """Stable counting sort of integer keys in ``[0, n_keys)``; key -1 sorts last.

    Returns
    -------
    order : (n,) int64
        Row indices in sorted order.
    start : (n_keys + 2,) int64
        Rows with key ``c`` are ``order[start[c]:start[c + 1]]``; key -1 is bin ``n_keys``.
    """
    count = np.zeros(n_keys + 2, np.int64)
    for p in range(key.shape[0]):
        c = key[p] if key[p] >= 0 else n_keys
        count[c + 1] += 1
    for c in range(n_keys + 1):
        count[c + 1] += count[c]
    start = count.copy()
    order = np.empty(key.shape[0], np.int64)
    for p in range(key.shape[0]):
        c = key[p] if key[p] >= 0 else n_keys
        order[count[c]] = p
        count[c] += 1
    return order, start


@numba.njit(**_JIT_PAR)
def wrap_periodic(x, origin, spacing, shape, periodic):
    """Map positions into ``[origin, origin + shape * spacing)`` along periodic axes, in place."""
    for p in prange(x.shape[0]):
        wrap_one(x, p, origin, spacing, shape, periodic)


@numba.njit(inline="always", **_JIT)
def wrap_one(x, p, origin, spacing, shape, periodic):
    """:func:`wrap_periodic` of particle p alone, for kernels that move particles and wrap them in
    the same pass."""
    for a in range(3):
        if periodic[a]:
            length = shape[a] * spacing[a]
            s = x[p, a] - origin[a]
            if s < 0.0 or s >= length:   # rare: a particle crossed the seam this step
                s = s % length
                x[p, a] = origin[a] + (s if s < length else 0.0)


# --- the trilinear (cloud-in-cell) kernel -----------------------------------------------------
@numba.njit(**_JIT)
def _stencil(xa, o, inv_h, n, offset, periodic):
    """Lower node, upper node and the upper node's weight along one axis (see module docstring;
    ``inv_h`` = 1 / cell size)."""
    return _nodes(_coordinate(xa, o, inv_h) - offset, n, offset > 0.0, periodic)


@numba.njit(inline="always", **_JIT)
def _nodes(s, n, cell_centred, periodic):
    """The stencil at ``s``, the coordinate in node spacings from node 0 along one axis of n cells.
    The node indices are unsigned: a signed index costs a test for a negative (wrap-around) index
    at every array access, 1.15x on a gather (benchmarks/dpm_particles.md)."""
    i0 = int(np.floor(s))
    f = s - i0
    if periodic:
        i0 = i0 % n
        i1 = i0 + 1 if i0 + 1 < n else 0
        return _U(i0), _U(i1), f
    last = n - 1 if cell_centred else n
    if i0 < 0:
        return _U(0), _U(0), 0.0
    if i0 >= last:
        return _U(last), _U(last), 0.0
    return _U(i0), _U(i0 + 1), f


# A call, not inlined by Numba (LLVM still may): the IR inliner deep-copies an inlined body's
# statements one by one with its whole scope, so every level of nesting multiplied the compile
# time (scatter, update_parcels and gather inline this three times a parcel). Scalar arguments
# make the call cheap: the cold demo's kernels compile in ~1 min, not ~10 (NOTES.md, dpm).
@numba.njit(**_JIT)
def _axis_nodes(xa, o, inv_h, n, periodic):
    """The cell-centred and the face stencil along one axis, ``(i0, i1, f)`` each, from one
    :func:`_coordinate` (``inv_h`` = 1 / cell size)."""
    s = _coordinate(xa, o, inv_h)
    c0, c1, cf = _nodes(s - 0.5, n, True, periodic)
    f0, f1, ff = _nodes(s, n, False, periodic)
    return c0, c1, cf, f0, f1, ff


@numba.njit(**_JIT)
def _trilinear(fields, m, i0, i1, fx, j0, j1, fy, k0, k1, fz):
    """Field m of ``fields`` at the point with stencil (i0, i1, fx), (j0, j1, fy), (k0, k1, fz),
    as a nested product: 14 multiplications, against 12 once and 8 a field for
    :func:`_corner_weights` and :func:`_weighted`, which pay off from three fields on one stencil
    (a gather by weights of one field per stencil was 1.05x slower)."""
    gx, gy, gz = 1.0 - fx, 1.0 - fy, 1.0 - fz
    m = _U(m)
    return (gx * (gy * (gz * fields[i0, j0, k0, m] + fz * fields[i0, j0, k1, m])
                  + fy * (gz * fields[i0, j1, k0, m] + fz * fields[i0, j1, k1, m]))
            + fx * (gy * (gz * fields[i1, j0, k0, m] + fz * fields[i1, j0, k1, m])
                    + fy * (gz * fields[i1, j1, k0, m] + fz * fields[i1, j1, k1, m])))


@numba.njit(**_JIT)
def _corner_weights(fx, fy, fz, scale):
    """``scale`` times the eight trilinear weights of the stencil with upper-node weights fx, fy,
    fz: corner (a, b, c), 1 for the upper node along that axis, at position 4 a + 2 b + c.
    Computed once for all the fields on one stencil (the 5 cell states, the 6 moments)."""
    gx, gy, gz = (1.0 - fx) * scale, 1.0 - fy, 1.0 - fz
    fx = fx * scale
    w00, w01, w10, w11 = gx * gy, gx * fy, fx * gy, fx * fy
    return (w00 * gz, w00 * fz, w01 * gz, w01 * fz, w10 * gz, w10 * fz, w11 * gz, w11 * fz)


@numba.njit(**_JIT)
def _weighted(fields, m, i0, i1, j0, j1, k0, k1, w):
    """Field m of ``fields`` interpolated with the corner weights ``w`` (:func:`_corner_weights`)
    on the nodes i0, i1 x j0, j1 x k0, k1."""
    m = _U(m)
    # summed as a tree, not left to right: three dependent additions instead of seven
    return (((w[0] * fields[i0, j0, k0, m] + w[1] * fields[i0, j0, k1, m])
             + (w[2] * fields[i0, j1, k0, m] + w[3] * fields[i0, j1, k1, m]))
            + ((w[4] * fields[i1, j0, k0, m] + w[5] * fields[i1, j0, k1, m])
               + (w[6] * fields[i1, j1, k0, m] + w[7] * fields[i1, j1, k1, m])))


@numba.njit(**_JIT_PAR)
def gather(cells, u, v, w, x, origin, spacing, shape, periodic, cell_out, mac_out):
    """Grid -> particle in one pass: trilinear interpolation of the stacked cell-centred fields
    ``cells`` (nx, ny, nz, kc) into ``cell_out`` (n, kc), and of the stacked MAC face fields
    ``u, v, w`` (face-field shapes of :mod:`dpm.grid` with a trailing axis km) into ``mac_out``
    (n, km, 3), component a from the a-faces. Either stack may be empty (k = 0). Each particle's
    six one-axis stencils are computed once for all the fields. Units of the fields."""
    ix, iy, iz = 1.0 / spacing[0], 1.0 / spacing[1], 1.0 / spacing[2]
    for p in prange(x.shape[0]):
        cx0, cx1, cfx, ux0, ux1, ufx = _axis_nodes(x[p, 0], origin[0], ix, shape[0], periodic[0])
        cy0, cy1, cfy, uy0, uy1, ufy = _axis_nodes(x[p, 1], origin[1], iy, shape[1], periodic[1])
        cz0, cz1, cfz, uz0, uz1, ufz = _axis_nodes(x[p, 2], origin[2], iz, shape[2], periodic[2])
        for m in range(cells.shape[3]):
            cell_out[p, m] = _trilinear(cells, m, cx0, cx1, cfx, cy0, cy1, cfy, cz0, cz1, cfz)
        for m in range(u.shape[3]):
            mac_out[p, m, 0] = _trilinear(u, m, ux0, ux1, ufx, cy0, cy1, cfy, cz0, cz1, cfz)
            mac_out[p, m, 1] = _trilinear(v, m, cx0, cx1, cfx, uy0, uy1, ufy, cz0, cz1, cfz)
            mac_out[p, m, 2] = _trilinear(w, m, cx0, cx1, cfx, cy0, cy1, cfy, uz0, uz1, ufz)


@numba.njit(inline="always", **_JIT)
def _slab(xa, o, inv_h, n, periodic):
    """The x-slab (two cells wide) of coordinate xa (``inv_h`` = 1 / cell size); a parcel outside
    a non-periodic side goes to the nearest slab."""
    i = int(np.floor(_coordinate(xa, o, inv_h)))
    i = i % n if periodic else min(max(i, 0), n - 1)
    return i >> 1


@numba.njit(**_JIT)
def slab_bins(x, origin, spacing, shape, periodic):
    """Bin particles into x-slabs two cells wide (stable), for colour-parallel deposition.

    Returns ``(order, start, colourable)``: slab ``s`` holds rows ``order[start[s]:start[s + 1]]``,
    ``order`` empty when it is the identity (parcels sorted by cell, x-major: the usual case,
    nothing to allocate); ``colourable`` is false when the slabs cannot be split into two
    conflict-free colours (fewer than two slabs, or an odd number of slabs along a periodic x),
    and deposition then runs the slabs one after another.

    Every parcel's slab is computed once. Up to the first parcel in a lower slab than the one
    before, the slabs are only counted (those parcels are in slab order: their rows follow from
    the counts); from there on they are also kept, for the placement pass of the counting sort.
    """
    n = x.shape[0]
    n_slab = (shape[0] + 1) // 2
    inv_h = 1.0 / spacing[0]
    start = np.zeros(n_slab + 2, np.int64)
    first_descent, previous = 0, 0
    while first_descent < n:            # while in slab order: count, store nothing
        s = _slab(x[first_descent, 0], origin[0], inv_h, shape[0], periodic[0])
        if s < previous:
            break
        start[s + 1] += 1
        previous = s
        first_descent += 1
    colourable = n_slab >= 2 and not (periodic[0] and (shape[0] % 4 != 0))
    if first_descent == n:              # the stable sort is the identity
        for s in range(n_slab + 1):
            start[s + 1] += start[s]
        return np.empty(0, np.int64), start, colourable
    counts_before = start.copy()
    later = np.empty(n - first_descent, np.int64)     # slabs from the first descent on
    for r in range(n - first_descent):
        s = _slab(x[first_descent + r, 0], origin[0], inv_h, shape[0], periodic[0])
        later[r] = s
        start[s + 1] += 1
    for s in range(n_slab + 1):
        start[s + 1] += start[s]
    order = np.empty(n, np.int64)
    free = start.copy()                 # the next row of each slab
    p = 0
    for s in range(n_slab):
        for _ in range(counts_before[s + 1]):
            order[free[s]] = p
            free[s] += 1
            p += 1
    for r in range(n - first_descent):
        order[free[later[r]]] = first_descent + r
        free[later[r]] += 1
    return order, start, colourable


@numba.njit(**_JIT)
def _scatter(fields, m, a, i0, i1, j0, j1, k0, k1, w):
    """Add ``a`` times the corner weights ``w`` (:func:`_corner_weights`) to field m of ``fields``
    on the nodes i0, i1 x j0, j1 x k0, k1."""
    m = _U(m)
    fields[i0, j0, k0, m] += a * w[0]
    fields[i0, j0, k1, m] += a * w[1]
    fields[i0, j1, k0, m] += a * w[2]
    fields[i0, j1, k1, m] += a * w[3]
    fields[i1, j0, k0, m] += a * w[4]
    fields[i1, j0, k1, m] += a * w[5]
    fields[i1, j1, k0, m] += a * w[6]
    fields[i1, j1, k1, m] += a * w[7]


@numba.njit(inline="always", **_JIT)
def _scatter_one(cells, cell_q, u, v, w, mac_q, x, p, origin, inv_h, shape, periodic):
    cx0, cx1, cfx, ux0, ux1, ufx = _axis_nodes(x[p, 0], origin[0], inv_h[0], shape[0], periodic[0])
    cy0, cy1, cfy, uy0, uy1, ufy = _axis_nodes(x[p, 1], origin[1], inv_h[1], shape[1], periodic[1])
    cz0, cz1, cfz, uz0, uz1, ufz = _axis_nodes(x[p, 2], origin[2], inv_h[2], shape[2], periodic[2])
    if cells.shape[3] > 0:
        cell = _corner_weights(cfx, cfy, cfz, 1.0)
        for m in range(cells.shape[3]):
            _scatter(cells, m, cell_q[p, m], cx0, cx1, cy0, cy1, cz0, cz1, cell)
    # a face stack holds one or two fields: the amount is folded into the weights
    for m in range(u.shape[3]):
        _scatter(u, m, 1.0, ux0, ux1, cy0, cy1, cz0, cz1, _corner_weights(ufx, cfy, cfz, mac_q[p, m, 0]))
        _scatter(v, m, 1.0, cx0, cx1, uy0, uy1, cz0, cz1, _corner_weights(cfx, ufy, cfz, mac_q[p, m, 1]))
        _scatter(w, m, 1.0, cx0, cx1, cy0, cy1, uz0, uz1, _corner_weights(cfx, cfy, ufz, mac_q[p, m, 2]))


# Not inlined into scatter's parallel loop (see _axis_nodes; scatter alone took 5-6 min to compile):
# a call per slab costs nothing. fastmath as in scatter, which it was compiled with when inlined.
@numba.njit(**_JIT_FAST)
def _scatter_slab(cells, cell_q, u, v, w, mac_q, x, order, start, s, origin, inv_h, shape, periodic):
    """:func:`_scatter_one` of every parcel of slab s, in the order of ``order`` (empty: identity)."""
    identity = order.shape[0] == 0
    for r in range(start[s], start[s + 1]):
        _scatter_one(cells, cell_q, u, v, w, mac_q, x, r if identity else order[r], origin, inv_h, shape, periodic)


@numba.njit(**_JIT_GRID)
def scatter(cells, cell_q, u, v, w, mac_q, x, order, start, colourable, origin, spacing, shape, periodic):
    """Particle -> grid in one pass, the transpose of :func:`gather`: add ``cell_q[p, m]`` times
    the trilinear weights of particle p to ``cells[..., m]`` and ``mac_q[p, m, a]`` to the a-face
    field ``(u, v, w)[a][..., m]``, in place (shapes as for :func:`gather`; either stack may be
    empty). ``order, start, colourable`` come from :func:`slab_bins`. Each field's sum grows by
    exactly the sum of what is deposited on it, up to round-off (faces counted once on a periodic
    axis: face n is overwritten with face 0 afterwards). The summation order at every node
    depends only on the particles' order, never on the thread count."""
    n_slab = start.shape[0] - 2
    inv_h = 1.0 / spacing
    if colourable:
        for colour in range(2):
            for t in prange((n_slab - colour + 1) // 2):
                _scatter_slab(cells, cell_q, u, v, w, mac_q, x, order, start, colour + 2 * t, origin, inv_h, shape,
                              periodic)
    else:
        for s in range(n_slab):
            _scatter_slab(cells, cell_q, u, v, w, mac_q, x, order, start, s, origin, inv_h, shape, periodic)
    for a, field in enumerate((u, v, w)):
        _copy_periodic_face_images(field, a, shape, periodic)


@numba.njit(**_JIT)
def _copy_periodic_face_images(field, axis, shape, periodic):
    """Face n := face 0 of the face field normal to ``axis``, if that axis is periodic."""
    if periodic[axis] and field.shape[3] > 0:
        n = shape[axis]
        if axis == 0:
            field[n, :, :, :] = field[0, :, :, :]
        elif axis == 1:
            field[:, n, :, :] = field[:, 0, :, :]
        else:
            field[:, :, n, :] = field[:, :, 0, :]


# --- the bare particle push ------------------------------------------------------------------
#: beyond this r, e^-r is below half an ulp of 1 and 1 - e^-r rounds to 1 exactly: no expm1 call
#: (a libm call, ~15 ns, the largest single cost of a push: particle response times are far below
#: the fluid step, r = dt / tau ~ 100 in the seed's scenes)
_R_SATURATED = 40.0


@numba.njit(**_JIT)
def _exponential_factors(r):
    """phi1 = (1 - e^-r) / r, phi2 = (r - 1 + e^-r) / r^2 of the exponential integrator and the
    decay e^-r itself, by series for small r where the closed forms cancel. The decay is exactly
    0 beyond _R_SATURATED, so that a saturated push lands exactly on the terminal velocity: as
    1 - r phi1 it kept a rounding residue of v_old, which a velocity with no forcing along it
    (a quiescent fluid's transverse components) carried down step by step, a factor ~1e-16 a
    step, into subnormal numbers, each operation on which costs ~100 cycles (the bench's update
    pass took 7.4 ms with them against 6.5 ms with them flushed to zero)."""
    if r < 1e-4:
        phi1 = 1.0 - r / 2.0 + r * r / 6.0
        return phi1, 0.5 - r / 6.0 + r * r / 24.0, 1.0 - r * phi1
    em1 = 1.0 if r > _R_SATURATED else -np.expm1(-r)
    inv_r = 1.0 / r     # one division for both
    return em1 * inv_r, (r - em1) * inv_r * inv_r, 1.0 - em1


@numba.njit(**_JIT_PAR)
def push(x, v, uf, inv_tau, accel, mass, dt, exact_position, drag_force):
    """Advance particles over ``dt`` under linear drag and a constant acceleration, exactly.

    Solves dv/dt = (uf - v) * inv_tau + accel with ``uf``, ``inv_tau``, ``accel`` frozen over the
    step (exponential integrator): the velocity relaxes toward uf + accel / inv_tau and never
    overshoots it however small the response time 1/inv_tau is. ``inv_tau = 0`` is ballistic.

    Parameters
    ----------
    x, v : (n, 3) float64, m and m/s
        Positions and velocities, updated in place.
    uf : (n, 3) float64, m/s
        Fluid velocity seen by each particle.
    inv_tau : (n,) float64, 1/s
        Inverse drag response time: drag force = parcel mass * inv_tau * (uf - v).
    accel : (n, 3) float64, m/s^2
        All other accelerations (gravity with buoyancy, pressure gradient, collisions).
    mass : (n,) float64, kg
        Parcel mass, for the drag force output.
    dt : float, s
    exact_position : bool
        True: x follows the exact trajectory. False: x += v_new * dt (symplectic Euler, for DEM
        sub-steps, where contact forces vary within the step).
    drag_force : (n, 3) float64, N
        Output: the drag force on each parcel averaged over the step,
        mass * ((v_new - v_old) / dt - accel); minus its sum is the momentum the fluid gains per
        unit time, so the exchange is conservative to round-off.
    """
    inv_dt = 1.0 / dt
    for p in prange(x.shape[0]):
        phi1, phi2, decay = _exponential_factors(dt * inv_tau[p])
        for c in range(3):
            drag_force[p, c] = mass[p] * push_one(x, v, p, c, uf[p, c], inv_tau[p], accel[p, c], phi1, phi2, decay,
                                                  dt, inv_dt, exact_position)


@numba.njit(inline="always", **_JIT)
def relaxed_velocity(v_old, forcing, decay, step):
    """The velocity (m/s) :func:`push_one` ends a step with: v_inf + (v_old - v_inf) e^-r with
    v_inf = forcing tau, as ``decay`` v_old + ``step`` forcing (``decay`` = e^-r and ``step`` =
    dt phi1 of :func:`_exponential_factors`; ``forcing`` = uf / tau + accel, m/s^2). Anything
    that predicts the push's velocity (the MPPIC packing limiter) calls this, so that it agrees
    with the push to the bit."""
    return decay * v_old + step * forcing


@numba.njit(inline="always", **_JIT)
def push_one(x, v, p, c, uf, inv_tau, accel, phi1, phi2, decay, dt, inv_dt, exact_position):
    """Component c of particle p in :func:`push` (``uf``, ``inv_tau``, ``accel`` its values, phi1,
    phi2, decay of :func:`_exponential_factors` of ``dt * inv_tau``, ``inv_dt`` = 1 / dt, so that
    no component divides), in place; returns the drag force per unit mass (m/s^2)."""
    forcing = uf * inv_tau + accel
    v_old = v[p, c]
    v_new = relaxed_velocity(v_old, forcing, decay, dt * phi1)
    if exact_position:
        x[p, c] += dt * (phi1 * v_old + dt * phi2 * forcing)
    else:
        x[p, c] += dt * v_new
    v[p, c] = v_new
    return (v_new - v_old) * inv_dt - accel


# --- convenience wrappers on a dpm.grid.Grid --------------------------------------------------
#: an empty stack of fields (k = 0) for the half of :func:`gather` / :func:`scatter` not used
NO_FIELDS = np.empty((1, 1, 1, 0))
_NO_CELL_ROWS, _NO_MAC_ROWS = np.empty((0, 0)), np.empty((0, 0, 3))


def interpolate_cell(grid, field, x) -> np.ndarray:
    """Cell-centred ``field`` (nx, ny, nz) at the positions ``x`` (n, 3); returns (n,)."""
    out = np.empty((x.shape[0], 1))
    gather(_checked(field, grid.shape)[..., None], NO_FIELDS, NO_FIELDS, NO_FIELDS, x, *grid.as_arrays(), out,
           _NO_MAC_ROWS)
    return out[:, 0]


def interpolate_cell_and_mac(grid, field, u, v, w, x):
    """:func:`interpolate_cell` of ``field`` and :func:`interpolate_mac` of ``(u, v, w)`` in one
    pass; returns (n,) and (n, 3)."""
    cell_out, mac_out = np.empty((x.shape[0], 1)), np.empty((x.shape[0], 1, 3))
    faces = [_checked(comp, face_shape(grid, a))[..., None] for a, comp in enumerate((u, v, w))]
    gather(_checked(field, grid.shape)[..., None], *faces, x, *grid.as_arrays(), cell_out, mac_out)
    return cell_out[:, 0], mac_out[:, 0, :]


def interpolate_mac(grid, u, v, w, x) -> np.ndarray:
    """MAC face fields (u, v, w) at the positions ``x`` (n, 3), component a from the a-faces;
    returns (n, 3)."""
    out = np.empty((x.shape[0], 1, 3))
    faces = [_checked(comp, face_shape(grid, a))[..., None] for a, comp in enumerate((u, v, w))]
    gather(NO_FIELDS, *faces, x, *grid.as_arrays(), _NO_CELL_ROWS, out)
    return out[:, 0, :]


class DepositionPlan:
    """The slab binning of one set of positions, reusable for several deposits in a step."""

    def __init__(self, grid, x):
        self.x = x
        self.order, self.start, self.colourable = slab_bins(x, *grid.as_arrays())

    def scatter(self, grid, cells=NO_FIELDS, cell_q=_NO_CELL_ROWS, faces=(NO_FIELDS,) * 3, mac_q=_NO_MAC_ROWS):
        """:func:`scatter` of ``cell_q`` (n, kc) onto ``cells`` and ``mac_q`` (n, km, 3) onto the
        three face stacks ``faces``, in place."""
        scatter(cells, np.ascontiguousarray(cell_q, np.float64), *faces, np.ascontiguousarray(mac_q, np.float64),
                self.x, self.order, self.start, self.colourable, *grid.as_arrays())


def deposit_cell(grid, x, q, plan=None) -> np.ndarray:
    """Deposit per-particle amounts ``q`` (n,) on cell centres; returns the (nx, ny, nz) field
    of amounts per cell (divide by ``grid.cell_volume`` for a density)."""
    plan = plan if plan is not None else DepositionPlan(grid, x)
    field = np.zeros(grid.shape + (1,))
    plan.scatter(grid, field, np.asarray(q, np.float64)[:, None])
    return field[..., 0]


def deposit_mac(grid, x, f, plan=None):
    """Deposit per-particle vectors ``f`` (n, 3) on the MAC faces, component a on the a-faces;
    returns ``(fu, fv, fw)`` with the face-field shapes of :mod:`dpm.grid`."""
    plan = plan if plan is not None else DepositionPlan(grid, x)
    faces = tuple(np.zeros(face_shape(grid, a) + (1,)) for a in range(3))
    plan.scatter(grid, faces=faces, mac_q=np.asarray(f, np.float64)[:, None, :])
    return tuple(field[..., 0] for field in faces)


def face_shape(grid, axis) -> tuple:
    """Shape of the MAC face field normal to ``axis``."""
    shape = list(grid.shape)
    shape[axis] += 1
    return tuple(shape)


def _checked(field, shape):
    if field.shape != tuple(shape):
        raise ValueError(f"grid field has shape {field.shape}, expected {tuple(shape)}")
    return np.ascontiguousarray(field, np.float64)
