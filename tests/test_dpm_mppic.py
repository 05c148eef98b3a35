"""MPPIC: a settling suspension stops as a bed whose packing stress carries its weight, below
close packing and without overshoot; parcels conserved; same seed, same answer."""
import numba
import numpy as np
import pytest
from scipy.optimize import brentq

from dpm.collisions import CollisionModelError, ParticleForcing, make_collision_model
from dpm.grid import Grid
from dpm.particles import Particles, held_components
from dpm.walls import Cylinder, Walls

# the seed's channel suspension (DESIGN.md section 5): glass in glycerol/water
D, RHO_P, RHO_F, ETA, G = 73e-6, 2540.0, 1220.0, 0.1, 9.81
TAU = RHO_P * D ** 2 / (18 * ETA)
U_STOKES = (RHO_P - RHO_F) * G * D ** 2 / (18 * ETA)
CHANNEL_H, CHANNEL_W = 5e-3, 1e-3


def _suspension(theta0, grid, seed, weight=1.0):
    rng = np.random.default_rng(seed)
    extent = grid.upper - np.asarray(grid.origin)
    n = int(theta0 * np.prod(extent) / (np.pi / 6 * D ** 3 * weight))
    p = Particles(grid.origin + rng.random((n, 3)) * extent, d=D, rho=RHO_P, weight=weight)
    still_fluid = ParticleForcing(np.zeros((n, 3)), np.full(n, 1.0 / TAU),
                                  np.tile([0.0, 0.0, -G * (1 - RHO_F / RHO_P)], (n, 1)))
    return p, still_fluid


def _channel_column(phi, nz, dt, seed=2, model_seed=1):
    """A 5 mm x 1 mm section of the seed's channel (periodic along x, walls elsewhere) holding
    parcels of 10 spheres at solid fraction phi (placed at random with ``seed``), nz cells over the
    height, prepared for dt (isotropy model seeded with ``model_seed``)."""
    grid = Grid.from_box((0, 0, 0), (5e-3, CHANNEL_W, CHANNEL_H), (5, 4, nz), (True, False, False))
    rng = np.random.default_rng(seed)
    n = int(phi * CHANNEL_H * 5e-3 * CHANNEL_W / (np.pi / 6 * D ** 3 * 10))
    p = Particles(np.c_[rng.random(n) * 5e-3, D / 2 + rng.random(n) * (CHANNEL_W - D),
                        D / 2 + rng.random(n) * (CHANNEL_H - D)], d=D, rho=RHO_P, weight=10.0)
    model = make_collision_model("mppic", Walls.box(grid), seed=model_seed)
    model.prepare(p, grid, dt)
    forcing = ParticleForcing(np.zeros((n, 3)), np.full(n, 1.0 / TAU),
                              np.tile([0.0, 0.0, -G * (1 - RHO_F / RHO_P)], (n, 1)))
    return grid, p, model, forcing


def settle_bed(seed=0, model_seed=1, packing="limited", dt=0.02, duration=32.0):
    """A 1.25 mm column at theta0 = 0.2 (parcels placed at random with ``seed``) settling for
    ``duration`` s (32 s: the 1.5 mm column settles in ~27 s) in steps of ``dt`` under packing
    stress 1 Pa theta^3 / (0.6 - theta) (isotropy model seeded with ``model_seed``).

    Returns a dict: the largest cell theta ever, the bottom layer's mean theta (history), the mean
    |v_z| at the end, whether parcels and solid volume were conserved, and the bottom theta at which
    the stress at the first cell centre carries the weight of the bed above it."""
    grid = Grid((0, 0, 0), (2.5e-4, 2.5e-4, 1.25e-4), (8, 8, 12), periodic=(True, True, False))
    theta0, theta_cp = 0.2, 0.6
    p, still = _suspension(theta0, grid, seed=seed)
    model = make_collision_model("mppic", Walls.box(grid), packing_pressure=1.0, packing_exponent=3.0,
                                 close_packing=theta_cp, seed=model_seed, packing=packing)
    model.prepare(p, grid, dt)
    n0, volume0 = p.n, p.parcel_volume.sum()
    bottom = []
    peak = 0.0
    for _ in range(int(round(duration / dt))):
        model.advance(p, grid, still, dt)
        peak = max(peak, model.theta.max())
        bottom.append(model.theta[:, :, 0].mean())
    dz = grid.spacing[2]
    weight = (RHO_P - RHO_F) * G * theta0 * grid.upper[2]      # Pa, all of the solids per unit area

    def stress_balance(theta):
        return 1.0 * theta ** 3 / (theta_cp - theta) - (weight - (RHO_P - RHO_F) * G * theta * dz / 2)
    return {"peak": peak, "bottom": np.array(bottom), "mean_abs_vz": np.abs(p.v[:, 2]).mean(),
            "conserved": p.n == n0 and model.theta.sum() * grid.cell_volume == pytest.approx(volume0, rel=1e-12),
            "expected": brentq(stress_balance, 0.3, theta_cp - 1e-9)}


