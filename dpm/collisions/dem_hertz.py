"""``"dem_hertz"``: soft-sphere DEM with Hertz-Mindlin spring-dashpot contacts.

Contact law (Cundall & Strack 1979; Tsuji, Tanaka & Ishida 1992), for an overlap delta > 0 of
spheres with effective radius R* = R_i R_j / (R_i + R_j) and mass m* = m_i m_j / (m_i + m_j)
(R* = R_i, m* = m_i against a wall, walls being taken as locally flat):

    normal      F_n = k_n delta + eta_n d(delta)/dt  (clipped at 0: contacts never pull),
                k_n = 4/3 E* sqrt(R* delta)          (Hertz),
                eta_n = alpha(e) sqrt(m* k_n)        (Tsuji: a restitution e independent of speed)
    tangential  F_t = -k_t xi - eta_t w_t,  |F_t| <= mu F_n  (Mindlin's no-slip stiffness with
                k_t = 8 G* sqrt(R* delta), eta_t = alpha(e) sqrt(m* k_t),  Coulomb's limit)

with 1/E* = (1 - nu_i^2)/E_i + (1 - nu_j^2)/E_j, 1/G* = 2(2 - nu_i)(1 + nu_i)/E_i + (same for j),
xi the tangential spring (the integral of the tangential slip velocity w_t over the contact, kept
in the tangent plane and cut back to the Coulomb limit while sliding). alpha(e) is not the usual
fitted formula: it is found once by solving the dimensionless damped Hertz contact
s'' = -max(0, s^3/2 + alpha s^1/4 s'), s(0) = 0, s'(0) = 1, for the rebound speed e.

Integration: symplectic Euler sub-steps inside each fluid step (contact forces at the start of a
sub-step, then :func:`dpm.kernels.push`, which integrates the drag exactly). The sub-step is the
largest stable step -- the smaller of ``rayleigh_fraction`` times the Rayleigh time
pi R sqrt(rho/G) / (0.1631 nu + 0.8766) and the Hertz contact time
t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5) at the scene's ``impact_velocity`` v over
``steps_per_contact`` -- or the scene's own ``dt``, which is rejected if it is larger.

Multi-rate stepping (``multirate = true``): at the start of each fluid step of length dt every
sphere gets a speed bound V_i over the step. Without contacts its velocity is the exponential
push's v(t) = e^(-t/tau) v_0 + (1 - e^(-t/tau)) v_inf, v_inf = u_f + tau a, a convex combination,
so that |v(t)| <= V_i = max(|v_0|, |v_inf|) (|v_0| + |a| dt without drag) and it moves at most
dt V_i. With the budget s = max(``MARGIN`` dt max_i V_i, the Verlet skin), a sphere is *free* when
no other sphere is within 2 s of touching it and no wall within s; the rest are *active*. Free
spheres take the whole fluid step in one exact push (:func:`dpm.kernels.push`, h = dt, exact
position); the active ones are sub-stepped among themselves with their own Verlet list. A free
sphere moves less than s / ``MARGIN``, so it cannot touch a free sphere or a wall during the step,
and it cannot touch an active sphere as long as no active sphere moves more than s from its start,
which contacts could break: that is checked at every rebuild of the active list (between two
rebuilds no sphere moves more than half the skin from the last one), and if some active sphere
has gone further the step is done again single-rate (``stats["fallbacks"]``). As a last guard a
free sphere that ends the step touching anything raises :class:`MultirateError`. The active
spheres' sub-step is the smallest of: ``rayleigh_fraction`` Rayleigh times; the shortest Hertz
contact time at the closing speed bounds V_i + V_j of the pairs within reach (V_i for a wall)
over ``steps_per_contact``; the period 2 pi sqrt(m* / k_n) of the stiffest current contact over
``steps_per_contact`` (resolved, and far inside symplectic Euler's stability limit h < 2 / omega).
It is decided afresh each fluid step from the state at its start, which a checkpoint holds.

Sleep (``sleep = true``, multi-rate only): a sphere resting in a bed is frozen. After a fluid step
an awake sphere that touches a sphere or a wall, moves slower than ``sleep_speed`` (m/s) and
whose last sub-step's acceleration is below ``sleep_acceleration`` (m/s^2) counts a quiet step;
after ``sleep_steps`` quiet steps in a row it falls asleep at rest (v = omega = 0, a momentum of
at most m ``sleep_speed`` dropped) and is no longer moved. Its contacts are kept: a sleeping
sphere within reach of an awake active one (the *edge*), and every sleeping sphere touching the
edge, join the active spheres' sub-steps held fixed, so that the awake spheres feel them as
obstacles and the edge's load (contacts, fluid forcing and the drag at rest) is summed in full;
the tangential and wall springs of contacts between sleeping spheres are remembered by id pair
while they are out of the list. A sleeping sphere wakes (at rest) when
- an awake sphere faster than ``sleep_speed``, not touching it yet, is within its own budget
  ``MARGIN`` dt V_i of it at the start of a step (it could hit it during the step: the collision is
  then between two awake spheres and conserves momentum);
- held on the edge, its load at the end of a step exceeds ``wake_acceleration`` (m/s^2, the
  acceleration it would get if released: its contact forces have changed);
- its fluid forcing a + inv_tau u_f has changed by more than ``wake_acceleration`` since it fell
  asleep (its other contacts are frozen, so this is its only other change of load).
A sleeping sphere's drag on the fluid is the drag at rest, m inv_tau u_f. A fallback step wakes
every sphere. The per-id sleep state is in the checkpoint.

Neighbours: a Verlet list with a skin, built on cell-sorted particles with a 13-cell half stencil
(each pair once), rebuilt when some particle has moved more than half the skin or the particle
set changed (``Particles.epoch``); tangential springs are carried across rebuilds by particle id.
Forces are computed per pair (one writer per pair) and then gathered per particle through the
transposed list, so the parallel passes need no atomics and sum in a fixed order.
"""
from __future__ import annotations

import functools
import math

import numba
import numpy as np
from numba import prange
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from dpm import kernels
from dpm.collisions import CollisionModel, CollisionModelError
from dpm.particles import ParticleError
from dpm.walls import wall_gap

_JIT = dict(cache=True, error_model="numpy")
_JIT_PAR = dict(cache=True, error_model="numpy", parallel=True)
_JIT_FORCES = dict(cache=True, error_model="numpy", parallel=True, fastmath=True)

#: the 13 forward neighbours of a cell plus the cell itself: each pair of cells once
_HALF_STENCIL = np.array([(0, 0, 0)] + [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)
                                        if (a, b, c) > (0, 0, 0)], np.int64)

_PAIR_BLOCK = 256           # pairs of the pair pass a thread takes at a time (a multiple of the vector width)
HERTZ_CONTACT_TIME = 2.87   # t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5), undamped Hertz impact


class DEMStepError(CollisionModelError):
    """A DEM time step above the largest stable one (the message gives that step)."""


class MultirateError(CollisionModelError):
    """A free sphere of a multi-rate step ended it touching something: the skin bound failed."""


#: the multi-rate budget over the largest free-flight displacement dt max V_i: room for active
#: spheres that contacts speed up (an equal sphere struck at rest leaves at most at the striker's
#: speed); an active sphere that goes beyond it sends the step to the single-rate fallback
MARGIN = 2.0


# --- the restitution <-> damping relation ----------------------------------------------------
def _rebound(alpha: float) -> tuple[float, float]:
    """Restitution and dimensionless contact time of s'' = -max(0, s^1.5 + alpha s^0.25 s')."""
    def rhs(_, y):
        s = max(y[0], 0.0)
        return [y[1], -max(s ** 1.5 + alpha * s ** 0.25 * y[1], 0.0)]

    def separated(_, y):
        return y[0]
    separated.terminal, separated.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 1e3), [0.0, 1.0], events=separated, rtol=1e-11, atol=1e-13,
                    first_step=1e-6, max_step=0.01)
    return -float(sol.y_events[0][0][1]), float(sol.t_events[0][0])


