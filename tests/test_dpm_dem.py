"""Hertz-Mindlin DEM: impacts against Hertz theory and the restitution it was given, Coulomb
sliding, a poured bed's packing fraction, and the rejection of unusable input."""
import numba
import numpy as np
import pytest

from dpm.collisions import ParticleForcing, make_collision_model
from dpm.collisions.dem_hertz import DEMStepError, _rebound, damping_coefficient, hertz_contact_time
from dpm.grid import Grid
from dpm.particles import ParticleError, Particles
from dpm.walls import Cylinder, Plane, Walls, make_walls

R, RHO, E, NU = 5e-4, 2500.0, 1e7, 0.3           # 1 mm glass-like spheres, softened as DEM does
MASS = RHO * np.pi / 6 * (2 * R) ** 3
BOX = Grid((0, 0, 0), (0.01, 0.01, 0.01), (1, 1, 1))
FLOOR = Walls([Plane((0, 0, 0), (0, 0, 1))])


def _crossing(t, gap):
    """Times where ``gap`` changes sign, linearly interpolated between samples."""
    s = np.flatnonzero(np.sign(gap[1:]) != np.sign(gap[:-1]))
    return t[s] + (t[s + 1] - t[s]) * gap[s] / (gap[s] - gap[s + 1])


def _impact(particles, walls, restitution, speed, gap_of):
    """Run one step per sample through an impact; returns (contact duration, final particles)."""
    model = make_collision_model("dem_hertz", walls, youngs_modulus=E, poisson_ratio=NU,
                                 restitution=restitution, impact_velocity=speed)
    model.prepare(particles, BOX, 1e-5)
    h = model.largest_stable_step
    still = ParticleForcing.still(particles.n)
    times, gaps = [0.0], [gap_of(particles)]
    while len(times) < 20000 and not (gaps[-1] > 0 and min(gaps) < 0):
        model.advance(particles, BOX, still, h)
        times.append(times[-1] + h)
        gaps.append(gap_of(particles))
    start, end = _crossing(np.array(times), np.array(gaps))
    return end - start, model


@pytest.mark.verification
@pytest.mark.parametrize("restitution", [1.0, 0.9, 0.5])
def test_sphere_on_plane_impact(restitution):
    speed = 0.5
    p = Particles([[0.005, 0.005, R + 1e-7]], d=2 * R, rho=RHO, v=[[0.0, 0.0, -speed]])
    duration, model = _impact(p, FLOOR, restitution, speed, lambda q: q.x[0, 2] - R)
    assert p.v[0, 2] / speed == pytest.approx(restitution, rel=0.02)
    # Hertz (undamped): t_c = 2.87 (m*^2 / (R* E*^2 v0))^(1/5); with damping, the same contact
    # stretched by the dimensionless damped contact time
    stretch = _rebound(damping_coefficient(restitution))[1] / _rebound(0.0)[1]
    expected = hertz_contact_time(MASS, R, model.coef[2], speed) * stretch
    assert duration == pytest.approx(expected, rel=0.02)
    np.testing.assert_allclose(p.v[0, :2], 0.0, atol=1e-12)


@pytest.mark.verification
@pytest.mark.parametrize("restitution", [1.0, 0.7])
def test_sphere_sphere_impact(restitution):
    speed = 0.4                                       # each sphere; relative speed 2 * speed
    p = Particles([[0.004, 0.005, 0.005], [0.006, 0.005, 0.005]], d=2 * R, rho=RHO,
                  v=[[speed, 0, 0], [-speed, 0, 0]])
    # place them just apart along a skewed line so that the kernel's frame is not axis-aligned
    axis = np.array([1.0, 0.3, -0.2]) / np.linalg.norm([1.0, 0.3, -0.2])
    centre = np.array([0.005, 0.005, 0.005])
    p.x[:] = [centre - (R + 1e-7) * axis, centre + (R + 1e-7) * axis]
    p.v[:] = [speed * axis, -speed * axis]
    duration, model = _impact(p, Walls(), restitution, 2 * speed,
                              lambda q: np.linalg.norm(q.x[1] - q.x[0]) - 2 * R)
    rebound = (p.v[1] - p.v[0]) @ axis / (2 * speed)
    assert rebound == pytest.approx(restitution, rel=0.02)
    stretch = _rebound(damping_coefficient(restitution))[1] / _rebound(0.0)[1]
    expected = hertz_contact_time(MASS / 2, R / 2, model.coef[0], 2 * speed) * stretch
    assert duration == pytest.approx(expected, rel=0.02)
    np.testing.assert_allclose(p.momentum(), 0.0, atol=1e-15)   # Newton's third law, exactly


