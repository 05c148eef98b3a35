"""``"mppic"``: the multiphase particle-in-cell collision model (Snider 2001; O'Rourke & Snider
2010, 2012). Parcels stand for ``weight`` particles each and never see each other directly: their
collisions act through grid fields.

Per fluid step:

1. Deposit, with the trilinear kernel of :mod:`dpm.kernels`, the particle volume, mass, momentum
   and sum of m |v|^2 on the cell centres; from them the solid fraction theta, the mass-averaged
   velocity u_bar and the velocity variance u'^2 = <|v|^2> - |u_bar|^2 of every cell.
2. Packing stress (Harris & Crighton 1994, as in Snider 2001):
   ``sigma = P_s theta^beta / max(theta_cp - theta, eps (1 - theta))`` (Pa) on the cells; its
   gradient on the cell faces (zero on walls), divided by theta on the face, gives each parcel the
   acceleration ``a_pack = -grad(sigma) / (rho_p theta)`` (interpolated from the faces, as the MAC
   velocity is). The force is explicit, and limited as O'Rourke & Snider (2012) limit their packing
   velocity correction (in the walls' frame, OpenFOAM's "absolute" limiting): the velocity change
   it causes over the step may stop a parcel's motion, or reverse it times
   ``packing_restitution``, but never push a parcel along it (per component:
   minmod(dv_pack, -(1 + e_p) v_0), v_0 the end-of-step velocity without packing). Relative to the
   local mean velocity instead, a whole cell moving into a wall would never be stopped. Unlimited, the stress is an explicit diffusion of theta
   with diffusivity tau sigma'(theta) / rho_p, which diverges at close packing: a bed that carries
   its weight near theta_cp (d sigma / d theta ~ 500 Pa at theta = 0.58) is stable only for
   dt < h^2 / (2 D) ~ 0.1 s at tau = 7.5 us, h = 0.5 mm, and beyond it the bed was thrown apart
   (parcels at +12 U_Stokes). The limited stress only stops parcels entering a packed region, so
   the bed settles where the stress carries the weight, from below, for any dt.
3. Collision damping (O'Rourke & Snider 2010): each parcel relaxes towards u_bar,
   ``dv = (u_bar - v) x / (x + 2)``, x = dt / tau_D, with the collision time of the isotropic
   time-scale model ``1/tau_D = a f theta_cp / max(theta_cp - theta, 1e-6)``,
   ``a = 8 sqrt(2) / (5 pi) (3 - e)(1 + e) / 4`` and the collision frequency f = 6 theta u' / d.
4. Return to isotropy (O'Rourke & Snider 2012, stochastic form): with probability
   1 - exp(-x) the parcel's fluctuation v - u_bar turns to a random direction, its magnitude kept.
   The random numbers are a counter-based hash of (seed, parcel id, step): the same seed gives the
   same answer on any number of threads.
5. The exact drag push (:func:`dpm.kernels.push`) with a_pack added to the other accelerations.
   It comes after 3-4, which act on the velocities the moments of step 1 were taken from, so
   that drag relaxes what they did within the same step: a parcel whose response time is far
   below dt ends the step at its terminal velocity. (Applied after the push, the isotropy turned
   the shear-flow spread of velocities in a cell into vertical velocities that drag never
   removed, and the wall kept only the upward ones: a settled bed reported <v_z> ~ +3 U_Stokes.)
6. Projection out of over-packed cells: the limited stress stops parcels but never pushes them
   back, and a bed built up over many cells creeps past close packing as its weight grows (a
   bed of phi 0.3 over 40 cells settled at max theta 0.65 against theta_cp = 0.6). Each
   parcel is then moved by ``dx = -C h^2 grad(theta_e) / theta`` per step (per axis, h that
   axis's cell size; theta_e = max(theta - theta_cp, 0), its gradient taken on the faces with
   the wall rule of the stress), an explicit diffusion of the excess alone with D = C h^2 / dt,
   C = 1/8 below the 3-D stability bound 1/6: it moves parcels only out of over-packed cells,
   down the excess, for any dt; velocities (and so the drag exchanged) are untouched.
5b. With ``packing = "implicit"`` steps 2 and 6 give way to an implicit packing acceleration
   (the scheme of OpenFOAM's implicit packing model, with the drag-limited mobility of these
   parcels in place of its dt). The parcels are pushed over dt without packing, on copies;
   theta* of where they arrive is relaxed by one backward-Euler step of
   ``d theta / dt = div(D grad theta)``, ``D = mu sigma'(theta) / rho_p`` (m^2/s), with
   mu = tau (1 - phi_1(dt / tau)) the displacement per unit force and mass over the step (tau for
   parcels whose drag relaxes them within the step, dt / 2 without drag); the face velocity
   ``u_c = -D d theta / dn / theta`` there, divided by mu, is each parcel's packing acceleration
   a_c. Up to what cancels the parcel's other accelerations (weight, pressure-gradient force) it
   is a force, added to the push of step 5 and felt by the fluid through the drag (the
   simulation gives it to the coupling, :meth:`MPPIC.packing_acceleration`): a bed that carries
   its weight passes none of it to the fluid, with no parcel held. The rest relaxes over-packing
   and moves positions only, by (a_c - felt) mu dt, as the projection of step 6 does (as a
   velocity it gave single steps of the section's forming bed a mean upward velocity of up to
   +33 um/s). It is the explicit stress's diffusion with the step taken implicitly: stable for
   any dt; at rest where the stress carries the weight, ``grad sigma = theta (rho_p - rho_f) g``;
   and a packed patch spreads down its gradient instead of only stopping the parcels that reach it.
7. Wall bounces (as ``"none"``, in the pass of 3-6) and periodic wrapping.
8. With ``rigid_packing`` below 1, the parcels of cells at or above it are a rigid skeleton: they
   end the step where they started, at rest, and feel the drag of a parcel at rest there (the
   fluid coupling holds them at rest too, :mod:`dpm.coupling`).
"""
from __future__ import annotations

