"""Particle <-> grid kernels: exact conservation, exact interpolation of linear fields, the
transpose relation between the two, and the exact drag push."""
import numba
import numpy as np
import pytest

from dpm import kernels
from dpm.grid import Grid
from dpm.particles import FLAG_LEFT_DOMAIN, Particles

pytestmark = pytest.mark.unit


def _grid(periodic=(False, False, False)):
    return Grid(origin=(-0.1, 0.2, 0.0), spacing=(0.05, 0.02, 0.03), shape=(8, 6, 5), periodic=periodic)


def _positions(grid, n, rng):
    return grid.origin + rng.random((n, 3)) * (grid.upper - grid.origin)


@pytest.mark.parametrize("periodic", [(False, False, False), (True, False, True), (True, True, True)])
def test_deposit_conserves_volume_and_momentum(periodic):
    grid = _grid(periodic)
    rng = np.random.default_rng(1)
    x = _positions(grid, 5000, rng)
    x[:10, 0] = grid.origin[0]          # exactly on walls / periodic seams
    x[10:20, 1] = grid.upper[1]
    q = rng.random(x.shape[0])
    f = rng.normal(size=(x.shape[0], 3))
    cell = kernels.deposit_cell(grid, x, q)
    assert cell.sum() == pytest.approx(q.sum(), rel=1e-13)
    faces = kernels.deposit_mac(grid, x, f)
    for a in range(3):
        distinct = faces[a][tuple(slice(0, grid.shape[a]) if (b == a and periodic[a]) else slice(None)
                                  for b in range(3))]
        assert distinct.sum() == pytest.approx(f[:, a].sum(), rel=1e-12, abs=1e-12)
        if periodic[a]:   # face n is the image of face 0
            np.testing.assert_array_equal(np.take(faces[a], 0, axis=a), np.take(faces[a], grid.shape[a], axis=a))


def test_interpolation_of_linear_fields_is_exact():
    grid = _grid()
    rng = np.random.default_rng(2)
    g = np.array([3.0, -2.0, 5.0])

    def linear(X, Y, Z):
        return 1.5 + g[0] * X + g[1] * Y + g[2] * Z

    # half a cell inside every wall, where no cell-centred weight is folded
    lo = np.asarray(grid.origin) + 0.5 * np.asarray(grid.spacing)
    hi = grid.upper - 0.5 * np.asarray(grid.spacing)
    x = lo + rng.random((2000, 3)) * (hi - lo)
    centres = np.meshgrid(*(grid.cell_centres(a) for a in range(3)), indexing="ij")
    np.testing.assert_allclose(kernels.interpolate_cell(grid, linear(*centres), x), linear(*x.T), rtol=1e-13)
    faces = []
    for a in range(3):
        coords = [grid.cell_centres(b) if b != a else grid.face_coordinates(b) for b in range(3)]
        faces.append((a + 1.0) * linear(*np.meshgrid(*coords, indexing="ij")))
    uvw = kernels.interpolate_mac(grid, *faces, x)
    for a in range(3):
        np.testing.assert_allclose(uvw[:, a], (a + 1.0) * linear(*x.T), rtol=1e-13)


@pytest.mark.parametrize("periodic", [(False, False, False), (True, False, True)])
def test_deposition_is_the_transpose_of_interpolation(periodic):
    """sum(field * deposit(q)) == sum(q * interpolate(field)): one kernel in both directions,
    including the folded weights at walls and the wrapped ones across periodic seams."""
    grid = _grid(periodic)
    rng = np.random.default_rng(3)
    x = _positions(grid, 3000, rng)
    q = rng.random(x.shape[0])
    field = rng.random(grid.shape)
    lhs = np.sum(field * kernels.deposit_cell(grid, x, q))
    rhs = np.sum(q * kernels.interpolate_cell(grid, field, x))
    assert lhs == pytest.approx(rhs, rel=1e-13)


def test_periodic_images_deposit_and_interpolate_alike():
    grid = _grid((True, True, True))
    rng = np.random.default_rng(4)
    x = _positions(grid, 500, rng)
    shifted = x + np.asarray(grid.upper - grid.origin) * rng.integers(-2, 3, size=(500, 3))
    q = rng.random(500)
    np.testing.assert_allclose(kernels.deposit_cell(grid, shifted, q), kernels.deposit_cell(grid, x, q),
                               rtol=1e-10, atol=1e-12)
    field = rng.random(grid.shape)
    np.testing.assert_allclose(kernels.interpolate_cell(grid, field, shifted),
                               kernels.interpolate_cell(grid, field, x), rtol=1e-10)