@pytest.mark.verification
def test_sliding_sphere_obeys_coulomb_then_rolls():
    """A sphere launched without spin on a plane slides at deceleration mu g until
    v = omega R, at t = 2 v0 / (7 mu g), and then rolls on at 5/7 v0."""
    mu, g, v0 = 0.3, 9.81, 0.2
    model = make_collision_model("dem_hertz", FLOOR, youngs_modulus=E, poisson_ratio=NU, restitution=0.5,
                                 friction=mu, impact_velocity=0.1)
    k = 4.0 / 3.0 * model.coef[2] * np.sqrt(R)
    rest = (MASS * g / k) ** (2.0 / 3.0)             # static Hertz overlap under the sphere's weight
    p = Particles([[0.002, 0.005, R - rest]], d=2 * R, rho=RHO, v=[[v0, 0, 0]])
    model.prepare(p, BOX, 1e-4)
    gravity = ParticleForcing.still(1, (0.0, 0.0, -g))
    t_roll = 2 * v0 / (7 * mu * g)
    dt = t_roll / 40
    speeds = []
    for _ in range(60):
        model.advance(p, BOX, gravity, dt)
        speeds.append(p.v[0, 0])
    deceleration = -(speeds[30] - speeds[5]) / (25 * dt)
    assert deceleration == pytest.approx(mu * g, rel=0.02)
    assert speeds[-1] == pytest.approx(5.0 / 7.0 * v0, rel=0.02)
    assert p.omega[0, 1] * R == pytest.approx(speeds[-1], rel=0.02)     # rolling without slip


def poured_bed(seed=11, multirate=False, sleep=False):
    """About 1000 frictional spheres (an 8 x 8 x 16 lattice of spacing 1.5 d, each jittered by up to
    0.2 d with ``seed``) rained into a laterally periodic box for 0.3 s, single- or multi-rate,
    with or without sleep.

    Returns (kinetic energy / (n m g d), packing fraction of the bed's interior, model, particles): the
    interior lies 1.5 d above the floor (its ordering) and 1 d below the third-highest layer's
    worth of spheres (the rough surface)."""
    d, n_side, layers = 2 * R, 8, 16
    width = n_side * 1.5 * d
    grid = Grid((0, 0, 0), (width, width, 40 * d), (1, 1, 1), periodic=(True, True, False))
    rng = np.random.default_rng(seed)
    lattice = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), np.arange(layers), indexing="ij"),
                       -1).reshape(-1, 3)
    x = (lattice + 0.5) * 1.5 * d + rng.uniform(-0.2, 0.2, lattice.shape) * d
    p = Particles(x, d=d, rho=RHO)
    model = make_collision_model("dem_hertz", Walls([Plane((0, 0, 0), (0, 0, 1))]), youngs_modulus=1e6,
                                 poisson_ratio=NU, restitution=0.3, friction=0.5, impact_velocity=1.0,
                                 steps_per_contact=20, multirate=multirate, sleep=sleep)
    gravity = ParticleForcing.still(p.n, (0.0, 0.0, -9.81))
    model.prepare(p, grid, 1e-3)
    for _ in range(300):
        model.advance(p, grid, gravity, 1e-3)
    top = np.sort(p.x[:, 2])[-3 * n_side ** 2]   # below the rough surface layer
    lo, hi = 1.5 * d, top - 1.0 * d              # away from the floor's ordering and the surface
    inside = (p.x[:, 2] > lo) & (p.x[:, 2] < hi)
    packing = inside.sum() * np.pi / 6 * d ** 3 / (width ** 2 * (hi - lo))
    return p.kinetic_energy() / (p.n * MASS * 9.81 * d), packing, model, p