import numba
import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numba import prange

from dpm import kernels
from dpm.collisions import CollisionModel, CollisionModelError, ParticleForcing
from dpm.particles import FLAG_HELD
from dpm.walls import reflect, reflect_one

_JIT = dict(cache=True, error_model="numpy")
_JIT_GRID = dict(cache=True, error_model="numpy", parallel=True, fastmath=True)
#: C of the projection out of over-packed cells, dx = -C h^2 grad(theta_excess) / theta per step:
#: an explicit diffusion of the excess with D = C h^2 / dt, below the 3-D stability bound 1/6
PROJECTION = 0.125
_HELD_BITS = FLAG_HELD | FLAG_HELD << 1 | FLAG_HELD << 2
_SMALL = 1e-6   # the smallest theta_cp - theta in the collision time, and the smallest theta divided by


@numba.njit(parallel=True, **_JIT)
def parcel_moments(v, d, rho, weight, q):
    """What each parcel deposits (n, 6): volume (m^3), mass (kg), momentum (kg m/s), m |v|^2 (J x 2)."""
    for p in prange(v.shape[0]):
        volume = np.pi / 6.0 * d[p] * d[p] * d[p] * weight[p]
        mass = rho[p] * volume
        q[p, 0], q[p, 1] = volume, mass
        q[p, 2], q[p, 3], q[p, 4] = mass * v[p, 0], mass * v[p, 1], mass * v[p, 2]
        q[p, 5] = mass * (v[p, 0] * v[p, 0] + v[p, 1] * v[p, 1] + v[p, 2] * v[p, 2])


@numba.njit(**_JIT_GRID)
def cell_state(moments, cell_volume, p_s, beta, theta_cp, eps, state, stress):
    """From the deposited moments (volume, mass, momentum (3), m |v|^2) per cell, the gathered
    fields ``state`` = (theta, u_bar (3), u'^2) and ``stress`` = (the packing stress sigma (Pa),
    the excess solid fraction max(theta - theta_cp, 0)); ``moments`` is left zero for the next
    deposit (no separate clearing pass). Returns the number of over-packed cells (theta >
    theta_cp). An integer ``beta`` is raised by multiplication (there is no vector pow here: a pow
    call costs ~20 ns a cell, DESIGN.md section 5)."""
    nx, ny, nz = stress.shape[:3]
    whole = beta == np.floor(beta)
    over = 0
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                theta = moments[i, j, k, 0] / cell_volume
                mass = moments[i, j, k, 1]
                inv_m = 1.0 / mass if mass > 0.0 else 0.0
                u0, u1, u2 = moments[i, j, k, 2] * inv_m, moments[i, j, k, 3] * inv_m, moments[i, j, k, 4] * inv_m
                state[i, j, k, 0] = theta
                state[i, j, k, 1], state[i, j, k, 2], state[i, j, k, 3] = u0, u1, u2
                state[i, j, k, 4] = max(moments[i, j, k, 5] * inv_m - (u0 * u0 + u1 * u1 + u2 * u2), 0.0)
                for m in range(6):
                    moments[i, j, k, m] = 0.0
                # eps (1 - theta_cp) beyond close packing: sigma keeps growing with theta (eps (1 - theta)
                # would turn it negative past theta = 1, which point parcels piled on a wall can reach)
                stress[i, j, k, 0] = p_s * _power(theta, beta, whole) / max(theta_cp - theta,
                                                                         eps * (1.0 - min(theta, theta_cp)))
                stress[i, j, k, 1] = max(theta - theta_cp, 0.0)
                over += theta > theta_cp
    return over


@numba.njit(inline="always", **_JIT)
def _power(theta, beta, whole):
    """theta ** beta; by repeated multiplication when ``whole`` (beta an integer)."""
    if not whole:
        return theta ** beta
    out = 1.0
    for _ in range(int(beta)):
        out *= theta
    return out


@numba.njit(**_JIT_GRID)
def packing_force_on_faces(stress, state, spacing, periodic, fu, fv, fw):
    """-grad(f) / theta on the faces for the fields f of ``stress`` (:func:`cell_state`): the
    packing force (Pa/m) and, if the face stacks ``fu, fv, fw`` have two components, the
    projection gradient (1/m); zero where the face holds (almost) no particles.
    ``state[..., 0]`` is theta. One parallel pass over the x-rows of cells, each writing its
    x-faces, y-faces and z-faces with selects, not jumps, in the innermost loop (2x faster),
    the two cells of every face found once per row, column or face index (:func:`_face_cells`).

    On a wall face (non-periodic boundary) the wall carries the bed: the value of the first
    interior face is continued onto it where it points away from the wall, so that the parcels
    between the wall and the first cell centre are held by the stress like those above them (a
    zero there left them held by the wall bounce alone, piling up in the wall cell far beyond
    close packing); a force towards the wall is zero (none acts through a wall)."""
    nx, ny, nz = stress.shape[:3]
    hx, hy, hz = spacing[0], spacing[1], spacing[2]
    for face in prange(nx + 1):
        i = np.int64(face)       # a signed index, so that i - 1 stays an integer
        for m in range(fu.shape[3]):
            lo, hi, wall, away, live = _face_cells(i, nx, periodic[0])
            for j in range(ny):
                for k in range(nz):
                    fu[i, j, k, m] = _face_value(stress[lo, j, k, m], stress[hi, j, k, m], state[lo, j, k, 0],
                                                 state[hi, j, k, 0], hx, wall, away, live)
            if i < nx:
                for j in range(ny + 1):
                    lo, hi, wall, away, live = _face_cells(np.int64(j), ny, periodic[1])
                    for k in range(nz):
                        fv[i, j, k, m] = _face_value(stress[i, lo, k, m], stress[i, hi, k, m], state[i, lo, k, 0],
                                                     state[i, hi, k, 0], hy, wall, away, live)
                for j in range(ny):
                    for k in range(nz + 1):
                        lo, hi, wall, away, live = _face_cells(np.int64(k), nz, periodic[2])
                        fw[i, j, k, m] = _face_value(stress[i, j, lo, m], stress[i, j, hi, m], state[i, j, lo, 0],
                                                     state[i, j, hi, 0], hz, wall, away, live)