@pytest.mark.verification
def test_packing_stress_stops_a_settling_bed_near_close_packing():
    """The bed stops below close packing, approached from below, at the bottom theta where the
    packing stress carries its weight. Over placement/isotropy seeds 1-20 and the test's 0/1
    (benchmarks/seed_spread_dpm.md): peak theta 0.5592-0.5674, bottom theta 0.5511-0.5515 (never
    above its final value), within 4e-4 of the stress balance, mean |v_z| below 0.004 U_Stokes:
    the bounds hold with a wide margin for any placement."""
    bed = settle_bed()
    theta_cp, bottom = 0.6, bed["bottom"]
    assert bed["peak"] < theta_cp                # never beyond close packing
    assert bottom[-1] > 0.9 * theta_cp          # ... but near it
    assert max(bottom) < bottom[-1] * 1.005     # approached from below: no overshoot
    assert bed["mean_abs_vz"] < 0.02 * U_STOKES          # the bed is at rest
    assert bed["conserved"]
    # the packing stress at the first cell centre carries the weight of the bed above it
    assert bottom[-1] == pytest.approx(bed["expected"], rel=0.01)


@pytest.mark.verification
@pytest.mark.parametrize("dt", [0.04, 0.2])
def test_implicit_packing_holds_the_bed_where_its_stress_carries_the_weight(dt):
    """packing = "implicit" (the packing acceleration of a backward-Euler step, module docstring
    5b) on the same column, at 2x and 10x its step (where the explicit stress is an unstable
    diffusion near close packing): the bed comes to rest, never beyond close packing, with the
    bottom theta where the stress at the first cell centre carries the bed's weight. The face
    diffusivity is the secant of the stress, so that at rest the flux is the explicit force's
    stress difference, and the bound is the same 1%: measured 0.5495 (dt 0.04) and 0.5476 (dt 0.2)
    against 0.5513, mean |v_z| 0.003 U_Stokes at 64 s (at 32 s the top layer was still settling:
    0.016). With the arithmetic mean of sigma' on the faces the bottom theta was 0.5455, 1.0% low."""
    bed = settle_bed(packing="implicit", dt=dt, duration=64.0)
    assert bed["peak"] < 0.6
    assert bed["mean_abs_vz"] < 0.02 * U_STOKES
    assert bed["conserved"]
    assert bed["bottom"][-1] == pytest.approx(bed["expected"], rel=0.01)