def test_deposit_is_bit_identical_for_any_thread_count():
    grid = Grid((0, 0, 0), (1, 1, 1), (16, 4, 4), (True, False, False))
    rng = np.random.default_rng(5)
    x = _positions(grid, 20000, rng)
    q = rng.random(x.shape[0])
    saved = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = kernels.deposit_cell(grid, x, q)
        numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
        many = kernels.deposit_cell(grid, x, q)
    finally:
        numba.set_num_threads(saved)
    np.testing.assert_array_equal(one, many)


def test_locate_and_sort_by_cell():
    grid = _grid()
    x = np.array([[-0.1, 0.2, 0.0],            # lower corner: cell 0
                  [-0.0749, 0.2201, 0.0301],   # cell (0, 1, 1)
                  [0.3, 0.32, 0.15],           # upper corner: last cell
                  [0.31, 0.25, 0.05]])         # outside in x
    p = Particles(x, d=1e-3, rho=2500.0)
    cell = p.locate(grid)
    nx, ny, nz = grid.shape
    assert cell.tolist() == [0, (0 * ny + 1) * nz + 1, nx * ny * nz - 1, -1]
    assert p.flags.tolist() == [0, 0, 0, FLAG_LEFT_DOMAIN]
    rng = np.random.default_rng(6)
    q = Particles(_positions(grid, 1000, rng), d=1e-3, rho=2500.0)
    x_by_id = q.x.copy()
    start = q.sort_by_cell(grid)
    cells = q.locate(grid)
    assert np.all(np.diff(cells) >= 0)
    assert start[-1] == q.n and np.all(np.diff(start) >= 0)
    np.testing.assert_array_equal(q.x, x_by_id[q.ids])   # every array moved together