@numba.njit(inline="always", **_JIT)
def _face_cells(f, n, periodic):
    """Face ``f`` of ``n`` cells along one axis: the cells below and above the face whose gradient
    is used (on a wall, the first interior face's), whether it is a wall face, the direction away
    from that wall, and whether it has a gradient at all (not a wall face of a one-cell axis)."""
    wall = not periodic and (f == 0 or f == n)
    inner = f if not wall else (1 if f == 0 else n - 1)
    lo = (inner - 1) % n if periodic else inner - 1
    hi = inner % n if periodic else inner
    return lo, hi, wall, 1.0 if f == 0 else -1.0, n > 1 or not wall


@numba.njit(inline="always", **_JIT)
def _face_value(s_lo, s_hi, t_lo, t_hi, h, wall, away, live):
    """-(s_hi - s_lo) / (h theta_face) of :func:`packing_force_on_faces` on one face, zero for
    theta_face <= _SMALL and, on a wall face, for a value towards the wall."""
    t_face = 0.5 * (t_lo + t_hi)
    value = -(s_hi - s_lo) / (h * max(t_face, _SMALL))      # without a branch: selected below
    value = value if (live and t_face > _SMALL) else 0.0
    return 0.0 if (wall and value * away < 0.0) else value


@numba.njit(inline="always", **_JIT)
def _limited_packing(force, inv_rho, v, uf, inv_tau, accel_ext, step, inv_step, decay, restitution):
    """One component of a_pack = force / rho_p (``inv_rho`` = 1 / rho_p), limited so that the
    velocity change it causes over the step, dv = a step (step = dt phi1(dt / tau), ``inv_step``
    its inverse), is minmod(dv, -(1 + e) v_0), v_0 the velocity the push would give without it
    (module docstring, step 2; ``decay`` = e^(-dt / tau), :func:`dpm.kernels.relaxed_velocity`).
    Returns a_pack (m/s^2) and how it was limited: 0 not at all, 1 dropped (it pushed along the
    motion), 2 capped (the parcel is held: it ends the step at -e v_0). Selects, not jumps: which
    case applies follows the random sign of v_0, so a jump is mispredicted about every other parcel."""
    a = force * inv_rho
    v0 = kernels.relaxed_velocity(v, uf * inv_tau + accel_ext, decay, step)
    bound = -(1.0 + restitution) * v0     # the largest change allowed: stop, or bounce e v0
    dv = a * step
    stop = dv * bound <= 0.0              # along the motion: stopped
    cap = abs(dv) > abs(bound)            # against it, beyond the bound: capped at it
    how = 1 if (stop & (a != 0.0)) else (2 if cap else 0)
    return 0.0 if stop else (bound * inv_step if cap else a), how


@numba.njit(**_JIT)
def _hash_uniform(seed, ident, step, k):
    """A uniform number in [0, 1) from (seed, id, step, k): splitmix64 of their combination."""
    z = (np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(ident) * np.uint64(0xBF58476D1CE4E5B9)
         + np.uint64(step) * np.uint64(0x94D049BB133111EB) + np.uint64(k))
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(inline="always", **_JIT)
def _damp_and_isotropise(v, p, d, ident, theta, u_bar, variance, theta_cp, a_coef, dt, isotropy, seed, step):
    """Collision damping towards ``u_bar`` (3-tuple, m/s) and stochastic return to isotropy of
    parcel p, in place (steps 3-4); ``theta`` and ``variance`` (u'^2, m^2/s^2) at the parcel."""
    u_rms = np.sqrt(max(variance, 0.0))
    # x = dt / tau_D = top / bottom, and keep = x / (x + 2) = top / (top + 2 bottom): one division
    # on every parcel's path instead of two, x itself only where a turn is possible
    top = dt * a_coef * 6.0 * theta * u_rms * theta_cp
    bottom = d * max(theta_cp - theta, _SMALL)
    keep = top / (top + 2.0 * bottom)
    for c in range(3):
        v[p, c] += (u_bar[c] - v[p, c]) * keep
    # turn with probability 1 - e^-x <= x: a number u >= x needs no expm1 call (for x > 1e-10 the
    # rounded -expm1(-x) stays below x, so the outcome is the same as comparing with it)
    u = _hash_uniform(seed, ident, step, 0) if isotropy else 1.0
    if isotropy and (u * bottom < top or top <= 1e-10 * bottom) and u < -np.expm1(-top / bottom):
        f0 = v[p, 0] - u_bar[0]
        f1 = v[p, 1] - u_bar[1]
        f2 = v[p, 2] - u_bar[2]
        size = np.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
        z = 2.0 * _hash_uniform(seed, ident, step, 1) - 1.0
        angle = 2.0 * np.pi * _hash_uniform(seed, ident, step, 2)
        r = np.sqrt(max(1.0 - z * z, 0.0))
        v[p, 0] = u_bar[0] + size * r * np.cos(angle)
        v[p, 1] = u_bar[1] + size * r * np.sin(angle)
        v[p, 2] = u_bar[2] + size * z