def heap_widths(packing, dt=0.2, times=(80.0, 320.0), seed=4):
    """A heap of single spheres at theta 0.5 (2 mm wide, 1.5 mm high, placed at random with
    ``seed``) on the floor of a 10 mm periodic strip of 40 x 1 x 8 cells in still fluid. Returns
    the rms half-width of its solids along x (m) at ``times`` (s), the largest theta after the
    first step, and whether every parcel stayed."""
    grid = Grid.from_box((0, 0, 0), (10e-3, 0.25e-3, 2e-3), (40, 1, 8), (True, True, False))
    rng = np.random.default_rng(seed)
    n = int(0.5 * 2e-3 * 0.25e-3 * 1.5e-3 / (np.pi / 6 * D ** 3))
    p = Particles(np.c_[4e-3 + rng.random(n) * 2e-3, rng.random(n) * 0.25e-3, D / 2 + rng.random(n) * (1.5e-3 - D)],
                  d=D, rho=RHO_P)
    model = make_collision_model("mppic", Walls.box(grid), seed=1, packing=packing)
    model.prepare(p, grid, dt)
    still = ParticleForcing(np.zeros((n, 3)), np.full(n, 1.0 / TAU), np.tile([0.0, 0.0, -G * (1 - RHO_F / RHO_P)], (n, 1)))
    xs, widths, peak, step = grid.cell_centres(0), [], 0.0, 0
    for t in times:
        while step * dt < t - 1e-9:
            model.advance(p, grid, still, dt)     # theta of the step's start: the placement's own at step 0
            peak, step = max(peak, model.theta.max()) if step else 0.0, step + 1
        column = model.theta.sum(axis=(1, 2))
        centre = (column * xs).sum() / column.sum()
        widths.append(np.sqrt((column * (xs - centre) ** 2).sum() / column.sum()))
    return widths, peak, p.n == n


@pytest.mark.verification
def test_implicit_packing_spreads_a_heap_as_a_porous_gravity_current():
    """A heap of frictionless spheres spreads under its own weight. With the implicit packing the
    parcels move at tau grad(sigma) / (rho_p theta), and sigma at depth is the weight above, so the
    heap's height obeys h_t = k (h h_x)_x: the porous-medium gravity current, whose fixed-volume
    similarity solution widens as t^(1/3) (Barenblatt; Huppert & Woods 1995). Measured from 80 to
    320 s: exponent 0.331 (dt 0.2) and 0.336 (dt 0.1); later the 10 mm strip fills. The bound is
    1/3 +- 10%. The limited stress only stops parcels, so the same heap does not spread at all
    (width 0.59 mm at 20-120 s): a packed patch on a channel floor stayed a patch (NOTES.md)."""
    (w_early, w_late), peak, kept = heap_widths("implicit")
    exponent = np.log(w_late / w_early) / np.log(4.0)
    print(f"implicit: width {w_early * 1e3:.2f} -> {w_late * 1e3:.2f} mm, exponent {exponent:.3f}")
    assert exponent == pytest.approx(1.0 / 3.0, rel=0.1)
    assert peak < 0.6 and kept
    (w_early, w_late), _, _ = heap_widths("limited")
    assert w_late == pytest.approx(w_early, rel=0.01)


@pytest.mark.unit
def test_same_seed_same_answer_on_any_thread_count():
    grid = Grid((0, 0, 0), (2.5e-4, 2.5e-4, 2.5e-4), (8, 8, 8), periodic=(True, True, False))

    def run(threads, seed):
        p, still = _suspension(0.3, grid, seed=3, weight=0.25)    # > 20000 parcels: parallel kernels
        p.v[:] = np.random.default_rng(4).normal(scale=U_STOKES, size=p.v.shape)
        still.inv_tau[:] = 0.0                                    # keep the fluctuations alive
        model = make_collision_model("mppic", Walls.box(grid), seed=seed)
        saved = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            for _ in range(5):
                model.advance(p, grid, still, 1e-3)
        finally:
            numba.set_num_threads(saved)
        return p
    one, two, other = run(1, 7), run(numba.config.NUMBA_NUM_THREADS, 7), run(1, 8)
    assert one.n > 20000
    np.testing.assert_array_equal(one.x, two.x)
    np.testing.assert_array_equal(one.v, two.v)
    assert not np.array_equal(one.v, other.v)          # the seed does matter (isotropy model)


@pytest.mark.unit
def test_bad_mppic_parameters_are_named():
    with pytest.raises(CollisionModelError, match=r"mppic: close_packing must be in \(0.3, 0.74\], got 0.9"):
        make_collision_model("mppic", close_packing=0.9)
    with pytest.raises(CollisionModelError, match="mppic: seed must be an integer >= 0"):
        make_collision_model("mppic", seed=-1)
    with pytest.raises(CollisionModelError, match='mppic: packing must be "limited" or "implicit", got .explicit.'):
        make_collision_model("mppic", packing="explicit")