@pytest.mark.verification
def test_poured_bed_packing_fraction():
    """The poured bed comes to rest in a random packing between random loose (0.55) and random
    close (0.64) packing. Over jitter seeds 1-20 (benchmarks/seed_spread_dpm.md) the packing is
    0.5605-0.5889 (mean 0.5706, std dev 0.0064; the test's seed 11: 0.5651) and the kinetic energy
    below 2.1e-6 n m g d: the bounds are the published packing limits, not fitted to these runs,
    and the loose one lies 3.2 std devs below the mean."""
    energy, packing, *_ = poured_bed()
    assert energy < 1e-3          # at rest
    assert 0.55 <= packing <= 0.64, packing


@pytest.mark.verification
def test_multirate_poured_bed_packs_as_single_rate():
    """The poured bed, multi-rate: at rest, with a packing within 3 std devs (0.019) of the
    single-rate mean over jitter seeds 1-20 (0.5706, std dev 0.0064, benchmarks/seed_spread_dpm.md;
    a single-rate seed falls outside with probability 0.3%)."""
    energy, packing, *_ = poured_bed(multirate=True)
    assert energy < 1e-3
    assert abs(packing - 0.5706) <= 3 * 0.0064, packing


@pytest.mark.verification
def test_poured_bed_falls_asleep_and_packs_as_single_rate():
    """The poured bed with sleep: nearly every sphere asleep at the end (the bed rests: measured
    1020 of 1024), at rest, with a packing within the same 3 std devs of the single-rate mean as
    multi-rate (measured 0.569)."""
    energy, packing, model, p = poured_bed(multirate=True, sleep=True)
    stats = model.stats
    assert stats["sleeps"] > 1000 and stats["wakes"] > 0          # some were woken (and slept again)
    assert model.asleep(p).mean() >= 0.9
    assert energy < 1e-3
    assert abs(packing - 0.5706) <= 3 * 0.0064, packing


@pytest.mark.unit
def test_too_large_step_is_rejected_with_the_largest_stable_step():
    p = Particles([[0.005, 0.005, 0.005]], d=2 * R, rho=RHO)
    model = make_collision_model("dem_hertz", FLOOR, youngs_modulus=E, dt=1e-3)
    with pytest.raises(DEMStepError, match=r"largest stable step is \d\.\d{3}e-0\d s") as err:
        model.prepare(p, BOX, 1e-2)
    stable = float(str(err.value).split("largest stable step is ")[1].split(" s")[0])
    ok = make_collision_model("dem_hertz", FLOOR, youngs_modulus=E, dt=0.99 * stable)
    ok.prepare(p, BOX, 1e-2)
    assert ok.largest_stable_step == pytest.approx(stable, rel=1e-3)


@pytest.mark.unit
def test_overlapping_particles_and_particles_in_walls_are_rejected():
    model = make_collision_model("dem_hertz", FLOOR, youngs_modulus=E)
    pair = Particles([[0.004, 0.005, 0.005], [0.004 + 1.8 * R, 0.005, 0.005]], d=2 * R, rho=RHO)
    with pytest.raises(ParticleError, match="overlap by 0.1 of the smaller diameter"):
        model.prepare(pair, BOX, 1e-3)
    sunk = Particles([[0.004, 0.005, -1e-5]], d=2 * R, rho=RHO)
    with pytest.raises(ParticleError, match="inside wall 0"):
        model.prepare(sunk, BOX, 1e-3)
    pressed = Particles([[0.004, 0.005, 0.5 * R]], d=2 * R, rho=RHO)
    with pytest.raises(ParticleError, match="overlaps wall 0 by"):
        model.prepare(pressed, BOX, 1e-3)


@pytest.mark.unit
def test_unknown_model_and_parameters_are_named():
    from dpm.collisions import CollisionModelError
    with pytest.raises(CollisionModelError, match=r"must be one of \['none', .*'dem_hertz'.*\], got 'hard_sphere'"):
        make_collision_model("hard_sphere")
    with pytest.raises(CollisionModelError, match="restitution must be in"):
        make_collision_model("dem_hertz", restitution=0.0)
    with pytest.raises(CollisionModelError, match="multirate must be true or false, got yes"):
        make_collision_model("dem_hertz", multirate="yes")
    with pytest.raises(CollisionModelError, match="unexpected keyword argument 'stiffness'"):
        make_collision_model("dem_hertz", stiffness=1.0)