@numba.njit(parallel=True, **_JIT)
def update_parcels(x, v, d, rho, ids, q, state, fu, fv, fw, origin, spacing, shape, periodic, uf, inv_tau, accel_ext,
                   theta_cp, a_coef, dt, isotropy, seed, step, restitution, walls, near_wall, wall_restitution, limited,
                   drag, flags):
    """Steps 3-7 but the wrapping for every parcel in one pass: the cell state and the face
    fields interpolated to the parcel, damping and isotropy, the limited packing acceleration,
    the exact drag push (:func:`dpm.kernels.push_one`), the projection out of over-packed cells
    and the bounce off ``walls`` (:func:`dpm.walls.reflect_one`), in place; the mean drag force
    over the step into ``drag`` (n, 3), N. The walls are tested for a parcel that starts in a
    cell of ``near_wall`` (:meth:`dpm.walls.Walls.near_cells`), outside the grid, or moves a cell
    or more along some axis, and skipped for the others (none of which can reach a wall).
    ``q`` holds what each parcel deposited (:func:`parcel_moments`; its mass is ``q[:, 1]``),
    ``state`` the cell fields of :func:`cell_state` and ``fu, fv, fw`` what
    :func:`packing_force_on_faces` put on the faces: the packing force per unit volume (Pa/m)
    and (only given if some cell is over-packed) the projection gradient (1/m); they are
    interpolated as :func:`dpm.kernels.gather` does, in this pass rather than through per-parcel
    arrays written by a gather pass and read back here. Counts the parcels whose packing force
    was limited in ``limited[0]``, and marks in ``flags`` the components it held (FLAG_HELD << c):
    the fluid solve of the next step takes their drag as that of a parcel at rest there."""
    project = fu.shape[3] > 1
    count = 0
    ix, iy, iz = 1.0 / spacing[0], 1.0 / spacing[1], 1.0 / spacing[2]
    inv_dt = 1.0 / dt
    for p in prange(x.shape[0]):
        start = (x[p, 0], x[p, 1], x[p, 2])
        cx0, cx1, cfx, ux0, ux1, ufx = kernels._axis_nodes(x[p, 0], origin[0], ix, shape[0], periodic[0])
        cy0, cy1, cfy, uy0, uy1, ufy = kernels._axis_nodes(x[p, 1], origin[1], iy, shape[1], periodic[1])
        cz0, cz1, cfz, uz0, uz1, ufz = kernels._axis_nodes(x[p, 2], origin[2], iz, shape[2], periodic[2])
        cell = (cx0, cx1, cy0, cy1, cz0, cz1, kernels._corner_weights(cfx, cfy, cfz, 1.0))
        u_bar = (kernels._weighted(state, 1, *cell), kernels._weighted(state, 2, *cell),
                 kernels._weighted(state, 3, *cell))
        _damp_and_isotropise(v, p, d[p], ids[p], kernels._weighted(state, 0, *cell), u_bar,
                             kernels._weighted(state, 4, *cell), theta_cp, a_coef, dt, isotropy, seed, step)
        x_faces = (ux0, ux1, ufx, cy0, cy1, cfy, cz0, cz1, cfz)
        y_faces = (cx0, cx1, cfx, uy0, uy1, ufy, cz0, cz1, cfz)
        z_faces = (cx0, cx1, cfx, cy0, cy1, cfy, uz0, uz1, ufz)
        force = (kernels._trilinear(fu, 0, *x_faces), kernels._trilinear(fv, 0, *y_faces),
                 kernels._trilinear(fw, 0, *z_faces))
        phi1, phi2, decay = kernels._exponential_factors(dt * inv_tau[p])
        inv_rho, inv_step = 1.0 / rho[p], 1.0 / (dt * phi1)    # one division each for the three components
        hit = 0
        held = flags[p] & ~_HELD_BITS
        for c in range(3):
            a, how = _limited_packing(force[c], inv_rho, v[p, c], uf[p, c], inv_tau[p], accel_ext[p, c],
                                      dt * phi1, inv_step, decay, restitution)
            hit = max(hit, min(how, 1))
            held |= FLAG_HELD << c if how == 2 else 0
            drag[p, c] = q[p, 1] * kernels.push_one(x, v, p, c, uf[p, c], inv_tau[p], accel_ext[p, c] + a, phi1,
                                                    phi2, decay, dt, inv_dt, True)
        if project:
            x[p, 0] += PROJECTION * spacing[0] * spacing[0] * kernels._trilinear(fu, 1, *x_faces)
            x[p, 1] += PROJECTION * spacing[1] * spacing[1] * kernels._trilinear(fv, 1, *y_faces)
            x[p, 2] += PROJECTION * spacing[2] * spacing[2] * kernels._trilinear(fw, 1, *z_faces)
        # the face stencil's lower node is the parcel's cell; upper = lower only outside the grid
        outside = ux0 == ux1 or uy0 == uy1 or uz0 == uz1
        far = (abs(x[p, 0] - start[0]) >= spacing[0] or abs(x[p, 1] - start[1]) >= spacing[1]
               or abs(x[p, 2] - start[2]) >= spacing[2])
        if outside or far or near_wall[ux0, uy0, uz0]:
            reflect_one(walls, x, v, p, 0.5 * d[p], wall_restitution)
        flags[p] = held
        count += hit
    limited[0] += count