def sheared_bed(dt, seed=2, model_seed=1):
    """The solids of phi = 0.05 over the channel's height, placed at random (``seed``) in its lowest
    0.4 mm, sheared along x for 60 s by a duct-like flow of peak 8 mm/s (as Q = 100 cm3/h).

    Returns (largest mean v_z over the run, the rise of the highest parcel above the highest start,
    the rise of the mean height), m/s and m."""
    H, W = 5e-3, 1e-3
    grid = Grid.from_box((0, 0, 0), (5e-3, W, H), (5, 4, 10), (True, False, False))
    rng = np.random.default_rng(seed)
    n = int(0.05 * H * 5e-3 * W / (np.pi / 6 * D ** 3 * 10))       # the solids of phi = 0.05, as a bed
    x = np.c_[rng.random(n) * 5e-3, D / 2 + rng.random(n) * (W - D), D / 2 + rng.random(n) * 0.4e-3]
    p = Particles(x, d=D, rho=RHO_P, weight=10.0)
    model = make_collision_model("mppic", Walls.box(grid), seed=model_seed)
    model.prepare(p, grid, dt)
    z0 = p.x[:, 2].copy()
    mean_vz = []
    for _ in range(int(round(60.0 / dt))):
        y, z = p.x[:, 1] / W, p.x[:, 2] / H
        uf = np.zeros((n, 3))
        uf[:, 0] = 16 * 8e-3 * y * (1 - y) * z * (1 - z)
        forcing = ParticleForcing(uf, np.full(n, 1.0 / TAU), np.tile([0.0, 0.0, -G * (1 - RHO_F / RHO_P)], (n, 1)))
        model.advance(p, grid, forcing, dt)
        mean_vz.append(p.v[:, 2].mean())
    return max(mean_vz), p.x[:, 2].max() - z0.max(), p.x[:, 2].mean() - z0.mean()


@pytest.mark.verification
@pytest.mark.parametrize("dt", [0.1, 0.25])
def test_settled_bed_in_a_sheared_channel_stays_settled(dt):
    """The bed of `channel_section` (cells as coarse, the same parcels, the same fluid steps, a
    duct-like shear flow along x): parcels whose drag response time (7.5 us) is far below dt move
    at their terminal velocity, so over 60 s no parcel leaves the bed and the mean parcel velocity
    never points up. (Collision damping and isotropy applied after the drag push left shear
    fluctuations turned upward in the velocities, rectified by the wall: <v_z> ~ +3 U_Stokes.)

    Over placement/isotropy seeds 1-20 and the test's 2/1 (benchmarks/seed_spread_dpm.md): the
    largest mean v_z is -0.0016 to -0.012 U_Stokes, the mean height always drops (by 120-190 um)
    and the highest parcel ends 224 um lower to 11 um higher than the highest start (seeds 6 and 8
    at dt 0.1: +11 and +7 um, 0.15 d: the top parcel rearranging as the bed packs, not leaving it;
    the test once asserted no rise at all, which held for its own seed only). Over the 42 runs the
    highest parcel's rise is -1.16 +- 0.79 d: the bound is mean + 4 std dev, 2 d (a third of a
    cell; the unfixed model threw parcels up at 3 U_Stokes, millimetres in a second)."""
    largest_mean_vz, top_rise, mean_rise = sheared_bed(dt)
    assert largest_mean_vz < 0.02 * U_STOKES
    assert top_rise < 2 * D and mean_rise < 0   # nothing lifted off the bed


def settle_column(dt, seed=2, model_seed=1):
    """phi = 0.15 over the channel height, 10 cells, settling for 160 s. Returns (fastest upward
    parcel velocity, largest mean v_z, final mean height, final mean |v_z|)."""
    grid, p, model, forcing = _channel_column(0.15, 10, dt, seed, model_seed)
    fastest_up, mean_up = 0.0, -np.inf
    for _ in range(int(round(160.0 / dt))):
        model.advance(p, grid, forcing, dt)
        fastest_up, mean_up = max(fastest_up, p.v[:, 2].max()), max(mean_up, p.v[:, 2].mean())
    return fastest_up, mean_up, p.x[:, 2].mean(), np.abs(p.v[:, 2]).mean()