@pytest.mark.verification
def test_impact_on_the_inside_of_a_cylinder():
    """The annulus's outer wall: a radial impact on the inside of a cylinder rebounds with the
    restitution and the Hertz contact time. Walls are taken as locally flat (R* = R); for a wall
    radius of 50 R the true 1/R* = 1/R - 1/R_wall would lengthen t_c by only 0.4%."""
    speed, radius = 0.5, 50 * R
    wall = Walls([Cylinder((0.005, 0.005, 0.0), (0.0, 0.0, 1.0), radius, inside=True)])
    p = Particles([[0.005 + radius - R - 1e-7, 0.005, 0.005]], d=2 * R, rho=RHO, v=[[speed, 0.0, 0.0]])
    duration, model = _impact(p, wall, 0.7, speed, lambda q: radius - R - (q.x[0, 0] - 0.005))
    assert -p.v[0, 0] / speed == pytest.approx(0.7, rel=0.02)
    stretch = _rebound(damping_coefficient(0.7))[1] / _rebound(0.0)[1]
    expected = hertz_contact_time(MASS, R, model.coef[2], speed) * stretch
    assert duration == pytest.approx(expected, rel=0.02)


@pytest.mark.unit
def test_wall_distances_and_normals():
    walls = Walls([Plane((0, 0, 1.0), (0, 0, -2.0)),
                   Cylinder((0, 0, 0), (0, 0, 1), 2.0, inside=True),
                   Cylinder((0, 0, 0), (0, 0, 3), 1.0, inside=False)])
    x = np.array([[1.5, 0.0, 0.25], [0.0, -1.2, 0.5]])
    np.testing.assert_allclose(walls.distances(x), [[0.75, 0.5, 0.5], [0.5, 0.8, 0.2]])
    with pytest.raises(ValueError, match=r"walls\[0\].type must be one of \['cylinder', 'plane'\]"):
        make_walls([{"type": "sphere"}])
    with pytest.raises(ValueError, match="cylinder radius must be > 0 m"):
        make_walls([{"type": "cylinder", "point": [0, 0, 0], "axis": [0, 0, 1], "radius": 0.0}])


@pytest.mark.unit
def test_same_answer_on_any_thread_count():
    """The pair pass is vectorised over pairs and its pairs are shared out between threads at any
    index: a jostled, overlapping bed of > 20000 spheres (parallel kernels) must come out bit-identical
    on one thread and on all of them."""
    d, n_side, layers = 2 * R, 30, 24
    width = n_side * 0.99 * d
    grid = Grid((0, 0, 0), (width, width, 2 * layers * d), (1, 1, 1), periodic=(True, True, False))
    lattice = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), np.arange(layers), indexing="ij"),
                       -1).reshape(-1, 3)
    rng = np.random.default_rng(5)
    x0 = (lattice + 0.5) * 0.99 * d + rng.uniform(-0.003, 0.003, lattice.shape) * d   # 0.4-1.6% overlaps
    v0, omega0 = rng.normal(scale=0.01, size=x0.shape), rng.normal(scale=20.0, size=x0.shape)

    def run(threads):
        p = Particles(x0.copy(), d=d, rho=RHO, v=v0.copy())
        p.omega[:] = omega0
        model = make_collision_model("dem_hertz", FLOOR, youngs_modulus=E, poisson_ratio=NU, restitution=0.7,
                                     friction=0.3, impact_velocity=0.1)
        gravity = ParticleForcing.still(p.n, (0.0, 0.0, -9.81))
        saved = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            model.prepare(p, grid, 1e-4)
            model.advance(p, grid, gravity, 10 * model.largest_stable_step)
        finally:
            numba.set_num_threads(saved)
        return p
    one, two = run(1), run(numba.config.NUMBA_NUM_THREADS)
    assert one.n > 20000 and np.any(one.omega != omega0)
    np.testing.assert_array_equal(one.x, two.x)
    np.testing.assert_array_equal(one.v, two.v)
    np.testing.assert_array_equal(one.omega, two.omega)