@numba.njit(parallel=True, **_JIT)
def predict_holds(x, v, rho, fu, fv, fw, origin, spacing, shape, periodic, uf, inv_tau, accel_ext, dt, restitution,
                  held):
    """``held`` (n, 3): the components the packing limiter of :func:`update_parcels` would cap
    under the forcing (uf, inv_tau, accel_ext), from the packing force on the faces ``fu, fv, fw``.
    Damping and isotropy, which act first in the step, are left out: a parcel with dt >> tau ends
    the step near its terminal velocity whatever it started with."""
    ix, iy, iz = 1.0 / spacing[0], 1.0 / spacing[1], 1.0 / spacing[2]
    for p in prange(x.shape[0]):
        cx0, cx1, cfx, ux0, ux1, ufx = kernels._axis_nodes(x[p, 0], origin[0], ix, shape[0], periodic[0])
        cy0, cy1, cfy, uy0, uy1, ufy = kernels._axis_nodes(x[p, 1], origin[1], iy, shape[1], periodic[1])
        cz0, cz1, cfz, uz0, uz1, ufz = kernels._axis_nodes(x[p, 2], origin[2], iz, shape[2], periodic[2])
        force = (kernels._trilinear(fu, 0, ux0, ux1, ufx, cy0, cy1, cfy, cz0, cz1, cfz),
                 kernels._trilinear(fv, 0, cx0, cx1, cfx, uy0, uy1, ufy, cz0, cz1, cfz),
                 kernels._trilinear(fw, 0, cx0, cx1, cfx, cy0, cy1, cfy, uz0, uz1, ufz))
        phi1, phi2, decay = kernels._exponential_factors(dt * inv_tau[p])
        for c in range(3):
            a, how = _limited_packing(force[c], 1.0 / rho[p], v[p, c], uf[p, c], inv_tau[p], accel_ext[p, c],
                                      dt * phi1, 1.0 / (dt * phi1), decay, restitution)
            held[p, c] = how == 2


def packing_stress(theta, p_s, beta, theta_cp, eps):
    """The Harris-Crighton stress sigma of :func:`cell_state` and d sigma / d theta (Pa), per cell,
    with its floored denominator: eps (1 - theta) below close packing, eps (1 - theta_cp) at and above."""
    gap, floor = theta_cp - theta, eps * (1.0 - np.minimum(theta, theta_cp))
    den = np.maximum(gap, floor)
    sigma = p_s * theta ** beta / den
    dden = np.where(gap > floor, -1.0, np.where(theta < theta_cp, -eps, 0.0))    # d den / d theta
    return sigma, sigma * (beta / np.maximum(theta, _SMALL) - dden / den)


#: the largest n kd^2 (cells x half-bandwidth^2) solved as a band; beyond it (a long periodic axis wraps
#: the band round, a wide cross-section makes it broad) the sparse LU is cheaper
_BAND_WORK = 3e8


def _solve_spd(rows, cols, vals, rhs):
    """Solve the symmetric positive definite system given as COO triplets (duplicates summed):
    by banded Cholesky (LAPACK pbsv) if its band is narrow, as on a channel of 2000 x 4 x 10
    cells (half-bandwidth 40: ~20x faster than SuperLU's 1.2 s there), else by sparse LU."""
    n = rhs.size
    keep = vals != 0.0        # the wrap-round entries of a wall axis, and the faces of empty cells, are zero
    rows, cols, vals = rows[keep], cols[keep], vals[keep]
    kd = int(np.abs(rows - cols).max()) if rows.size else 0
    if n * kd * kd <= _BAND_WORK:
        upper = cols >= rows
        band = np.zeros((kd + 1, n))
        np.add.at(band, (kd + rows[upper] - cols[upper], cols[upper]), vals[upper])
        return sla.solveh_banded(band, rhs, check_finite=False)
    return spla.spsolve(sp.csc_matrix((vals, (rows, cols)), shape=(n, n)), rhs)