@pytest.mark.verification
@pytest.mark.parametrize("dt", [0.1, 0.25])
def test_settling_column_forms_a_bed_several_cells_deep_without_being_thrown_up(dt):
    """phi = 0.15 over the 5 mm channel height settles (in ~130 s) into a bed 2.5 cells deep that
    must carry its weight near close packing, where the explicit packing stress is an unstable
    diffusion for these dt (h^2 / 2D ~ 0.1 s at theta = 0.58): unlimited, the bed never came to
    rest (<v_z> swinging to +2 U_Stokes, parcels thrown up at 12 U_Stokes, its centroid 0.9 mm
    instead of ~0.6 mm). Limited, the stress only stops parcels: nothing moves up, the bed stays.

    Over placement/isotropy seeds 1-20 and the test's 2/1, both dt (benchmarks/seed_spread_dpm.md):
    no parcel ever moved up, the largest mean v_z is -7e-6 to -1.3e-4 U_Stokes and the centroid
    0.996-1.013 of the packed one: every bound holds with a wide margin for any placement."""
    fastest_up, mean_up, centroid, mean_abs_vz = settle_column(dt)
    assert fastest_up < 0.02 * U_STOKES and mean_up < 0.02 * U_STOKES
    solids = 0.15 * CHANNEL_H                           # m of solids per unit area
    centroid_packed = solids / 0.6 / 2                  # 0.625 mm: the bed at theta_cp throughout
    # bottom layers at theta 0.58: the centroid is that of a bed at close packing throughout
    assert 0.8 * centroid_packed < centroid < 1.05 * centroid_packed
    assert mean_abs_vz < 0.02 * U_STOKES      # at rest


def deep_bed(seed=2, model_seed=1):
    """phi = 0.3 over the channel height in 40 cells, settling for 200 s at dt 0.1 s. Returns a dict:
    the largest cell theta, the mean theta of the lower 12 cells, the mean |v_z|, whether parcels and
    solid volume were conserved and every parcel is inside the channel."""
    dt = 0.1
    grid, p, model, forcing = _channel_column(0.3, 40, dt, seed, model_seed)
    n, volume0 = p.n, p.parcel_volume.sum()
    for _ in range(2000):                               # 200 s: settled in ~150 s
        model.advance(p, grid, forcing, dt)
    return {"theta_max": model.theta.max(), "theta_lower": model.theta[:, :, :12].mean(),
            "mean_abs_vz": np.abs(p.v[:, 2]).mean(),
            "conserved": p.n == n and model.theta.sum() * grid.cell_volume == pytest.approx(volume0, rel=1e-12),
            "inside": bool(np.all((p.x[:, 2] > 0) & (p.x[:, 2] < CHANNEL_H)))}


@pytest.mark.verification
def test_deep_bed_is_held_at_close_packing():
    """phi = 0.3 over the 5 mm channel height in cells of 0.125 mm settles into a bed ~20 cells
    deep. The limited stress stops parcels but never pushes back, so such a bed crept to a max
    theta of 0.65 (bottom layers 0.62-0.63) against theta_cp = 0.6; the projection out of
    over-packed cells must bring it back to close packing, parcels and solid volume conserved.

    Over placement/isotropy seeds 1-20 and the test's 2/1 (benchmarks/seed_spread_dpm.md): max
    theta 0.6002-0.6074 (mean 0.6021, std dev 0.0022; the former bound theta_cp + 0.005 held for
    18 of the 21), lower cells 0.5992-0.6051, mean |v_z| below 4e-5 U_Stokes. The bound on max
    theta is mean + 4 std dev, theta_cp + 0.011, still far from the unfixed 0.65."""
    bed, theta_cp = deep_bed(), 0.6
    assert bed["theta_max"] < theta_cp + 0.011
    assert bed["theta_lower"] > theta_cp - 0.01   # the lower 1.5 mm packed, not loosened
    assert bed["mean_abs_vz"] < 0.02 * U_STOKES                  # at rest
    assert bed["conserved"] and bed["inside"]