@functools.lru_cache(maxsize=None)
def damping_coefficient(restitution: float) -> float:
    """Tsuji's alpha(e) for the normal (and tangential) dashpot, dimensionless."""
    if not 0.01 <= restitution <= 1.0:
        raise CollisionModelError(f"dem_hertz: restitution must be in [0.01, 1], got {restitution}")
    if restitution == 1.0:
        return 0.0
    return brentq(lambda a: _rebound(a)[0] - restitution, 0.0, 20.0, xtol=1e-12)


# --- contact kernels -------------------------------------------------------------------------
@numba.njit(inline="always", **_JIT)
def _contact(delta, rstar, mstar, estar, gstar, tangential_ratio, alpha, mu, n0, n1, n2, w0, w1, w2, s0, s1, s2,
             dt):
    """Hertz-Mindlin force on a particle with overlap ``delta`` > 0 (m) along the unit normal n
    (towards its partner), contact-point velocity w relative to the partner (m/s) and tangential
    spring s (m); ``tangential_ratio`` = sqrt(k_t / k_n) = sqrt(6 G* / E*). Returns the force (N)
    and the updated spring. Written without jumps (both sides of each choice are computed and
    one is selected), so that a loop over pairs pipelines and vectorises."""
    root = np.sqrt(rstar * delta)
    kn = 4.0 / 3.0 * estar * root
    eta_n = alpha * np.sqrt(mstar * kn)
    wn = w0 * n0 + w1 * n1 + w2 * n2                 # rate of change of the overlap
    fn = max(kn * delta + eta_n * wn, 0.0)
    t0, t1, t2 = w0 - wn * n0, w1 - wn * n1, w2 - wn * n2
    # keep the spring in the current tangent plane at its length, then stretch it by the slip
    s_len2 = s0 * s0 + s1 * s1 + s2 * s2
    sn = s0 * n0 + s1 * n1 + s2 * n2
    s0, s1, s2 = s0 - sn * n0, s1 - sn * n1, s2 - sn * n2
    rot_len2 = s0 * s0 + s1 * s1 + s2 * s2
    scale = np.sqrt(s_len2 / rot_len2) if rot_len2 > 0.0 else 0.0
    s0, s1, s2 = s0 * scale + t0 * dt, s1 * scale + t1 * dt, s2 * scale + t2 * dt
    kt = 8.0 * gstar * root
    eta_t = eta_n * tangential_ratio                 # alpha sqrt(m* k_t) = eta_n sqrt(k_t / k_n)
    f0, f1, f2 = -kt * s0 - eta_t * t0, -kt * s1 - eta_t * t1, -kt * s2 - eta_t * t2
    ft2 = f0 * f0 + f1 * f1 + f2 * f2
    limit = mu * fn
    # sliding: Coulomb's limit, the force cut back by limit / |F_t| and the spring to -F_t / k_t,
    # both from one division
    sliding = ft2 > limit * limit
    q = 1.0 / (kt * np.sqrt(ft2)) if sliding else 0.0
    cut = limit * kt * q if sliding else 1.0
    if sliding:
        s0, s1, s2 = -f0 * limit * q, -f1 * limit * q, -f2 * limit * q
    f0, f1, f2 = f0 * cut, f1 * cut, f2 * cut
    return f0 - fn * n0, f1 - fn * n1, f2 - fn * n2, s0, s1, s2


#: :func:`_contact` as a call, for the wall contacts of :func:`_contact_acceleration`: inlined
#: there as well (two levels deep in forces_and_move's loop), it doubled that kernel's compile
#: (56 -> 25 s, see dpm.kernels._axis_nodes); a wall contact is rare enough for a call, and the
#: DEM sub-step of the bench's packed bed is unchanged (34.6-35.8 against 35.6-35.8 ms, loaded).
_contact_call = numba.njit(**_JIT)(_contact.py_func)


@numba.njit(**_JIT)
def _min_image(d, box, periodic, a):
    """Nearest periodic image of a separation |d| < 1.5 box (positions are kept in the box)."""
    if periodic[a]:
        if d > 0.5 * box[a]:
            return d - box[a]
        if d < -0.5 * box[a]:
            return d + box[a]
    return d


@numba.njit(**_JIT)
def _separation(xa, i, xb, j, box, periodic):
    """xb[j] - xa[i], nearest periodic image (m)."""
    return (_min_image(xb[j, 0] - xa[i, 0], box, periodic, 0), _min_image(xb[j, 1] - xa[i, 1], box, periodic, 1),
            _min_image(xb[j, 2] - xa[i, 2], box, periodic, 2))