# --- multi-rate stepping -------------------------------------------------------------------------
@pytest.mark.unit
def test_free_sphere_multirate_is_the_exact_push():
    """Far from anything, a sphere takes each fluid step in one exact push: its trajectory is the
    exact solution of dv/dt = (u_f - v) / tau + a to rounding, and its velocity and mean drag are
    the single-rate sub-steps' to rounding (the exponential push composes exactly over sub-steps);
    the single-rate position lags the exact one by the symplectic sub-steps' first-order error,
    at most h |v_end - v_0|."""
    uf, inv_tau, accel = np.array([0.003, 0.0, -0.001]), 500.0, np.array([0.0, 0.0, -6.0])
    v0, x0, dt, steps = np.array([0.01, -0.02, 0.0]), np.array([0.005, 0.005, 0.005]), 1e-3, 5

    def run(multirate):
        p = Particles([x0], d=2 * R, rho=RHO, v=[v0])
        model = make_collision_model("dem_hertz", FLOOR, youngs_modulus=E, multirate=multirate)
        forcing = ParticleForcing(uf[None].copy(), np.array([inv_tau]), accel[None].copy())
        model.prepare(p, BOX, dt)
        drag = np.mean([model.advance(p, BOX, forcing, dt)[0] for _ in range(steps)], axis=0)
        return p, drag, model
    multi, drag_multi, model = run(True)
    single, drag_single, single_model = run(False)
    assert model.stats["pushes"] == steps and model.stats["active"] == 0     # free throughout
    t, v_inf = steps * dt, uf + accel / inv_tau
    decay = np.exp(-t * inv_tau)
    v_exact = v_inf + (v0 - v_inf) * decay
    x_exact = x0 + v_inf * t + (v0 - v_inf) * (1 - decay) / inv_tau
    np.testing.assert_allclose(multi.v[0], v_exact, rtol=0, atol=1e-15)
    np.testing.assert_allclose(multi.x[0], x_exact, rtol=0, atol=1e-16)
    np.testing.assert_allclose(single.v[0], multi.v[0], rtol=0, atol=1e-14)
    np.testing.assert_allclose(drag_single, drag_multi, rtol=1e-10)
    h = single_model.substeps(dt)[1]
    assert np.all(np.abs(single.x[0] - x_exact) <= h * np.abs(v_exact - v0) + 1e-16)


def _head_on(multirate, restitution, dt, gap):
    """Two spheres closing at 2 x 0.4 m/s along a skewed line from ``gap`` (m) apart, stepped by
    ``dt`` (s) until they have separated again; returns (particles, model, axis)."""
    speed = 0.4
    axis = np.array([1.0, 0.3, -0.2]) / np.linalg.norm([1.0, 0.3, -0.2])
    centre = np.array([0.005, 0.005, 0.005])
    offset = (R + gap / 2) * axis
    p = Particles([centre - offset, centre + offset], d=2 * R, rho=RHO, v=[speed * axis, -speed * axis])
    model = make_collision_model("dem_hertz", Walls(), youngs_modulus=E, poisson_ratio=NU, restitution=restitution,
                                 impact_velocity=2 * speed, multirate=multirate)
    model.prepare(p, BOX, dt)
    still = ParticleForcing.still(p.n)
    for _ in range(int(2 * gap / (2 * speed) / dt) + 2):
        model.advance(p, BOX, still, dt)
    return p, model, axis


@pytest.mark.verification
@pytest.mark.parametrize("restitution", [1.0, 0.7])
def test_multirate_head_on_collision_from_outside_the_skin(restitution):
    """Two spheres that start free (1 mm apart, beyond the skin) collide inside an active step:
    the rebound speed is the restitution, within the single-rate test's 2%, and momentum is
    conserved; the steps before the collision were single exact pushes."""
    p, model, axis = _head_on(True, restitution, 1e-4, 1e-3)
    rebound = (p.v[1] - p.v[0]) @ axis / 0.8
    assert rebound == pytest.approx(restitution, rel=0.02)
    np.testing.assert_allclose(p.momentum(), 0.0, atol=1e-15)
    assert model.stats["fallbacks"] == 0
    assert model.stats["active"] < 2 * model.stats["steps"]         # some steps had both free