@pytest.mark.unit
def test_walls_are_out_of_reach_from_the_cells_not_marked_near_them():
    """Walls.near_cells: a point in an unmarked cell that moves less than a cell along every axis
    stays farther than the reach from every wall (box planes and a cylinder), and the cells the
    walls cross are marked."""
    grid = Grid.from_box((-3e-3, -3e-3, 0), (3e-3, 3e-3, 2e-3), (48, 48, 8), (False, False, True))
    walls = Walls.box(grid) + Walls([Cylinder((0, 0, 0), (0, 0, 1), 0.6e-3, inside=False)])
    reach = 40e-6
    near = walls.near_cells(grid, reach)
    assert near.any() and not near.all()
    rng = np.random.default_rng(5)
    cells = np.argwhere(~near)[rng.integers(0, (~near).sum(), 20000)]
    h = np.asarray(grid.spacing)
    start = grid.origin + (cells + rng.random(cells.shape)) * h
    end = start + (2 * rng.random(start.shape) - 1) * 0.999 * h
    assert walls.distances(end).min() > reach
    on_cylinder = np.array([[0.6e-3, 0.0, 1e-3], [0.0, -0.6e-3, 0.5e-3]])
    idx = np.floor((on_cylinder - grid.origin) / h).astype(int)
    assert near[tuple(idx.T)].all()


@pytest.mark.unit
def test_skipping_the_walls_far_from_parcels_changes_nothing():
    """The update pass tests the walls only for parcels near them: ballistic parcels crossing a
    box whose interior cells are not marked (some moving more than a cell a step) give the same
    positions and velocities, to the bit, as testing every parcel every step."""
    grid = Grid.from_box((0, 0, 0), (2e-3, 2e-3, 4e-3), (16, 16, 32))
    walls = Walls.box(grid)
    assert not walls.near_cells(grid, D / 2).all()

    def run(test_every_parcel):
        p, forcing = _suspension(0.02, grid, seed=4)
        p.v[:] = np.random.default_rng(3).normal(scale=2e-3, size=p.v.shape)   # ~1 cell a step at dt 0.05 s
        forcing.inv_tau[:] = 0.0                                               # no drag: they keep moving
        model = make_collision_model("mppic", walls, seed=1)
        if test_every_parcel:
            model._near_wall = lambda grid, particles: np.ones(grid.shape, np.bool_)
        bounced = 0
        for _ in range(20):
            model.advance(p, grid, forcing, 0.05)
            bounced += np.count_nonzero(np.isclose(walls.distances(p.x), D / 2, rtol=0, atol=1e-12))
        return p, bounced
    (skipping, bounced), (every, _) = run(False), run(True)
    assert bounced > 100
    np.testing.assert_array_equal(skipping.x, every.x)
    np.testing.assert_array_equal(skipping.v, every.v)



@pytest.mark.unit
def test_predicted_holds_are_the_holds_the_limiter_makes():
    """The fluid coupling takes as held at rest the components the packing limiter will cap
    (dpm.coupling, "Held parcels"), predicted before the step from the same packing force and
    forcing. With dt / tau = 1.3e4 a parcel's start velocity (which damping and isotropy change
    first in the step, and the prediction leaves out) is forgotten in the step, so on a sheared
    bed in the seed's channel the prediction must be exactly the holds the step makes."""
    dt = 0.1
    grid = Grid.from_box((0, 0, 0), (5e-3, CHANNEL_W, CHANNEL_H), (5, 4, 10), (True, False, False))
    rng = np.random.default_rng(2)
    n = int(0.05 * CHANNEL_H * 5e-3 * CHANNEL_W / (np.pi / 6 * D ** 3 * 10))   # phi 0.05 as a bed 0.4 mm deep
    p = Particles(np.c_[rng.random(n) * 5e-3, D / 2 + rng.random(n) * (CHANNEL_W - D),
                        D / 2 + rng.random(n) * 0.4e-3], d=D, rho=RHO_P, weight=10.0)
    model = make_collision_model("mppic", Walls.box(grid), seed=1)
    model.prepare(p, grid, dt)
    held = 0
    for _ in range(30):
        y, z = p.x[:, 1] / CHANNEL_W, p.x[:, 2] / CHANNEL_H
        uf = np.zeros((n, 3))
        uf[:, 0] = 16 * 8e-3 * y * (1 - y) * z * (1 - z)      # a duct-like shear along x
        forcing = ParticleForcing(uf, np.full(n, 1.0 / TAU), np.tile([0.0, 0.0, -G * (1 - RHO_F / RHO_P)], (n, 1)))
        predicted = model.predict_held(p, grid, forcing, dt)
        model.advance(p, grid, forcing, dt)
        np.testing.assert_array_equal(predicted, held_components(p.flags))
        held = max(held, int(predicted.sum()))
    print(f"most components held in a step: {held} of {3 * n}")
    assert held > 0.05 * p.n            # the limiter did hold parcels