@numba.njit(**_JIT_FORCES)
def pair_forces(x, v, omega, radius, mass, box, periodic, pair_row, partner, coef, dt, spring_0, spring_1, spring_2,
                force_0, force_1, force_2, arm_0, arm_1, arm_2):
    """Per-pair pass over the half list, a loop over the pairs (row particle ``pair_row``,
    partner ``partner``) rather than over the rows: the force on the row particle i from
    partner j (``force_c``, N), n x force for the torques (``arm_c``, N) and the tangential
    springs (``spring_c``, m), in place; pairs out of contact get zero force and their spring is
    reset.

    The loop has no jumps and every per-pair quantity is its own unit-stride array argument: then
    LLVM vectorises it (gathers for the particles, 4 pairs a vector; 10.2 -> 4.5 ms against the
    scalar row loop on the 1e5 packed bed of benchmarks/bench_dpm_particles.py, one thread). Rows
    of one 2-D array would need run-time overlap checks, and more than 8 of those make the
    vectoriser give up. Threads share out fixed blocks of ``_PAIR_BLOCK`` pairs: which pairs take
    the vector path and which the scalar remainder (whose rounding may differ) does not depend on
    the thread count, so results are bit-identical on any."""
    estar, gstar, alpha, mu = coef[0], coef[1], coef[4], coef[5]
    ratio = np.sqrt(6.0 * gstar / estar)
    n_pairs = partner.shape[0]
    for block in prange((n_pairs + _PAIR_BLOCK - 1) // _PAIR_BLOCK):
        # unsigned: no negative-index wrap-around, so that the vectoriser sees plain strides
        for k in range(np.uint64(block * _PAIR_BLOCK), np.uint64(min((block + 1) * _PAIR_BLOCK, n_pairs))):
            i, j = pair_row[k], partner[k]
            d0, d1, d2 = _separation(x, i, x, j, box, periodic)
            dist = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            delta = radius[i] + radius[j] - dist
            touching = delta > 0.0
            delta = max(delta, 0.0)         # out of contact: computed as at touching, then zeroed
            # 1 / dist, R* and m* from one division: divisions and roots are much of this pass (1.029x)
            r_sum, m_sum = radius[i] + radius[j], mass[i] + mass[j]
            inv = 1.0 / (dist * r_sum * m_sum)
            inv_dist = inv * r_sum * m_sum
            rstar = radius[i] * radius[j] * dist * m_sum * inv
            mstar = mass[i] * mass[j] * dist * r_sum * inv
            n0, n1, n2 = d0 * inv_dist, d1 * inv_dist, d2 * inv_dist
            # contact-point velocity of i relative to j: v_i - v_j + (R_i w_i + R_j w_j) x n
            o0 = radius[i] * omega[i, 0] + radius[j] * omega[j, 0]
            o1 = radius[i] * omega[i, 1] + radius[j] * omega[j, 1]
            o2 = radius[i] * omega[i, 2] + radius[j] * omega[j, 2]
            w0 = v[i, 0] - v[j, 0] + o1 * n2 - o2 * n1
            w1 = v[i, 1] - v[j, 1] + o2 * n0 - o0 * n2
            w2 = v[i, 2] - v[j, 2] + o0 * n1 - o1 * n0
            f0, f1, f2, s0, s1, s2 = _contact(
                delta, rstar, mstar, estar, gstar, ratio, alpha, mu, n0, n1, n2, w0, w1, w2, spring_0[k], spring_1[k],
                spring_2[k], dt)
            if not touching:
                f0 = f1 = f2 = s0 = s1 = s2 = 0.0
            spring_0[k], spring_1[k], spring_2[k] = s0, s1, s2
            force_0[k], force_1[k], force_2[k] = f0, f1, f2
            arm_0[k] = n1 * f2 - n2 * f1
            arm_1[k] = n2 * f0 - n0 * f2
            arm_2[k] = n0 * f1 - n1 * f0


@numba.njit(inline="always", **_JIT)
def _contact_acceleration(i, x, v, omega, radius, mass, walls, wall_spring, estar_w, gstar_w, ratio_w, alpha, mu_w,
                          dt, row_start, tr_start, tr_pair, pair_force, pair_arm):
    """Sphere i's acceleration (m/s^2) from its contacts in :func:`forces_and_move`: the pair
    forces summed (as row i, and with the opposite sign as partner j) and its wall contacts
    added; its angular velocity advanced by the torque over dt (I = m d^2 / 10), in place."""
    f0 = f1 = f2 = a0 = a1 = a2 = 0.0
    for k in range(row_start[i], row_start[i + 1]):
        f0 += pair_force[0, k]
        f1 += pair_force[1, k]
        f2 += pair_force[2, k]
        a0 += pair_arm[0, k]
        a1 += pair_arm[1, k]
        a2 += pair_arm[2, k]
    for r in range(tr_start[i], tr_start[i + 1]):
        k = tr_pair[r]
        f0 -= pair_force[0, k]
        f1 -= pair_force[1, k]
        f2 -= pair_force[2, k]
        a0 += pair_arm[0, k]
        a1 += pair_arm[1, k]
        a2 += pair_arm[2, k]
    a0, a1, a2 = a0 * radius[i], a1 * radius[i], a2 * radius[i]
    for wall in range(walls.shape[0]):
        dist, m0, m1, m2 = wall_gap(walls[wall], x[i, 0], x[i, 1], x[i, 2])
        delta = radius[i] - dist
        if delta <= 0.0:
            wall_spring[i, wall, 0] = wall_spring[i, wall, 1] = wall_spring[i, wall, 2] = 0.0
            continue
        n0, n1, n2 = -m0, -m1, -m2                      # from the particle towards the wall
        r = radius[i]
        w0 = v[i, 0] + r * (omega[i, 1] * n2 - omega[i, 2] * n1)
        w1 = v[i, 1] + r * (omega[i, 2] * n0 - omega[i, 0] * n2)
        w2 = v[i, 2] + r * (omega[i, 0] * n1 - omega[i, 1] * n0)
        g0, g1, g2, s0, s1, s2 = _contact_call(delta, r, mass[i], estar_w, gstar_w, ratio_w, alpha, mu_w, n0, n1,
                                               n2, w0, w1, w2, wall_spring[i, wall, 0], wall_spring[i, wall, 1],
                                               wall_spring[i, wall, 2], dt)
        wall_spring[i, wall, 0], wall_spring[i, wall, 1], wall_spring[i, wall, 2] = s0, s1, s2
        f0, f1, f2 = f0 + g0, f1 + g1, f2 + g2
        a0 += r * (n1 * g2 - n2 * g1)
        a1 += r * (n2 * g0 - n0 * g2)
        a2 += r * (n0 * g1 - n1 * g0)
    inv_m = 1.0 / mass[i]
    inv_inertia = 10.0 * inv_m / (4.0 * radius[i] * radius[i])
    omega[i, 0] += a0 * inv_inertia * dt
    omega[i, 1] += a1 * inv_inertia * dt
    omega[i, 2] += a2 * inv_inertia * dt
    return f0 * inv_m, f1 * inv_m, f2 * inv_m


# --- the neighbour list ----------------------------------------------------------------------
@numba.njit(**_JIT)
def _cell_of(xa, o, h, n, periodic):
    """Neighbour-cell index along one axis; particles beyond a wall go to the edge cell."""
    s = int(np.floor((xa - o) / h))
    return s % n if periodic else min(max(s, 0), n - 1)


@numba.njit(**_JIT_PAR)
def _cell_keys(x, origin, cell_size, ncell, periodic, key):
    for p in prange(x.shape[0]):
        c = 0
        for a in range(3):
            c = c * ncell[a] + _cell_of(x[p, a], origin[a], cell_size[a], ncell[a], periodic[a])
        key[p] = c


@numba.njit(**_JIT_PAR)
def _neighbour_pass(fill, x, radius, skin, origin, cell_size, ncell, periodic, box, order, start, stencil,
                    count, row_start, partner):
    """Count (``fill`` false) or store (``fill`` true) every pair closer than R_i + R_j + skin,
    each once, in the row of the particle whose cell comes first in the half stencil."""
    for r in prange(order.shape[0]):
        i = order[r]
        found = 0
        for o in range(stencil.shape[0]):
            c = 0
            inside = True
            for a in range(3):
                s = _cell_of(x[i, a], origin[a], cell_size[a], ncell[a], periodic[a]) + stencil[o, a]
                if periodic[a]:
                    s = s % ncell[a]
                elif s < 0 or s >= ncell[a]:
                    inside = False
                c = c * ncell[a] + s
            if not inside:
                continue
            first = r + 1 if o == 0 else start[c]       # own cell: only partners later in order
            for q in range(first, start[c + 1]):
                j = order[q]
                d0, d1, d2 = _separation(x, i, x, j, box, periodic)
                reach = radius[i] + radius[j] + skin
                if d0 * d0 + d1 * d1 + d2 * d2 < reach * reach:
                    if fill:
                        partner[row_start[i] + found] = j
                    found += 1
        count[i] = found


@numba.njit(**_JIT_PAR)
def _carry_springs(ids, row_start, partner, old_index_of_id, old_row_start, old_partner, old_spring, spring):
    """Springs of the new list from the old one, matching pairs by particle id (a pair may sit
    in the other particle's row now, with the opposite sign)."""
    for i in prange(row_start.shape[0] - 1):
        oi = old_index_of_id[ids[i]] if ids[i] < old_index_of_id.shape[0] else -1
        for k in range(row_start[i], row_start[i + 1]):
            j = partner[k]
            oj = old_index_of_id[ids[j]] if ids[j] < old_index_of_id.shape[0] else -1
            spring[0, k] = spring[1, k] = spring[2, k] = 0.0
            if oi < 0 or oj < 0:
                continue
            for q in range(old_row_start[oi], old_row_start[oi + 1]):
                if old_partner[q] == oj:
                    spring[0, k], spring[1, k], spring[2, k] = old_spring[0, q], old_spring[1, q], old_spring[2, q]
            for q in range(old_row_start[oj], old_row_start[oj + 1]):
                if old_partner[q] == oi:
                    spring[0, k], spring[1, k], spring[2, k] = -old_spring[0, q], -old_spring[1, q], -old_spring[2, q]


@numba.njit(**_JIT_PAR)
def _moved_beyond(x, x_ref, box, periodic, limit):
    """Whether any particle has moved more than ``limit`` (m) since ``x_ref``; a parallel count
    (a serial scan was 4% of a one-thread step and did not scale)."""
    moved = 0
    for p in prange(x.shape[0]):
        moved += _moved(x, x_ref, p, box, periodic, limit * limit)
    return moved > 0


@numba.njit(inline="always", **_JIT)
def _moved(x, x_ref, p, box, periodic, lim2):
    """1 if particle p is more than sqrt(lim2) (m) from its position in ``x_ref``, else 0."""
    d0, d1, d2 = _separation(x_ref, p, x, p, box, periodic)
    return 1 if d0 * d0 + d1 * d1 + d2 * d2 > lim2 else 0


@numba.njit(**_JIT_FORCES)
def forces_and_move(x, v, omega, radius, mass, walls, wall_spring, coef, row_start, tr_start, tr_pair, pair_force,
                    pair_arm, uf, inv_tau, accel_ext, h, drag_sum, origin, spacing, shape, periodic, box, x_ref, limit,
                    frozen, load):
    """The rest of a sub-step after :func:`pair_forces`, one pass over the spheres: each one's
    contact acceleration (:func:`_contact_acceleration`) and angular velocity, the symplectic
    push over ``h`` with ``accel_ext`` and the contacts (:func:`dpm.kernels.push_one`, drag
    integrated exactly), its drag force (N) added to ``drag_sum``, the periodic wrap
    (:func:`dpm.kernels.wrap_one`) and the Verlet list's check: returns whether some sphere is
    now more than ``limit`` (m) from ``x_ref``. One pass, not a gather writing accelerations
    and a push reading them back (1.067x on the bench's packed bed).

    A ``frozen`` sphere (asleep, an obstacle held fixed) is not moved and its angular velocity
    stays; its drag is the drag at rest, m inv_tau u_f. ``load`` (n, 3), m/s^2, gets each sphere's
    acceleration over this sub-step: (v_new - v_old) / h, or for a frozen one what its loads
    (contacts, ``accel_ext``, the drag at rest) would give it."""
    estar_w, gstar_w, alpha, mu_w = coef[2], coef[3], coef[4], coef[6]
    ratio_w = np.sqrt(6.0 * gstar_w / estar_w)
    moved = 0
    inv_h = 1.0 / h
    for p in prange(x.shape[0]):
        held = frozen[p]
        # a frozen sphere's springs and spin advance over no time
        contact = _contact_acceleration(p, x, v, omega, radius, mass, walls, wall_spring, estar_w, gstar_w, ratio_w,
                                        alpha, mu_w, 0.0 if held else h, row_start, tr_start, tr_pair, pair_force,
                                        pair_arm)
        if held:
            for c in range(3):
                drag_sum[p, c] += mass[p] * inv_tau[p] * uf[p, c]
                load[p, c] = contact[c] + accel_ext[p, c] + inv_tau[p] * uf[p, c]
        else:
            phi1, phi2, decay = kernels._exponential_factors(h * inv_tau[p])
            for c in range(3):
                v_old = v[p, c]
                drag_sum[p, c] += mass[p] * kernels.push_one(x, v, p, c, uf[p, c], inv_tau[p],
                                                             accel_ext[p, c] + contact[c], phi1, phi2, decay, h, inv_h,
                                                             False)
                load[p, c] = (v[p, c] - v_old) * inv_h
            kernels.wrap_one(x, p, origin, spacing, shape, periodic)
            moved += _moved(x, x_ref, p, box, periodic, limit * limit)
    return moved > 0


@numba.njit(**_JIT_PAR)
def _pair_overlaps(x, radius, box, periodic, pair_row, partner, overlap):
    """R_i + R_j - |x_j - x_i| (m) of each pair (``pair_row``, ``partner``), in place."""
    for k in prange(partner.shape[0]):
        i, j = pair_row[k], partner[k]
        d0, d1, d2 = _separation(x, i, x, j, box, periodic)
        overlap[k] = radius[i] + radius[j] - np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@numba.njit(**_JIT)
def _time_bounds(pair_row, partner, overlap, radius, mass, speed, gaps, budget, e_pp, e_pw):
    """(shortest Hertz impact time (s) of :func:`hertz_contact_time` at the closing-speed bounds
    ``speed`` (m/s), shortest period 2 pi sqrt(m* / k_n) of a current contact (s)) over the pairs
    within reach and the walls within ``budget`` (m) of each sphere (``gaps`` (n, n_walls), m);
    a pair or sphere at rest gives no impact bound. A loop, not numpy over every pair (its
    temporaries cost more than the pass)."""
    impact, period = np.inf, np.inf
    for k in range(partner.shape[0]):
        i, j = pair_row[k], partner[k]
        rstar = radius[i] * radius[j] / (radius[i] + radius[j])
        mstar = mass[i] * mass[j] / (mass[i] + mass[j])
        closing = speed[i] + speed[j]
        if closing > 0.0:
            impact = min(impact, (mstar * mstar / (rstar * e_pp * e_pp * closing)) ** 0.2)
        if overlap[k] > 0.0:
            period = min(period, 2.0 * np.pi * np.sqrt(mstar / (4.0 / 3.0 * e_pp * np.sqrt(rstar * overlap[k]))))
    for i in range(gaps.shape[0]):
        near = False
        for w in range(gaps.shape[1]):
            near = near or gaps[i, w] <= budget
            if gaps[i, w] < 0.0:
                period = min(period, 2.0 * np.pi * np.sqrt(mass[i] / (4.0 / 3.0 * e_pw
                                                                      * np.sqrt(radius[i] * -gaps[i, w]))))
        if near and speed[i] > 0.0:
            impact = min(impact, (mass[i] * mass[i] / (radius[i] * e_pw * e_pw * speed[i])) ** 0.2)
    return HERTZ_CONTACT_TIME * impact, period


@numba.njit(**_JIT)
def _deepest_overlap(x, radius, box, periodic, row_start, partner):
    """(i, j, overlap / smaller diameter) of the most overlapping pair in the list."""
    worst, wi, wj = -np.inf, -1, -1
    for i in range(x.shape[0]):
        for k in range(row_start[i], row_start[i + 1]):
            j = partner[k]
            d0, d1, d2 = _separation(x, i, x, j, box, periodic)
            rel = (radius[i] + radius[j] - np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)) / (2.0 * min(radius[i], radius[j]))
            if rel > worst:
                worst, wi, wj = rel, i, j
    return wi, wj, worst