def test_push_follows_the_exact_solution_and_never_overshoots():
    rng = np.random.default_rng(7)
    n = 100
    x0 = rng.random((n, 3))
    v0 = rng.normal(size=(n, 3))
    uf = rng.normal(size=(n, 3))
    accel = np.tile([0.0, 0.0, -9.81], (n, 1))
    inv_tau = 10.0 ** rng.uniform(-3, 8, n)     # response times from 1e-8 s (stiff) to 1e3 s
    mass = rng.random(n)
    dt = 1e-2
    x, v, force = x0.copy(), v0.copy(), np.empty((n, 3))
    kernels.push(x, v, uf, inv_tau, accel, mass, dt, True, force)
    k = inv_tau[:, None]
    v_inf = uf + accel / k
    relaxed = -np.expm1(-k * dt)
    np.testing.assert_allclose(v, v_inf + (v0 - v_inf) * (1 - relaxed), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(x, x0 + v_inf * dt + (v0 - v_inf) * relaxed / k, rtol=1e-9, atol=1e-12)
    stiff = inv_tau * dt > 50
    np.testing.assert_allclose(v[stiff], v_inf[stiff], rtol=1e-12)  # at terminal velocity, no overshoot
    # momentum balance of the step: m dv = (F_drag + m a) dt, to round-off
    np.testing.assert_allclose(mass[:, None] * (v - v0), (force + mass[:, None] * accel) * dt,
                               rtol=1e-9, atol=1e-12)


def test_saturated_push_keeps_no_residue_of_the_old_velocity():
    # dt / tau > 40: e^-r is below half an ulp, so the push must forget v_old: parcels in the
    # same fluid velocity and forcing end with bit-identical velocities whatever they started
    # with, and a component with no forcing at rest. A rounding residue of v_old (1 - r phi1 is
    # not exactly 0) was carried down by ~1e-16 a step into subnormal numbers, which cost ~100
    # cycles an operation.
    n = 1000
    rng = np.random.default_rng(9)
    x, v = rng.random((n, 3)), rng.normal(size=(n, 3))
    uf = np.tile([0.3, 0.0, -0.7], (n, 1))
    accel = np.tile([0.0, -9.81, 0.0], (n, 1))
    inv_tau = np.full(n, 2.7e5)
    force = np.empty((n, 3))
    kernels.push(x, v, uf, inv_tau, accel, np.ones(n), 1e-3, True, force)
    assert np.all(v == v[0])
    v[:, 1] = rng.normal(size=n)
    uf[:, 1] = accel[:, 1] = 0.0
    kernels.push(x, v, uf, inv_tau, accel, np.ones(n), 1e-3, True, force)
    assert np.all(v[:, 1] == 0.0)
    np.testing.assert_allclose(v[0], [0.3, 0.0, -0.7], rtol=1e-15)


def test_drag_momentum_lost_by_particles_is_gained_by_the_grid():
    grid = _grid((True, False, False))
    rng = np.random.default_rng(8)
    p = Particles(_positions(grid, 4000, rng), d=1e-4, rho=2500.0, v=rng.normal(size=(4000, 3)),
                  weight=rng.integers(1, 20, 4000))
    uf = rng.normal(size=(p.n, 3))
    zero = np.zeros((p.n, 3))
    force = np.empty((p.n, 3))
    before = p.momentum()
    dt = 1e-3
    kernels.push(p.x, p.v, uf, np.full(p.n, 300.0), zero, p.parcel_mass, dt, True, force)
    lost_by_particles = before - p.momentum()
    grid_force = kernels.deposit_mac(grid, p.x, -force)
    gained_by_fluid = np.array([grid_force[0][:-1].sum(), grid_force[1].sum(), grid_force[2].sum()]) * dt
    np.testing.assert_allclose(gained_by_fluid, lost_by_particles, rtol=1e-11)


def test_particles_validate_and_count():
    with pytest.raises(ValueError, match="'d' must be finite and > 0"):
        Particles(np.zeros((2, 3)), d=[1e-3, -1e-3], rho=1.0)
    with pytest.raises(ValueError, match=r"'x' must have shape \(n, 3\)"):
        Particles(np.zeros((2, 2)), d=1e-3, rho=1.0)
    p = Particles(np.zeros((3, 3)), d=1e-3, rho=1000.0)
    new = p.append(np.ones((2, 3)), d=2e-3, rho=1000.0, weight=4)
    assert new.tolist() == [3, 4] and p.n == 5
    assert p.remove(p.ids % 2 == 1) == 2
    assert p.ids.tolist() == [0, 2, 4] and p.weight.tolist() == [1, 1, 4]
    assert p.parcel_volume[2] == pytest.approx(4 * np.pi / 6 * 8e-9)


@pytest.mark.unit
@pytest.mark.parametrize("case", ["sorted", "a few out of order", "shuffled", "descent at the second parcel",
                                  "descent at the last parcel", "outside the box"])
def test_slab_bins_is_the_stable_sort_by_slab(case):
    """The slab binning equals numpy's stable argsort of floor(x / h) // 2 (clamped to the box),
    and reports the identity as an empty order."""
    rng = np.random.default_rng(2)
    grid = Grid((0, 0, 0), (1.0, 1.0, 1.0), (9, 2, 2))
    x = rng.random((500, 3)) * 9
    x[:, 0] = np.sort(x[:, 0])
    if case == "a few out of order":
        x[100:110, 0] = rng.random(10) * 9
    elif case == "shuffled":
        rng.shuffle(x[:, 0])
    elif case == "descent at the second parcel":
        x[0, 0] = 8.5
    elif case == "descent at the last parcel":
        x[-1, 0] = 0.1
    elif case == "outside the box":
        x[:, 0] = rng.uniform(-3, 12, 500)
    order, start, colourable = kernels.slab_bins(x, *grid.as_arrays())
    slab = np.clip(np.floor(x[:, 0]).astype(int), 0, 8) // 2
    expected = np.argsort(slab, kind="stable")
    if case == "sorted":
        assert order.shape == (0,)
        order = np.arange(500)
    np.testing.assert_array_equal(order, expected)
    np.testing.assert_array_equal(start[:-1], np.searchsorted(slab[expected], np.arange(6)))
    assert start[-1] == 500 and colourable


def test_cached_kernels_are_dropped_when_any_dpm_source_changes(tmp_path, monkeypatch):
    # Numba keys a cached kernel on its own file: editing only the module it inlines from must
    # still drop it (dpm._numba_cache)
    from dpm._numba_cache import drop_stale_kernels

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    package = tmp_path / "pkg"
    (package / "sub").mkdir(parents=True)
    (package / "kernels.py").write_text("def f(): return 1\n")
    (package / "sub" / "model.py").write_text("from pkg.kernels import f\n")

    def cache():
        files = [package / "sub" / "__pycache__" / "model.update-12.py311.nbi",
                 package / "sub" / "__pycache__" / "model.update-12.py311.1.nbc"]
        for path in files:
            path.parent.mkdir(exist_ok=True)
            path.write_bytes(b"compiled")
        return files

    files = cache()
    assert drop_stale_kernels(package)                  # no record of the sources: dropped
    assert not any(path.exists() for path in files)
    files = cache()
    assert not drop_stale_kernels(package)              # same sources: kept
    assert all(path.exists() for path in files)
    (package / "kernels.py").write_text("def f(): return 2\n")
    assert drop_stale_kernels(package)                  # another module's source changed
    assert not any(path.exists() for path in files)