def bed_under_upflow(rigid_packing, superficial=0.2 * U_STOKES, steps=60, dt=0.1, seed=3, packing="limited"):
    """A bed of single spheres (solid fraction ~0.55 over the lower 1.5 mm of a closed 1 x 1 x 4 mm
    column of 4 x 4 x 16 cells, placed at random with ``seed``), clear fluid entering at the bottom
    at ``superficial`` (m/s) and leaving at the top, Stokes drag (<F> = 1), MPPIC, coupled both
    ways. Returns the state, the mean drag on the parcels over the last step (N), the parcel count
    and the largest mean |v| over the last half of the run (m/s)."""
    from dpm.drag import make_drag_model
    from dpm.fluid import Boundary, FluidProblem, FluidProperties, FluidSolver
    from dpm.simulation import SettlingProblem, SettlingSolver

    grid = Grid.from_box((0, 0, 0), (1e-3, 1e-3, 4e-3), (4, 4, 16))
    n = int(0.55 * 1e-6 * 1.5e-3 / (np.pi / 6 * D ** 3))
    rng = np.random.default_rng(seed)
    parts = Particles(np.c_[D / 2 + rng.random((n, 2)) * (1e-3 - D), D / 2 + rng.random(n) * (1.5e-3 - D)],
                      d=D, rho=RHO_P)
    fluid = FluidProblem(grid, FluidProperties(RHO_F, ETA), {"z-": Boundary("inflow", flow_rate=superficial * 1e-6),
                                                          "z+": Boundary("outflow")})
    model = make_collision_model("mppic", Walls.box(grid), seed=1, rigid_packing=rigid_packing, packing=packing)
    problem = SettlingProblem(fluid, (0.0, 0.0, -G), make_drag_model("stokes"), model)
    model.prepare(parts, grid, dt)
    solver = SettlingSolver(problem, FluidSolver(fluid, method="direct"))
    state = solver.initial_state(parts)
    speed = []
    for _ in range(steps):
        before = state.drag_impulse.copy()
        solver.step(state, dt)
        speed.append(np.abs(state.particles.v).mean())
    return state, (state.drag_impulse - before) / dt, n, max(speed[steps // 2:])


@pytest.mark.verification
def test_a_rigid_bed_under_upflow_stays_at_rest():
    """Clear fluid rising at a fifth of U_Stokes through a resting bed, below fluidisation (the drag
    and the pressure gradient lift each sphere by well under its weight): the bed must stay at
    rest. With cells at or above random loose packing (0.55) held as a rigid skeleton, the parcels'
    mean |v| over steps 30-60 is at most 0.041 U_Stokes (measured), and the parcels stay in the
    column. Without it, the free parcels' packing forces, explicit in the fluid, drove a
    circulation: 0.65 U_Stokes by then and 15-20 U_Stokes peaks later (before session 12's held
    coupling the run reached 1e9 U_Stokes within 5 steps)."""
    state, drag, n, speed = bed_under_upflow(0.55)
    print(f"largest mean |v| over steps 30-60 = {speed / U_STOKES:.3f} U_Stokes")
    assert speed < 0.1 * U_STOKES
    assert state.particles.n == n