class HertzDEM(CollisionModel):
    """Hertz-Mindlin soft-sphere DEM (see the module docstring). One material for all spheres.

    Parameters
    ----------
    walls : Walls
        Planes and cylinders the spheres touch (include ``Walls.box(grid)`` for a closed box).
    youngs_modulus : float, Pa
        E of the spheres (> 0); DEM practice softens it, since it sets the step.
    poisson_ratio : float
        nu of the spheres, in [0, 0.5).
    restitution : float
        Normal coefficient of restitution e in [0.01, 1], for sphere-sphere and sphere-wall.
    friction : float
        Coulomb coefficient mu >= 0 between spheres.
    wall_youngs_modulus, wall_poisson_ratio, wall_friction : float, optional
        The walls' E (Pa), nu and mu against spheres; the spheres' values by default.
    skin : float
        Verlet-list skin as a fraction of the largest diameter (> 0).
    impact_velocity : float, m/s
        Largest relative speed at which spheres are expected to meet; sets the Hertz time bound.
    steps_per_contact : int
        Sub-steps that resolve one Hertz contact at ``impact_velocity`` (>= 10).
    rayleigh_fraction : float
        Largest step as a fraction of the Rayleigh time, in (0, 1].
    dt : float, s, optional
        A fixed DEM sub-step; rejected if above the largest stable step.
    max_overlap : float
        Largest initial overlap allowed, as a fraction of the smaller diameter (Hertz holds for
        small overlaps only).
    multirate : bool
        Sub-step only the spheres near a contact, with a sub-step from the speeds present (see
        the module docstring); false: every sphere at the fixed largest stable step.
    sleep : bool
        Freeze the spheres resting in a bed until something disturbs them (module docstring);
        needs ``multirate``.
    sleep_speed : float, m/s
        Largest speed of a quiet sphere, and the speed above which an awake sphere wakes a
        sleeping one it may reach (> 0).
    sleep_acceleration : float, m/s^2
        Largest acceleration of a quiet sphere over its last sub-step (> 0).
    sleep_steps : int
        Quiet fluid steps in a row before a sphere falls asleep (>= 1).
    wake_acceleration : float, m/s^2
        Change of load (as an acceleration) that wakes a sleeping sphere (> sleep_acceleration).
    """

    name = "dem_hertz"

    def __init__(self, walls=None, youngs_modulus=5e6, poisson_ratio=0.3, restitution=0.9, friction=0.5,
                 wall_youngs_modulus=None, wall_poisson_ratio=None, wall_friction=None, skin=0.1,
                 impact_velocity=1.0, steps_per_contact=50, rayleigh_fraction=0.2, dt=None, max_overlap=0.05,
                 multirate=False, sleep=False, sleep_speed=4e-4, sleep_acceleration=1.0, sleep_steps=10,
                 wake_acceleration=10.0):
        super().__init__(walls)
        e_w = youngs_modulus if wall_youngs_modulus is None else wall_youngs_modulus
        nu_w = poisson_ratio if wall_poisson_ratio is None else wall_poisson_ratio
        mu_w = friction if wall_friction is None else wall_friction
        checks = (("youngs_modulus", youngs_modulus, youngs_modulus > 0, "> 0 Pa"),
                  ("wall_youngs_modulus", e_w, e_w > 0, "> 0 Pa"),
                  ("poisson_ratio", poisson_ratio, 0 <= poisson_ratio < 0.5, "in [0, 0.5)"),
                  ("wall_poisson_ratio", nu_w, 0 <= nu_w < 0.5, "in [0, 0.5)"),
                  ("friction", friction, friction >= 0, ">= 0"), ("wall_friction", mu_w, mu_w >= 0, ">= 0"),
                  ("skin", skin, skin > 0, "> 0 (fraction of d)"),
                  ("impact_velocity", impact_velocity, impact_velocity > 0, "> 0 m/s"),
                  ("steps_per_contact", steps_per_contact, steps_per_contact >= 10, ">= 10"),
                  ("rayleigh_fraction", rayleigh_fraction, 0 < rayleigh_fraction <= 1, "in (0, 1]"),
                  ("dt", dt, dt is None or dt > 0, "> 0 s"),
                  ("max_overlap", max_overlap, 0 <= max_overlap < 0.5, "in [0, 0.5)"),
                  ("multirate", multirate, isinstance(multirate, bool), "true or false"),
                  ("sleep", sleep, isinstance(sleep, bool), "true or false"),
                  ("sleep", sleep, multirate is True or not sleep, "false unless multirate = true"),
                  ("sleep_speed", sleep_speed, _number(sleep_speed) and sleep_speed > 0, "> 0 m/s"),
                  ("sleep_acceleration", sleep_acceleration, _number(sleep_acceleration) and sleep_acceleration > 0,
                   "> 0 m/s^2"),
                  ("sleep_steps", sleep_steps, isinstance(sleep_steps, int) and not isinstance(sleep_steps, bool)
                   and sleep_steps >= 1, "an integer >= 1"),
                  ("wake_acceleration", wake_acceleration, _number(wake_acceleration) and _number(sleep_acceleration)
                   and wake_acceleration > sleep_acceleration, "> sleep_acceleration m/s^2"))
        for name, value, ok, valid in checks:
            if not ok:
                raise CollisionModelError(f"dem_hertz: {name} must be {valid}, got {value}")
        self.youngs_modulus, self.poisson_ratio = float(youngs_modulus), float(poisson_ratio)
        self.restitution = float(restitution)
        self.skin, self.impact_velocity = float(skin), float(impact_velocity)
        self.steps_per_contact, self.rayleigh_fraction = int(steps_per_contact), float(rayleigh_fraction)
        self.fixed_dt, self.max_overlap, self.multirate = dt, float(max_overlap), multirate
        self.sleep, self.sleep_steps = sleep, sleep_steps
        self.sleep_speed, self.sleep_acceleration = float(sleep_speed), float(sleep_acceleration)
        self.wake_acceleration = float(wake_acceleration)
        #: per particle id: asleep, quiet steps in a row, the fluid forcing a_ext + inv_tau u_f
        #: (m/s^2) when it fell asleep, its wall springs (m); and the springs of contacts between
        #: sleeping spheres by id pair (:meth:`_remember_springs`)
        self._sleep = dict(asleep=np.zeros(0, bool), quiet=np.zeros(0, np.int64), rest=np.zeros((0, 3)),
                           wall=np.zeros((0, len(self.walls), 3)))
        self._frozen_keys, self._frozen_springs = np.empty(0, np.int64), np.empty((0, 3))
        e_pp = 1.0 / (2.0 * (1.0 - poisson_ratio ** 2) / youngs_modulus)
        g_pp = 1.0 / (4.0 * (2.0 - poisson_ratio) * (1.0 + poisson_ratio) / youngs_modulus)
        e_pw = 1.0 / ((1.0 - poisson_ratio ** 2) / youngs_modulus + (1.0 - nu_w ** 2) / e_w)
        g_pw = 1.0 / (2.0 * (2.0 - poisson_ratio) * (1.0 + poisson_ratio) / youngs_modulus
                      + 2.0 * (2.0 - nu_w) * (1.0 + nu_w) / e_w)
        #: E*_pp, G*_pp, E*_pw, G*_pw (Pa), alpha(e), mu, mu_wall
        self.coef = np.array([e_pp, g_pp, e_pw, g_pw, damping_coefficient(self.restitution), friction, mu_w])
        self.largest_stable_step = None
        self._list = None
        self.rebuilds = 0
        #: multi-rate counts: fluid steps, fallbacks to single-rate, sphere pushes (sub-steps of
        #: the moving active spheres plus one a free sphere), moving active spheres and sub-steps
        #: summed over steps; with sleep: frozen sphere sub-steps (held fixed among the active
        #: ones), sleeping spheres summed over steps, spheres that fell asleep, that woke
        self.stats = dict.fromkeys(("steps", "fallbacks", "pushes", "active", "substeps", "frozen", "asleep",
                                    "sleeps", "wakes"), 0)

    # --- step size ---------------------------------------------------------------------------
    def stable_step(self, particles) -> tuple[float, str]:
        """The largest stable DEM step (s) for these particles, and what sets it."""
        radius, mass = particles.radius, particles.rho * particles.particle_volume
        shear = self.youngs_modulus / (2.0 * (1.0 + self.poisson_ratio))
        t_rayleigh = float(np.min(np.pi * radius * np.sqrt(particles.rho / shear))
                           / (0.1631 * self.poisson_ratio + 0.8766))
        # head-on with an identical sphere, and with a wall
        t_pp = np.min(hertz_contact_time(mass / 2, radius / 2, self.coef[0], self.impact_velocity))
        t_pw = np.min(hertz_contact_time(mass, radius, self.coef[2], self.impact_velocity))
        t_contact = float(min(t_pp, t_pw))
        by_rayleigh = self.rayleigh_fraction * t_rayleigh
        self._rayleigh_step = by_rayleigh
        by_contact = t_contact / self.steps_per_contact
        if by_rayleigh <= by_contact:
            return by_rayleigh, f"{self.rayleigh_fraction} x Rayleigh time {t_rayleigh:.3e} s"
        return by_contact, (f"Hertz contact time {t_contact:.3e} s at impact_velocity {self.impact_velocity} m/s "
                            f"/ {self.steps_per_contact} steps")

    def substeps(self, dt: float) -> tuple[int, float]:
        """Number and length (s) of the DEM sub-steps in a fluid step ``dt``."""
        h = self.fixed_dt if self.fixed_dt is not None else self.largest_stable_step
        n = max(1, math.ceil(dt / h * (1.0 - 1e-12)))
        return n, dt / n

    # --- the model contract ------------------------------------------------------------------
    def prepare(self, particles, grid, dt: float) -> None:
        super().prepare(particles, grid, dt)
        self.walls.check_particles(particles, self.max_overlap)
        if np.any(particles.weight != 1.0):
            raise CollisionModelError("dem_hertz: every particle must stand for itself (weight 1); "
                                      "use 'mppic' for parcels")
        self.largest_stable_step, limit = self.stable_step(particles)
        if self.fixed_dt is not None and self.fixed_dt > self.largest_stable_step:
            raise DEMStepError(f"dem_hertz: time step dt = {self.fixed_dt:.3e} s is too large for the contact "
                               f"stiffness; the largest stable step is {self.largest_stable_step:.3e} s "
                               f"({limit})")
        self._rebuild(particles, grid)
        i, j, worst = _deepest_overlap(particles.x, particles.radius, self._box, self._periodic, *self._list[:2])
        if worst > self.max_overlap:
            raise ParticleError(f"particles id {particles.ids[i]} and {particles.ids[j]} overlap by {worst:.3g} "
                                f"of the smaller diameter; the Hertz model allows at most {self.max_overlap}")

    def advance(self, particles, grid, forcing, dt: float) -> np.ndarray:
        if self.largest_stable_step is None:
            self.prepare(particles, grid, dt)
        if self.multirate:
            return self._multirate_step(particles, grid, forcing, dt)
        return self._single_rate_step(particles, grid, forcing, dt)

    def _single_rate_step(self, particles, grid, forcing, dt):
        """Every sphere sub-stepped at the largest stable step."""
        mass = particles.rho * particles.particle_volume
        with kernels.threads_for(particles.n):
            return self._substep_loop(particles, mass, grid, forcing.uf, forcing.inv_tau, forcing.accel,
                                      *self.substeps(dt))

    def _substep_loop(self, body, mass, grid, uf, inv_tau, accel, n_sub, h, budget=None, frozen=None, load=None):
        """The sub-steps of ``body`` (the particles or an :class:`_Active` subset): the pair forces
        (:func:`pair_forces`), then one pass over the spheres (:func:`forces_and_move`) that sums
        them, adds the walls, pushes, sums the drag, wraps and tells whether the list is stale for
        the next sub-step. Returns the mean drag (n, 3), N; or None, with ``budget`` (m) given, as
        soon as a list rebuild finds a sphere more than ``budget`` less half the skin from where it
        started (then some sphere may have been further than ``budget``). ``frozen`` (n,) bool:
        spheres held fixed (asleep); ``load`` (n, 3) gets the last sub-step's accelerations
        (m/s^2, :func:`forces_and_move`)."""
        radius = body.radius
        frozen = np.zeros(body.n, np.bool_) if frozen is None else frozen
        load = np.empty((body.n, 3)) if load is None else load
        drag_sum = np.zeros((body.n, 3))
        origin, spacing, shape, periodic = grid.as_arrays()
        stale = self._stale(body)
        x_start = body.x.copy() if budget is not None else None
        for _ in range(n_sub):
            if stale:
                if budget is not None and _moved_beyond(body.x, x_start, self._box, self._periodic,
                                                        budget - 0.5 * self._skin_length):
                    return None
                self._rebuild(body, grid)
            row_start, partner, tr_start, tr_pair, spring = self._list
            pair_force, pair_arm = self._pair_buffers
            pair_forces(body.x, body.v, body.omega, radius, mass, self._box, self._periodic,
                        self._pair_row, partner, self.coef, h, *spring, *pair_force, *pair_arm)
            stale = forces_and_move(body.x, body.v, body.omega, radius, mass, self.walls.packed,
                                    self._wall_spring, self.coef, row_start, tr_start, tr_pair, pair_force, pair_arm,
                                    uf, inv_tau, accel, h, drag_sum, origin, spacing, shape,
                                    periodic, self._box, self._x_built, 0.5 * self._skin_length, frozen, load)
        return drag_sum / n_sub

    # --- multi-rate stepping (module docstring) -------------------------------------------------
    def _multirate_step(self, particles, grid, forcing, dt):
        """One fluid step: the active spheres sub-stepped, the free ones in one exact push, the
        sleeping ones (``sleep``) left where they are, those next to awake active spheres held
        fixed among them."""
        mass = particles.rho * particles.particle_volume
        n = particles.n
        bound = free_speed_bound(particles.v, forcing, dt)
        # the budget counts the sleeping spheres too: any of them may wake below
        budget = max(MARGIN * dt * float(bound.max(initial=0.0)), self._skin_length)
        asleep = self.asleep(particles) if self.sleep else np.zeros(n, bool)
        row_start, partner = self._pairs(particles.x, particles.radius, 2.0 * budget, grid)
        pair_row = np.repeat(np.arange(n), np.diff(row_start))
        overlap = np.empty(partner.shape[0])
        _pair_overlaps(particles.x, particles.radius, self._box, self._periodic, pair_row, partner, overlap)
        gaps = self.walls.distances(particles.x) - particles.radius[:, None]
        active = np.zeros(n, bool)
        active[pair_row] = active[partner] = True
        active |= np.any(gaps <= budget, axis=1)
        frozen_all = edge = np.zeros(n, bool)
        slept = asleep                               # at the start: their remembered springs hold
        if asleep.any():
            asleep, frozen_all, edge = self._wake(particles, forcing, asleep, active, pair_row, partner, overlap,
                                                  MARGIN * dt * bound)
        speed = np.where(asleep, 0.0, bound)        # a sleeping sphere stays put
        body_mask = (active & ~asleep) | frozen_all
        index, free = np.flatnonzero(body_mask), np.flatnonzero(~active & ~asleep)
        n_sub, h = self._active_substeps(particles, mass, speed, pair_row, partner, overlap, gaps, budget, dt)
        before = (self._list, self._wall_spring, self._x_built, self._ids_built, self._epoch, self.rebuilds)
        body = _Active(particles, index)
        self._rebuild(body, grid)
        frozen = frozen_all[index]
        if self.sleep:
            self._recall_springs(body, slept[index])
        load = np.zeros((index.size, 3))
        drag_active = np.empty((0, 3))
        if index.size:
            with kernels.threads_for(index.size):
                drag_active = self._substep_loop(body, mass[index], grid, forcing.uf[index], forcing.inv_tau[index],
                                                 forcing.accel[index], n_sub, h, budget if free.size else None,
                                                 frozen, load)
        self.stats["steps"] += 1
        if drag_active is None:
            # an active sphere went beyond the budget: the whole step again, single-rate, all awake
            (self._list, self._wall_spring, self._x_built, self._ids_built, self._epoch, self.rebuilds) = before
            self._rebuild(particles, grid)
            if self.sleep:
                self._recall_springs(particles, slept)
                self._set_asleep(particles, np.zeros(n, bool))
                self._frozen_keys, self._frozen_springs = np.empty(0, np.int64), np.empty((0, 3))
            self.stats["fallbacks"] += 1
            n_all = self.substeps(dt)[0]
            self.stats["pushes"] += n * n_all
            self.stats["active"] += n
            self.stats["substeps"] += n_all
            return self._single_rate_step(particles, grid, forcing, dt)
        drag = np.empty((n, 3))
        drag[index] = drag_active
        particles.x[index], particles.v[index], particles.omega[index] = body.x, body.v, body.omega
        x_free, v_free, drag_free = particles.x[free], particles.v[free], np.empty((free.size, 3))
        with kernels.threads_for(free.size):
            kernels.push(x_free, v_free, forcing.uf[free], forcing.inv_tau[free], forcing.accel[free], mass[free],
                         dt, True, drag_free)
            kernels.wrap_periodic(x_free, *grid.as_arrays())
        particles.x[free], particles.v[free], drag[free] = x_free, v_free, drag_free
        still = asleep & ~body_mask                # sleeping, untouched: the drag at rest
        drag[still] = (mass[still] * forcing.inv_tau[still])[:, None] * forcing.uf[still]
        touching = self._check_free(particles, grid, ~active & ~asleep, budget)
        moving = index.size - int(frozen.sum())
        self.stats["pushes"] += moving * n_sub + free.size
        self.stats["active"] += moving
        self.stats["substeps"] += n_sub
        if self.sleep:
            self._settle(particles, forcing, asleep, index, frozen, edge[index], load, touching)
            self.stats["frozen"] += int(frozen.sum()) * n_sub
            self.stats["asleep"] += int(asleep.sum())
        return drag

    def _active_substeps(self, particles, mass, speed, pair_row, partner, overlap, gaps, budget, dt):
        """Number and length (s) of the active spheres' sub-steps in a fluid step ``dt``, from the
        pairs within reach (``pair_row``, ``partner``, their ``overlap``, m), the spheres' gaps to
        the walls (m) and their speed bounds (m/s; module docstring); a fixed ``dt`` of the scene
        stands."""
        if self.fixed_dt is not None:
            return self.substeps(dt)
        impact, period = _time_bounds(pair_row, partner, overlap, particles.radius, mass, speed, gaps, budget,
                                      self.coef[0], self.coef[2])
        h = min(self._rayleigh_step, impact / self.steps_per_contact, period / self.steps_per_contact)
        n = max(1, math.ceil(dt / h * (1.0 - 1e-12)))
        return n, dt / n

    def _check_free(self, particles, grid, free, budget):
        """Raise :class:`MultirateError` if a free sphere touches a sphere or a wall; returns
        whether each sphere touches something (a sphere or a wall)."""
        row_start, partner = self._pairs(particles.x, particles.radius, 0.0, grid)
        rows = np.repeat(np.arange(particles.n), np.diff(row_start))
        touching = np.zeros(particles.n, bool)
        touching[rows] = touching[partner] = True
        hit = int((free[rows] | free[partner]).sum())
        if len(self.walls):
            walled = self.walls.distances(particles.x) < particles.radius[:, None]
            touching |= np.any(walled, axis=1)
            hit += int(np.sum(free[:, None] & walled))
        if hit:
            raise MultirateError(f"dem_hertz: {hit} contacts of free spheres at the end of a multi-rate step: the "
                                 f"skin bound (budget {budget:.3e} m) does not hold; run with "
                                 f"collisions.parameters.multirate = false")
        return touching

    # --- sleep (module docstring) --------------------------------------------------------------
    def _per_id(self, particles):
        """Grow the per-id sleep arrays to the particles' largest id."""
        size = int(particles.ids.max(initial=-1)) + 1
        have = self._sleep["asleep"].shape[0]
        if size > have:
            for name, a in self._sleep.items():
                grown = np.zeros((size,) + a.shape[1:], a.dtype)
                grown[:have] = a
                self._sleep[name] = grown

    def asleep(self, particles) -> np.ndarray:
        """(n,) bool: which of ``particles`` sleep (always false without ``sleep``)."""
        self._per_id(particles)
        return self._sleep["asleep"][particles.ids]

    def _set_asleep(self, particles, asleep):
        self._sleep["asleep"][particles.ids] = asleep
        self._sleep["quiet"][particles.ids[~asleep]] = 0

    def _wake(self, particles, forcing, asleep, active, pair_row, partner, overlap, reach):
        """Wake the sleeping spheres that an awake one faster than ``sleep_speed`` and not yet
        touching them may reach in this step (their gap within its ``reach`` MARGIN dt V_i, m),
        or whose fluid forcing has changed
        by more than ``wake_acceleration`` since they fell asleep. Returns (asleep, frozen, edge):
        the sleeping spheres held fixed among the active ones this step are the edge (within reach
        of an awake active sphere) and those touching the edge, so that the edge's contacts are
        all computed and its load (:meth:`_settle`) is complete."""
        moving = ~asleep & (np.einsum("ij,ij->i", particles.v, particles.v) > self.sleep_speed ** 2)
        # entering: not in contact yet (a touching one acts through the edge's load), and within
        # the mover's own budget MARGIN dt V (the sleeping one stays put)
        gap = -overlap
        reach = np.where(moving, reach, -1.0)
        hit = np.zeros(particles.n, bool)
        hit[pair_row[(gap > 0) & (gap <= reach[partner])]] = True
        hit[partner[(gap > 0) & (gap <= reach[pair_row])]] = True
        rest = self._sleep["rest"][particles.ids]
        forcing_now = forcing.accel + forcing.inv_tau[:, None] * forcing.uf
        drift = np.einsum("ij,ij->i", forcing_now - rest, forcing_now - rest) > self.wake_acceleration ** 2
        woken = asleep & (hit | drift)
        if woken.any():
            asleep = asleep & ~woken
            self._set_asleep(particles, asleep)
            self.stats["wakes"] += int(woken.sum())
        awake = active & ~asleep
        edge = np.zeros(particles.n, bool)
        edge[pair_row[awake[partner]]] = edge[partner[awake[pair_row]]] = True
        edge &= asleep
        touch = overlap > 0.0
        frozen = np.zeros(particles.n, bool)
        frozen[pair_row[touch & edge[partner]]] = frozen[partner[touch & edge[pair_row]]] = True
        frozen = (frozen & asleep) | edge
        return asleep, frozen, edge

    def _settle(self, particles, forcing, asleep, index, frozen, edge, load, touching):
        """After a step: an awake sphere that touches something and whose speed and last
        sub-step's acceleration are below ``sleep_speed`` and ``sleep_acceleration`` counts a
        quiet step, and after ``sleep_steps`` in a row falls asleep (at rest: v = omega = 0, its
        fluid forcing remembered); a held edge sphere whose load exceeds ``wake_acceleration``
        wakes. Then the springs of the contacts between sleeping spheres are remembered."""
        ids, sl = particles.ids, self._sleep
        acc2 = np.full(particles.n, np.inf)
        acc2[index] = np.einsum("ij,ij->i", load, load)
        speed2 = np.einsum("ij,ij->i", particles.v, particles.v)
        quiet = (~asleep & touching & (speed2 < self.sleep_speed ** 2) & (acc2 < self.sleep_acceleration ** 2))
        count = np.where(quiet, sl["quiet"][ids] + 1, 0)
        sl["quiet"][ids] = count
        falls = quiet & (count >= self.sleep_steps)
        if falls.any():
            particles.v[falls] = particles.omega[falls] = 0.0
            sl["rest"][ids[falls]] = forcing.accel[falls] + forcing.inv_tau[falls, None] * forcing.uf[falls]
            sl["asleep"][ids[falls]] = True
            self.stats["sleeps"] += int(falls.sum())
        loaded = index[edge & (acc2[index] > self.wake_acceleration ** 2)]
        if loaded.size:
            sl["asleep"][ids[loaded]] = False
            sl["quiet"][ids[loaded]] = 0
            self.stats["wakes"] += loaded.size
        throughout = np.zeros(sl["asleep"].shape[0], bool)
        throughout[ids[asleep]] = sl["asleep"][ids[asleep]]
        self._remember_springs(throughout)

    def _remember_springs(self, throughout):
        """Keep the springs of the list's contacts whose spheres both sleep now (by id pair, in
        ``_frozen_keys`` / ``_frozen_springs``, oriented from the lower id), and the wall springs
        of the sleeping spheres in the list; forget those of spheres that were awake at some time
        of the step (``throughout``, per id: asleep over the whole step). A sleeping sphere leaves
        the list when no awake sphere is near it: its contacts hold nonetheless."""
        sl = self._sleep
        asleep_id = sl["asleep"]
        keys, springs = self._frozen_keys, self._frozen_springs
        keep = throughout[keys >> 32] & throughout[keys & 0xFFFFFFFF]
        keys, springs = keys[keep], springs[keep]
        ids = self._ids_built
        row_ids, partner_ids = ids[self._pair_row], ids[self._list[1]]
        both = np.flatnonzero(asleep_id[row_ids] & asleep_id[partner_ids])
        pair_keys, sign = _pair_keys(row_ids[both], partner_ids[both])
        # a pair already remembered is held on both sides: its spring has not changed
        at = np.searchsorted(keys, pair_keys)
        new = (at == keys.size) | (keys[np.minimum(at, keys.size - 1)] != pair_keys) if keys.size else at >= 0
        if new.any():
            order = np.argsort(pair_keys[new])
            added = pair_keys[new][order]
            values = (self._list[4][:, both[new]] * sign[new]).T[order]
            at = np.searchsorted(keys, added)
            keys, springs = np.insert(keys, at, added), np.insert(springs, at, values, axis=0)
        self._frozen_keys, self._frozen_springs = keys, springs
        sleeping_rows = asleep_id[ids]
        sl["wall"][ids[sleeping_rows]] = self._wall_spring[sleeping_rows]

    def _recall_springs(self, body, asleep):
        """Into the list just built for ``body``: the remembered springs of its contacts between
        spheres that were asleep, and the wall springs of its spheres that were asleep at the
        start of the step (``asleep`` (body.n,) bool)."""
        keys = self._frozen_keys
        if keys.size:
            spring = self._list[4]
            pair_keys, sign = _pair_keys(body.ids[self._pair_row], body.ids[self._list[1]])
            at = np.minimum(np.searchsorted(keys, pair_keys), keys.size - 1)
            found = np.flatnonzero(keys[at] == pair_keys)
            spring[:, found] = (self._frozen_springs[at[found]] * sign[found, None]).T
        self._wall_spring[asleep] = self._sleep["wall"][body.ids[asleep]]

    # --- checkpoints --------------------------------------------------------------------------
    _LIST = ("row_start", "partner", "tr_start", "tr_pair", "spring")

    def state_arrays(self) -> dict:
        """The Verlet list with its tangential springs (pairs, one row of 3 a pair, and walls) and
        the positions it was built at, which decide the next rebuild: a resumed run continues
        bit-identically."""
        arrays = dict(zip(self._LIST, self._list))
        arrays["spring"] = self._list[4].T
        arrays.update(wall_spring=self._wall_spring, x_built=self._x_built, ids_built=self._ids_built,
                      epoch=np.array(self._epoch), rebuilds=np.array(self.rebuilds),
                      multirate_stats=np.array([self.stats[k] for k in sorted(self.stats)]),
                      multirate_stat_names=np.array(sorted(self.stats)))
        if self.sleep:
            arrays.update({f"sleep_{name}": a for name, a in self._sleep.items()})
            arrays.update(sleep_pair_keys=self._frozen_keys, sleep_pair_springs=self._frozen_springs)
        return arrays

    def restore(self, arrays: dict) -> None:
        row_start, partner, tr_start, tr_pair, spring = (np.array(arrays[name]) for name in self._LIST)
        self._set_list(row_start, partner, tr_start, tr_pair, np.ascontiguousarray(spring.T))
        self._wall_spring = np.array(arrays["wall_spring"])
        self._x_built, self._ids_built = np.array(arrays["x_built"]), np.array(arrays["ids_built"])
        self._epoch, self.rebuilds = int(arrays["epoch"]), int(arrays["rebuilds"])
        if "multirate_stats" in arrays:
            # checkpoints before sleep hold the first five counts, without their names
            names = (arrays["multirate_stat_names"] if "multirate_stat_names" in arrays else
                     ("active", "fallbacks", "pushes", "steps", "substeps"))
            self.stats.update(zip((str(k) for k in names), (int(c) for c in arrays["multirate_stats"])))
        if self.sleep and "sleep_asleep" in arrays:
            self._sleep = {name: np.array(arrays[f"sleep_{name}"]) for name in self._sleep}
            self._frozen_keys = np.array(arrays["sleep_pair_keys"])
            self._frozen_springs = np.array(arrays["sleep_pair_springs"])

    # --- neighbour list upkeep ---------------------------------------------------------------
    def _set_list(self, row_start, partner, tr_start, tr_pair, spring):
        """Take a Verlet list (springs as 3 x n_pairs) with its per-pair arrays: the row particle
        of each pair and the pair force and torque-arm buffers, 3 x n_pairs as the springs (the
        pair pass vectorises over pairs only with unit-stride pair data)."""
        self._list = (row_start, partner, tr_start, tr_pair, spring)
        self._pair_row = np.repeat(np.arange(row_start.shape[0] - 1), np.diff(row_start))
        self._pair_buffers = (np.empty((3, partner.shape[0])), np.empty((3, partner.shape[0])))

    def _stale(self, particles) -> bool:
        if particles.epoch != self._epoch:
            return True
        box, periodic = self._box, self._periodic
        return _moved_beyond(particles.x, self._x_built, box, periodic, 0.5 * self._skin_length)

    def _pairs(self, x, radius, skin_length, grid):
        """(row_start, partner): every pair of spheres closer than R_i + R_j + ``skin_length``
        (m), each once, on cell-sorted particles."""
        origin, spacing, shape, periodic = grid.as_arrays()
        box = spacing * shape
        n = x.shape[0]
        if n == 0:
            return np.zeros(1, np.int64), np.empty(0, np.int64)
        reach = 2.0 * float(radius.max(initial=0.0)) + skin_length
        ncell = np.maximum(1, np.floor(box / max(reach, 1e-300))).astype(np.int64)
        # no more cells than twice the particles: larger cells are still correct, and cheaper
        excess = (np.prod(ncell) / max(2 * n, 1000)) ** (1.0 / 3.0)
        if excess > 1.0:
            ncell = np.maximum(1, np.floor(ncell / excess)).astype(np.int64)
        for a in range(3):
            if periodic[a] and ncell[a] < 3:
                raise CollisionModelError(
                    f"dem_hertz: the periodic box along axis {a} ({box[a]:.3e} m) must hold at least three "
                    f"contact ranges d_max (1 + skin) = {reach:.3e} m")
        cell_size = box / ncell
        self._box, self._periodic = box, periodic
        key = np.empty(n, np.int64)
        _cell_keys(x, origin, cell_size, ncell, periodic, key)
        order, start = kernels.counting_sort(key, int(np.prod(ncell)))
        count = np.empty(n, np.int64)
        row_start = np.zeros(n + 1, np.int64)
        args = (x, radius, skin_length, origin, cell_size, ncell, periodic, box, order, start, _HALF_STENCIL, count,
                row_start)
        _neighbour_pass(False, *args, np.empty(0, np.int64))
        np.cumsum(count, out=row_start[1:])
        partner = np.empty(row_start[-1], np.int64)
        _neighbour_pass(True, *args, partner)
        return row_start, partner

    def _rebuild(self, particles, grid):
        """Verlet list of the current positions, springs carried over from the previous list."""
        self._skin_length = self.skin * float(particles.d.max(initial=0.0))
        row_start, partner = self._pairs(particles.x, particles.radius, self._skin_length, grid)
        tr_pair, tr_start = kernels.counting_sort(partner, particles.n)
        spring = np.zeros((3, partner.shape[0]))
        wall_spring = np.zeros((particles.n, len(self.walls), 3))
        if self._list is not None:
            old_index_of_id = np.full(max(int(self._ids_built.max(initial=-1)) + 1, 1), -1, np.int64)
            old_index_of_id[self._ids_built] = np.arange(self._ids_built.shape[0])
            old_row_start, old_partner, _, _, old_spring = self._list
            _carry_springs(particles.ids, row_start, partner, old_index_of_id, old_row_start, old_partner,
                           old_spring, spring)
            known = particles.ids < old_index_of_id.shape[0]
            rows = np.where(known, old_index_of_id[np.where(known, particles.ids, 0)], -1)
            wall_spring[rows >= 0] = self._wall_spring[rows[rows >= 0]]
        self._set_list(row_start, partner, tr_start, tr_pair, spring)
        self._wall_spring = wall_spring
        self._x_built = particles.x.copy()
        self._ids_built = particles.ids.copy()
        self._epoch = particles.epoch
        self.rebuilds += 1


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _pair_keys(ids_a, ids_b):
    """(key, sign) of id pairs: lower id << 32 | higher id, and +1 where ``ids_a`` is the lower
    (a spring stored from the lower id's side changes sign seen from the other)."""
    lower = np.minimum(ids_a, ids_b)
    return (lower << 32) | np.maximum(ids_a, ids_b), np.where(ids_a < ids_b, 1.0, -1.0)