def implicit_packing_velocity(theta, sigma, slope, mobility, grid, dt):
    """Step 5b of ``packing = "implicit"`` on the grid: theta after the step's motion (cells),
    relaxed by one backward-Euler step of ``d theta / dt = div(D grad theta)``, and the packing
    velocity on the faces, ``u_c = -D_face d theta_new / dn / theta_face`` (m/s), that carries the
    parcels there (on a wall face, the first interior face's where it points away from the wall).
    On a face D = m (sigma_hi - sigma_lo) / (theta_hi - theta_lo): the secant of the stress
    ``sigma`` (Pa) between the two cells (``slope``, d sigma / d theta, where they are equal), so
    that at rest the flux is the explicit force's stress difference exactly, times the particles'
    mobility ``m`` = mu / rho_p (m^3 s / kg per cell) weighted by their theta; zero through a wall.
    Conservative: the new theta sums to the old to round-off.

    Returns
    -------
    theta_new : (nx, ny, nz)
    faces : three (face shape + (1,)) arrays, m/s
    """
    shape = grid.shape
    n = theta.size
    index = np.arange(n).reshape(shape)
    rows, cols, vals = [np.arange(n)], [np.arange(n)], [np.ones(n)]
    coefficients = []
    for a in range(3):
        if shape[a] == 1 and not grid.periodic[a]:
            coefficients.append(None)
            continue
        hi = np.roll(index, -1, axis=a)
        up = [np.roll(f, -1, axis=a) for f in (theta, sigma, slope, mobility)]   # the cell i + 1 of face i + 1/2
        jump = up[0] - theta
        secant = np.where(np.abs(jump) > 1e-9, (up[1] - sigma) / np.where(np.abs(jump) > 1e-9, jump, 1.0),
                          0.5 * (slope + up[2]))
        weights = np.maximum(theta + up[0], _SMALL)
        d_face = (theta * mobility + up[0] * up[3]) / weights * secant
        if not grid.periodic[a]:       # the last cell's upper face is a wall
            last = [slice(None)] * 3
            last[a] = -1
            d_face[tuple(last)] = 0.0
        c = dt * d_face / grid.spacing[a] ** 2
        coefficients.append(d_face)
        lo, up, c = index.ravel(), hi.ravel(), c.ravel()
        rows += [lo, up, lo, up]
        cols += [lo, up, up, lo]
        vals += [c, c, -c, -c]
    theta_new = _solve_spd(np.concatenate(rows), np.concatenate(cols), np.concatenate(vals), theta.ravel())
    theta_new = theta_new.reshape(shape)
    faces = []
    for a in range(3):
        face = np.zeros(kernels.face_shape(grid, a) + (1,))
        if coefficients[a] is not None:
            up = np.roll(theta_new, -1, axis=a)
            mean = np.maximum(0.5 * (theta_new + up), _SMALL)
            u = -coefficients[a] * (up - theta_new) / (grid.spacing[a] * mean)     # on face i + 1/2
            inner = [slice(None)] * 3
            inner[a] = slice(1, shape[a] + 1)
            face[tuple(inner) + (0,)] = u
            if grid.periodic[a]:       # face 0 is face n
                first, last = [slice(None)] * 3, [slice(None)] * 3
                first[a], last[a] = 0, shape[a]
                face[tuple(first) + (0,)] = face[tuple(last) + (0,)]
            else:    # a wall face takes the first interior face's value where it points away from the wall,
                # as the limited force does (packing_force_on_faces): the parcels between the wall and the
                # first cell centre are then carried like those above them, not left to sink onto the wall
                ends = [[slice(None)] * 3 for _ in range(4)]
                for e, f in zip(ends, (0, 1, shape[a], shape[a] - 1)):
                    e[a] = f
                lower, first, upper, second = (tuple(e) + (0,) for e in ends)
                face[lower] = np.maximum(face[first], 0.0) if shape[a] > 1 else 0.0
                face[upper] = np.minimum(face[second], 0.0) if shape[a] > 1 else 0.0
        faces.append(face)
    return theta_new, faces