@pytest.mark.unit
def test_multirate_guard_fires_when_the_skin_bound_is_wrong(monkeypatch):
    """With the speed bound forced to zero, two free spheres closing 0.8 mm in a step from 0.5 mm
    apart end it overlapping: the guard must stop the run rather than let them pass."""
    from dpm.collisions import dem_hertz
    monkeypatch.setattr(dem_hertz, "free_speed_bound", lambda v, forcing, dt: np.zeros(v.shape[0]))
    with pytest.raises(dem_hertz.MultirateError, match=r"contacts of free spheres .*multirate = false"):
        _head_on(True, 0.7, 1e-3, 5e-4)


@pytest.mark.unit
def test_multirate_falls_back_when_an_active_sphere_leaves_the_budget():
    """A sphere pressed 4% of d into the floor at rest is shot off at ~1 m/s, much further in one
    step than the budget (the Verlet skin: nothing moves at the start): the step is redone
    single-rate, bit-identical to a single-rate model's, while another sphere waits free."""
    def start():
        return Particles([[0.003, 0.005, R - 0.04 * 2 * R], [0.007, 0.005, 0.005]], d=2 * R, rho=RHO)

    out = []
    for multirate in (True, False):
        p = start()
        model = make_collision_model("dem_hertz", FLOOR, youngs_modulus=E, restitution=0.9, multirate=multirate)
        model.prepare(p, BOX, 1e-3)
        drag = model.advance(p, BOX, ParticleForcing.still(p.n), 1e-3)
        out.append((p, drag, model))
    (multi, drag_multi, model), (single, drag_single, _) = out
    assert model.stats["fallbacks"] == 1
    assert multi.v[0, 2] > 0.5
    np.testing.assert_array_equal(multi.x, single.x)
    np.testing.assert_array_equal(multi.v, single.v)
    np.testing.assert_array_equal(drag_multi, drag_single)


# --- sleep -----------------------------------------------------------------------------------------
@pytest.mark.verification
def test_sleeping_sphere_that_is_hit_wakes_and_the_collision_conserves_momentum():
    """A sphere at rest on a frictionless floor falls asleep (held exactly still), then another
    sliding along the floor at 5 cm/s hits it head-on: the sleeping one wakes before the contact,
    and the collision conserves momentum along the floor to round-off (the floor pushes only
    along z) with the restitution's exchange, v_A = (1 + e) v_0 / 2 within the head-on test's 2%;
    held fixed instead, it would have sent the striker back at -e v_0."""
    e, v0, dt = 0.9, 0.05, 1e-3
    overlap = (MASS * 9.81 / (4.0 / 3.0 * E / (1.0 - NU ** 2) * np.sqrt(R))) ** (2.0 / 3.0)    # at rest
    z = R - overlap
    p = Particles([[0.006, 0.005, z], [0.006 - 10 * R, 0.005, z]], d=2 * R, rho=RHO, v=[[0.0, 0, 0], [v0, 0, 0]])
    model = make_collision_model("dem_hertz", FLOOR, youngs_modulus=E, poisson_ratio=NU, restitution=e,
                                 wall_friction=0.0, impact_velocity=2 * v0, multirate=True, sleep=True)
    gravity = ParticleForcing.still(p.n, (0.0, 0.0, -9.81))
    model.prepare(p, BOX, dt)
    slept_at, woke_at = None, None
    for step in range(200):
        x_before = p.x[0].copy()
        was_asleep = model.asleep(p)[0]
        model.advance(p, BOX, gravity, dt)
        if was_asleep:
            assert slept_at is not None or step == 0
        if model.asleep(p)[0] and slept_at is None:
            slept_at = step
        if was_asleep and model.asleep(p)[0]:
            np.testing.assert_array_equal(p.x[0], x_before)        # frozen
        if slept_at is not None and not model.asleep(p)[0] and woke_at is None:
            woke_at = step
            assert p.x[0, 0] - p.x[1, 0] > 2 * R                    # woken before they touch
            p_x = MASS * v0
        if woke_at is not None and p.x[0, 0] - p.x[1, 0] > 2 * R + 1e-4 and p.v[0, 0] > 0:
            break
    assert slept_at is not None and slept_at < 40 and woke_at is not None
    assert model.stats["wakes"] >= 1
    assert MASS * (p.v[0, 0] + p.v[1, 0]) == pytest.approx(p_x, rel=1e-12)
    assert p.v[0, 0] == pytest.approx((1 + e) / 2 * v0, rel=0.02)
    assert p.v[1, 0] > 0