def hertz_contact_time(mstar, rstar, estar, speed):
    """Duration (s) of an undamped Hertz impact at relative ``speed`` (m/s):
    t_c = 2.87 (m*^2 / (R* E*^2 v))^(1/5)."""
    return HERTZ_CONTACT_TIME * (mstar ** 2 / (rstar * estar ** 2 * speed)) ** 0.2


def free_speed_bound(v, forcing, dt):
    """Largest speed (m/s) of each sphere over a step ``dt`` (s) without contacts: the exact
    push's velocity is a convex combination of v and v_inf = u_f + a / inv_tau, so
    max(|v|, |v_inf|); without drag (inv_tau = 0) |v| + |a| dt."""
    speed = np.linalg.norm(v, axis=1)
    bound = speed + np.linalg.norm(forcing.accel, axis=1) * dt
    drag = forcing.inv_tau > 0
    terminal = forcing.uf[drag] + forcing.accel[drag] / forcing.inv_tau[drag, None]
    bound[drag] = np.maximum(speed[drag], np.linalg.norm(terminal, axis=1))
    return bound


class _Active:
    """Copies of the active spheres' state, as the list upkeep and the sub-steps see particles."""

    def __init__(self, particles, index):
        self.x, self.v, self.omega = particles.x[index], particles.v[index], particles.omega[index]
        self.radius, self.d, self.ids = particles.radius[index], particles.d[index], particles.ids[index]
        self.n, self.epoch = index.size, particles.epoch


MODEL = HertzDEM