class MPPIC(CollisionModel):
    """MP-PIC collisions through the grid (see the module docstring).

    Parameters
    ----------
    walls : Walls
        Walls the parcels bounce off.
    packing_pressure : float, Pa
        P_s of the Harris-Crighton stress (> 0).
    packing_exponent : float
        beta, in [2, 5] (Snider 2001 uses 2-5).
    close_packing : float
        theta_cp, the solid fraction where the stress diverges, in (0.3, 0.74].
    stress_floor : float
        eps bounding the stress denominator at eps (1 - theta), in (0, 0.1].
    restitution : float
        e of the collision time scale, in [0, 1].
    isotropy : bool
        Whether to apply the stochastic return to isotropy.
    packing_restitution : float
        e_p of the packing-force limiter, in [0, 1]: how far the packing stress may reverse a
        parcel's motion. 0 (default): it only stops it, as befits
        the viscous suspensions here (Stokes numbers far below the ~10 under which lubrication
        leaves no rebound, Joseph et al. 2001).
    wall_restitution : float
        Normal rebound at walls, in [0, 1].
    seed : int
        Seed of the isotropy model's random numbers (>= 0).
    rigid_packing : float
        Solid fraction at or above which a cell's parcels are a rigid skeleton, in (0.3, 1]: held at
        rest in every component, their packing force unused (1: never). Random loose packing by
        sedimentation, 0.55 (Jerkins et al. 2008), is where a sphere packing starts to carry load
        through its contacts. Below it the parcels' packing forces reach the fluid through the drag;
        in a bed near close packing they (up to 40 g') drove the fluid around a channel bed and a
        bed under upflow (NOTES.md, session 12).
    packing : {"limited", "implicit"}
        How the packing stress acts (module docstring): ``"limited"`` (default), the explicit force
        of step 2 with its limiter and the projection of step 6; ``"implicit"``, the backward-Euler
        packing acceleration of step 5b in their place, which also spreads a packed patch.
    """

    name = "mppic"
    holds_parcels = True

    def __init__(self, walls=None, packing_pressure=1.0, packing_exponent=3.0, close_packing=0.6,
                 stress_floor=1e-7, restitution=0.9, isotropy=True, packing_restitution=0.0, wall_restitution=0.0,
                 seed=0, rigid_packing=1.0, packing="limited"):
        super().__init__(walls, wall_restitution)
        checks = (("packing_pressure", packing_pressure, packing_pressure > 0, "> 0 Pa"),
                  ("packing_exponent", packing_exponent, 2 <= packing_exponent <= 5, "in [2, 5]"),
                  ("close_packing", close_packing, 0.3 < close_packing <= 0.74, "in (0.3, 0.74]"),
                  ("stress_floor", stress_floor, 0 < stress_floor <= 0.1, "in (0, 0.1]"),
                  ("restitution", restitution, 0 <= restitution <= 1, "in [0, 1]"),
                  ("packing_restitution", packing_restitution, 0 <= packing_restitution <= 1, "in [0, 1]"),
                  ("seed", seed, isinstance(seed, (int, np.integer)) and seed >= 0, "an integer >= 0"),
                  ("rigid_packing", rigid_packing, 0.3 < rigid_packing <= 1, "in (0.3, 1]"),
                  ("packing", packing, packing in ("limited", "implicit"), '"limited" or "implicit"'))
        for name, value, ok, valid in checks:
            if not ok:
                raise CollisionModelError(f"mppic: {name} must be {valid}, got {value!r}")
        self.packing_pressure, self.packing_exponent = float(packing_pressure), float(packing_exponent)
        self.close_packing, self.stress_floor = float(close_packing), float(stress_floor)
        self.a_coef = 8.0 * np.sqrt(2.0) / (5.0 * np.pi) * 0.25 * (3.0 - restitution) * (1.0 + restitution)
        self.isotropy, self.packing_restitution, self.seed = bool(isotropy), float(packing_restitution), int(seed)
        self.rigid_packing, self.implicit = float(rigid_packing), packing == "implicit"
        self.packing_accelerates = self.implicit
        self.step = 0
        #: parcel-steps at which the packing force was limited
        self.limited = np.zeros(1, np.int64)
        #: (step, felt a_c, shift) of :meth:`packing_acceleration` (``packing = "implicit"``)
        self._acceleration = None
        #: (key, fields) of :meth:`_packing_fields` for the step
        self._fields = None
        #: theta of every cell in the last step (a view of a work array: valid until the next step)
        self.theta = None
        self._work_key, self._work = None, None
        self._near_key, self._near = None, None

    def state_arrays(self) -> dict:
        return {"step": np.array(self.step), "limited": self.limited.copy()}   # the step seeds the isotropy

    def restore(self, arrays: dict) -> None:
        self.step, self.limited = int(arrays["step"]), np.array(arrays["limited"], np.int64)

    def advance(self, particles, grid, forcing, dt: float) -> np.ndarray:
        with kernels.threads_for(particles.n):
            return self._advance(particles, grid, forcing, dt)

    def predict_held(self, particles, grid, forcing, dt: float) -> np.ndarray:
        """(n, 3) bool: the components the packing limiter would hold this step under ``forcing``
        (the last step's fluid, before the fluid solve; :func:`predict_holds`)."""
        held = np.zeros((particles.n, 3), np.bool_)
        with kernels.threads_for(particles.n):
            b, state, faces, rigid = self._packing_fields(particles, grid)
            if not self.implicit:     # the implicit packing has no limiter: only its rigid skeleton is held
                predict_holds(particles.x, particles.v, particles.rho, *faces, *grid.as_arrays(), forcing.uf,
                              forcing.inv_tau, forcing.accel, dt, self.packing_restitution, held)
        held |= rigid[:, None]
        return held

    def _rigid(self, x, grid, theta) -> np.ndarray:
        """(n,) bool: the parcels whose cell is at or above ``rigid_packing``."""
        if self.rigid_packing >= 1.0:
            return np.zeros(x.shape[0], bool)
        cell = np.clip(((x - np.asarray(grid.origin)) / np.asarray(grid.spacing)).astype(np.int64), 0,
                       np.asarray(grid.shape) - 1)
        return theta[cell[:, 0], cell[:, 1], cell[:, 2]] >= self.rigid_packing

    def _packing_fields(self, particles, grid):
        """Steps 1-2 (module docstring): the step's work arrays, the cell state, the face fields and
        the rigid mask. Made once a step: :meth:`predict_held` and :meth:`advance` see the same
        parcels (the fluid solve between them moves none; a reorder, injection or removal changes
        the particles' epoch)."""
        key = (self.step, particles.epoch, particles.n, grid.shape)
        if self._fields is not None and self._fields[0] == key:
            return self._fields[1]
        b = self._buffers(particles.n, grid)
        plan = kernels.DepositionPlan(grid, particles.x)
        parcel_moments(particles.v, particles.d, particles.rho, particles.weight, b["q"])
        plan.scatter(grid, b["moments"], b["q"])     # zero: cell_state clears it after reading
        state, stress = b["state"], b["stress"]
        over_packed = cell_state(b["moments"], grid.cell_volume, self.packing_pressure, self.packing_exponent,
                                 self.close_packing, self.stress_floor, state, stress)
        if self.implicit:     # no explicit force: zero faces (step 5b acts in the push)
            faces = b["zero_faces"]
        else:    # the projection only where some cell is over-packed (its interpolation costs as much as the force's)
            faces = b["faces"][2 if over_packed else 1]
            packing_force_on_faces(stress, state, grid.as_arrays()[1], grid.as_arrays()[3], *faces)
        self._fields = (key, (b, state, faces, self._rigid(particles.x, grid, state[..., 0])))
        return self._fields[1]

    def _advance(self, particles, grid, forcing, dt):
        n = particles.n
        x = particles.x
        origin, spacing, shape, periodic = grid.as_arrays()
        if self.implicit:
            if self._acceleration is None or self._acceleration[0] != self.step or len(self._acceleration[1]) != n:
                self.packing_acceleration(particles, grid, forcing, dt)
            felt, shift = self._acceleration[1:]
            forcing = ParticleForcing(forcing.uf, forcing.inv_tau, forcing.accel + felt)
        b, state, faces, rigid = self._packing_fields(particles, grid)
        self.theta = state[..., 0]
        start = x[rigid]
        drag = np.empty((n, 3))
        update_parcels(x, particles.v, particles.d, particles.rho, particles.ids, b["q"], state, *faces, origin,
                       spacing, shape, periodic, forcing.uf, forcing.inv_tau, forcing.accel, self.close_packing,
                       self.a_coef, dt, self.isotropy, self.seed, self.step, self.packing_restitution,
                       self.walls.packed, self._near_wall(grid, particles), self.wall_restitution, self.limited,
                       drag, particles.flags)
        if self.implicit:    # the rest of the packing displacement moves positions only, as the projection does
            x += shift
            reflect(self.walls.packed, x, particles.v, 0.5 * particles.d, self.wall_restitution)
        if rigid.any():      # the skeleton stays where it is, at rest, and feels the drag of a parcel at rest
            x[rigid], particles.v[rigid] = start, 0.0
            particles.flags[rigid] |= _HELD_BITS
            drag[rigid] = (b["q"][rigid, 1] * forcing.inv_tau[rigid])[:, None] * forcing.uf[rigid]
        self.step += 1
        particles.wrap_periodic(grid)      # the rest of finish_step: the walls were done in the pass
        return drag

    def packing_acceleration(self, particles, grid, forcing, dt: float):
        """Step 5b (``packing = "implicit"``; None otherwise): the packing acceleration a_c of every
        parcel (n, 3), m/s^2, under ``forcing``. The parcels are pushed over dt without it (on
        copies, walls and periodic wrapping included); theta* of where they arrive is relaxed
        implicitly with the drag-limited diffusivity D = mu sigma'(theta) / rho_p; and a_c = u_c / mu
        would carry each parcel at the packing velocity u_c there. Returns (felt, shift), (n, 3)
        each: the part of a_c that the push applies as a force and the fluid feels, at most what
        cancels the parcel's other accelerations, and the rest, which :meth:`advance` applies as a
        displacement (module docstring, 5b). Kept for this step's :meth:`advance`; the simulation
        gives both to the fluid coupling (the force and the volume flux)."""
        if not self.implicit:
            return None
        x, v = particles.x.copy(), particles.v.copy()
        volume, mass = particles.parcel_volume, particles.parcel_mass
        with kernels.threads_for(particles.n):
            kernels.push(x, v, forcing.uf, forcing.inv_tau, forcing.accel, mass, dt, True, np.empty_like(x))
            reflect(self.walls.packed, x, v, 0.5 * particles.d, self.wall_restitution)
            kernels.wrap_periodic(x, *grid.as_arrays())
            r = dt * forcing.inv_tau
            # mu = tau (1 - phi_1(dt / tau)), the displacement per unit force and mass over the step: tau
            # where drag relaxes the parcel within the step, dt / 2 (ballistic) without drag
            mobility = np.where(r > 1e-12, (1.0 + np.expm1(-r) / np.maximum(r, 1e-300))
                                / np.maximum(forcing.inv_tau, 1e-300), 0.5 * dt)
            cells = np.zeros(grid.shape + (3,))
            kernels.DepositionPlan(grid, x).scatter(grid, cells, np.stack([volume, mass, mass * mobility], 1))
            theta = cells[..., 0] / grid.cell_volume
            filled = cells[..., 1] > 0.0
            # mu / rho_p of the cell's parcels, mass-weighted
            cell_mobility = np.where(filled, cells[..., 2] * cells[..., 0] / np.where(filled, cells[..., 1], 1.0) ** 2,
                                     0.0)
            sigma, slope = packing_stress(theta, self.packing_pressure, self.packing_exponent, self.close_packing,
                                          self.stress_floor)
            _, faces = implicit_packing_velocity(theta, sigma, slope, cell_mobility, grid, dt)
            u_c = kernels.interpolate_mac(grid, *(f[..., 0] for f in faces), x)
        full = u_c / mobility[:, None]
        # what the fluid feels: at most the support that cancels the parcel's other accelerations (its
        # weight and the pressure-gradient force); the rest relaxes over-packing and goes to no fluid
        felt = np.clip(full, np.minimum(-forcing.accel, 0.0), np.maximum(-forcing.accel, 0.0))
        # the rest, the displacement (full - felt) mu dt, moves the parcels without a velocity
        self._acceleration = (self.step, felt, (full - felt) * (mobility * dt)[:, None])
        return felt, full - felt

    def _near_wall(self, grid, particles) -> np.ndarray:
        """:meth:`dpm.walls.Walls.near_cells` for the largest parcel radius, kept while the grid
        stays and no larger parcel comes."""
        reach = 0.5 * float(particles.d.max()) if particles.n else 0.0
        key = (grid.shape, grid.origin, grid.spacing)
        if self._near_key is None or self._near_key[0] != key or self._near_key[1] < reach:
            self._near_key, self._near = (key, reach), self.walls.near_cells(grid, reach)
        return self._near

    def _buffers(self, n, grid) -> dict:
        """The step's work arrays, kept from step to step while the parcel count and grid stay."""
        key = (n, grid.shape)
        if self._work_key != key:
            self._work_key = key
            self._work = {"q": np.empty((n, 6)), "moments": np.zeros(grid.shape + (6,)),
                          "state": np.empty(grid.shape + (5,)), "stress": np.empty(grid.shape + (2,)),
                          "faces": {k: tuple(np.empty(kernels.face_shape(grid, a) + (k,)) for a in range(3))
                                    for k in (1, 2)},
                          "zero_faces": tuple(np.zeros(kernels.face_shape(grid, a) + (1,)) for a in range(3))}
        return self._work


MODEL = MPPIC
