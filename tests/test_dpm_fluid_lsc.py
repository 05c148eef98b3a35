"""The fixed-pattern assembly and the ``lsc`` solve of dpm.fluid (banded factors, least-squares
commutator, FGMRES) against the definitions they replace and against the direct solve."""
import numpy as np
import pytest
import scipy.sparse as sp

from dpm.coupling import ParticleGrid, Stencil, implicit_coupling
from dpm.fluid import (Boundary, FluidProblem, FluidProperties, FluidSolveError, FluidSolver, FluidState,
                       ViscousOperator, _zero_rows)
from dpm.fluid_krylov import BandedCholesky, BandOrders, LSCPreconditioner, fgmres
from dpm.grid import Grid
from dpm.scene import annulus_solid

# the seed's channel materials; cells of the shipped channel grid (0.5 x 0.25 x 0.5 mm)
RHO, ETA, RHO_P, D_P, Q = 1220.0, 0.1, 2540.0, 73e-6, 100e-6 / 3600


def channel(nx=60):
    grid = Grid.from_box((0, 0, 0), (nx * 5e-4, 1e-3, 3e-3), (nx, 4, 6))
    return FluidProblem(grid, FluidProperties(RHO, ETA),
                        boundaries={"x-": Boundary("inflow", flow_rate=Q), "x+": Boundary("outflow")})


def viscous_flux_form(problem, lat, eps, eta, u):
    """-div(eps eta grad u) V from its definition: link fluxes eta A/h (eps_a + eps_b)/2 (u_b - u_a)
    between neighbours, 2 eta A/h eps u to a wall or inflow face half a cell away."""
    grid = problem.grid
    u, eps = u.reshape(lat.shape), eps.reshape(lat.shape)
    out = np.zeros(lat.shape)
    for d in range(3):
        h, area = grid.spacing[d], problem.face_area(d)
        n = lat.shape[d]
        lo = np.arange(n if grid.periodic[d] else n - 1)
        hi = (lo + 1) % n
        if grid.periodic[d] and n == 1:
            continue
        e_lo, e_hi = np.take(eps, lo, axis=d), np.take(eps, hi, axis=d)
        flux = eta * area / h * 0.5 * (e_lo + e_hi) * (np.take(u, hi, axis=d) - np.take(u, lo, axis=d))
        np.add.at(out, (slice(None),) * d + (lo,), -flux)
        np.add.at(out, (slice(None),) * d + (hi,), flux)
        if not grid.periodic[d] and d != lat.component:
            for side, end in ((0, 0), (1, n - 1)):
                if problem.boundary(d, side).kind != "outflow":
                    s = (slice(None),) * d + (end,)
                    out[s] += 2 * eta * area / h * eps[s] * u[s]
    return out.reshape(-1)


@pytest.mark.unit
@pytest.mark.parametrize("periodic", [(False, False, False), (True, False, False)])
def test_fixed_pattern_viscous_operator_is_the_flux_form_at_every_porosity(periodic):
    grid = Grid.from_box((0, 0, 0), (3e-3, 1e-3, 3e-3), (6, 4, 6), periodic)
    boundaries = {} if periodic[0] else {"x-": Boundary("inflow", flow_rate=Q), "x+": Boundary("outflow")}
    problem = FluidProblem(grid, FluidProperties(RHO, ETA), boundaries=boundaries)
    rng = np.random.default_rng(3)
    for lat in problem.face_lattices:
        operator = ViscousOperator(problem, lat)       # pattern and link weights once
        for _ in range(3):                             # values at three porosity fields
            eps, u = rng.uniform(0.3, 1.0, lat.size), rng.standard_normal(lat.size)
            exact = viscous_flux_form(problem, lat, eps, ETA, u)
            np.testing.assert_allclose(operator(eps, ETA) @ u, exact, rtol=0, atol=1e-13 * np.abs(exact).max())
        A = operator(eps, ETA)
        assert abs(A - A.T).max() == 0.0               # symmetric: fluxes cancel in pairs


def particle_step(problem, seed, dt=0.1, bed=1.5e-3):
    """Porosity and implicit coupling of 4000 parcels (10 particles each): a bed of phi ~ 0.45
    below z = ``bed`` and a dilute suspension above, as in the channel scene."""
    rng = np.random.default_rng(seed)
    lower, upper = np.asarray(problem.grid.origin), problem.grid.upper
    n_bed, n_top = 3000, 1000
    x = rng.uniform(lower, upper, (n_bed + n_top, 3))
    x[:n_bed, 2] *= bed / upper[2]
    volume = np.full(len(x), 10 * np.pi / 6 * D_P ** 3)
    mass = RHO_P * volume
    pg = ParticleGrid(problem, x)
    eps_c, eps_f, _ = pg.porosity(volume, 0.3)
    inv_tau = 18 * ETA / (RHO_P * D_P ** 2) * np.ones(len(x))
    accel = np.tile([0.0, 0.0, -9.81 * (1 - RHO / RHO_P)], (len(x), 1))
    v = 1e-4 * rng.standard_normal((len(x), 3))
    return eps_c, eps_f, implicit_coupling(pg, mass, volume, inv_tau, v, accel, dt)


@pytest.mark.unit
@pytest.mark.parametrize("periodic", [(False, False, False), (True, True, False)])
def test_particle_outer_product_is_the_sum_of_stencil_outer_products(periodic):
    # particles everywhere, some beyond the walls (clamped stencils) and on a 2-node periodic axis
    grid = Grid.from_box((0, 0, 0), (2e-3, 1e-3, 2e-3), (4, 2, 4), periodic)
    lattices = FluidProblem(grid, FluidProperties(RHO, ETA)).face_lattices
    rng = np.random.default_rng(4)
    x = rng.uniform(-2e-4, [2.2e-3, 1.2e-3, 2.2e-3], (500, 3))
    q = rng.uniform(0.5, 2.0, len(x))
    for lat in lattices:
        st = Stencil.of(lat, x)
        dense = np.zeros((lat.size, lat.size))
        for i in range(len(x)):
            w = np.bincount(st.index[i], st.weight[i], minlength=lat.size)
            dense += q[i] * np.outer(w, w)
        K = st.outer(q)
        assert K.has_canonical_format                  # sorted, no duplicate entries
        np.testing.assert_allclose(K.toarray(), dense, rtol=0, atol=1e-13 * dense.max())


@pytest.mark.unit
def test_block_system_is_the_assembled_matrix():
    problem = channel(12)
    solver = FluidSolver(problem, method="lsc")
    eps_c, eps_f, coupling = particle_step(problem, 0)
    system = solver._assemble(FluidState.at_rest(problem), 0.1, eps_c, solver._inflow_porosity(eps_f), coupling,
                              [np.zeros(l.size) for l in problem.face_lattices])
    x = np.random.default_rng(1).standard_normal(system.size)
    matrix = system.matrix()
    np.testing.assert_allclose(system.matvec(x), matrix @ x, rtol=0, atol=1e-14 * np.abs(matrix @ x).max())
    identities = np.concatenate(system.fixed + [system.pinned])
    rows = sp.csr_matrix(matrix)[np.flatnonzero(identities)]
    assert rows.nnz == np.count_nonzero(rows.data) == identities.sum() and np.all(rows.data == 1.0)


@pytest.mark.unit
def test_lsc_matches_the_direct_solve_and_a_reused_preconditioner_meets_the_tolerance():
    # rtol applies to the residual with every row in m/s (SaddlePointSystem.row_scale), so the scenes'
    # 1e-8 must give every velocity and the pressure to 1e-5 of their largest value (unscaled, the
    # inflow rows dominated ||b|| and 1e-8 left ~1% in the cross-stream velocity)
    problem = channel()
    rtol = 1e-8
    lsc = FluidSolver(problem, method="lsc", rtol=rtol, preconditioner_reuse=3)
    direct = FluidSolver(problem, method="direct", direct_limit=10 ** 6)
    state = FluidState.at_rest(problem)
    iterations = []
    for step in range(3):            # the preconditioner of step 1 serves steps 2 and 3
        eps_c, eps_f, coupling = particle_step(problem, step)
        new, report = lsc.step(state, 0.1, eps_c, eps_f, coupling)
        exact, _ = direct.step(state, 0.1, eps_c, eps_f, coupling)
        assert report.method == "lsc" and report.residual <= rtol
        iterations.append(report.iterations)
        for a, b in zip(new.velocity + [new.pressure], exact.velocity + [exact.pressure]):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-5 * np.abs(b).max())
        state = exact
    # a fresh preconditioner: a handful of iterations from rest (11 measured: 8 before the particles'
    # volume flux was made implicit in the continuity rows, which the preconditioner takes lumped,
    # fluid_krylov's docstring; 4-6 before the residual was scaled to count those rows); reused on a
    # new bed (every parcel moved) it still converges, in more
    assert iterations[0] <= 14, iterations
    assert max(iterations[1:]) <= 40, iterations
    assert lsc._preconditioner_for == ("lsc", report.unknowns)


@pytest.mark.unit
@pytest.mark.parametrize("periodic", [(False, False, False), (True, False, False)])
def test_band_filled_factors_are_the_definitions(periodic):
    # the factors are filled straight from the system's parts: they must be A_c on the free nodes and
    # the symmetric part of L = -sum_c D_c Q_c^-1 B_c (module docstring) on the free cells, assembled
    # here as sparse matrices, in lattice order and in the reverse Cuthill-McKee order of a periodic grid
    grid = Grid.from_box((0, 0, 0), (8 * 5e-4, 1e-3, 3e-3), (8, 4, 6), periodic)
    boundaries = {} if periodic[0] else {"x-": Boundary("inflow", flow_rate=Q), "x+": Boundary("outflow")}
    problem = FluidProblem(grid, FluidProperties(RHO, ETA), boundaries=boundaries)
    solver = FluidSolver(problem, method="lsc")
    eps_c, eps_f, coupling = particle_step(problem, 5)
    system = solver._assemble(FluidState.at_rest(problem), 0.1, eps_c, solver._inflow_porosity(eps_f), coupling,
                              [np.zeros(l.size) for l in problem.face_lattices])
    orders = BandOrders(problem, solver._operators, reorder=periodic[0])
    pre = LSCPreconditioner(system, orders, single=False)
    assert (pre.laplacian.order is not None) == periodic[0]
    rng = np.random.default_rng(6)
    A = [system.momentum_matrix(c) for c in range(3)]
    for c in range(3):
        free = np.flatnonzero(~system.fixed[c])
        A_ff = A[c][free][:, free]
        x = rng.standard_normal(free.size)
        np.testing.assert_allclose(pre.velocity[c].solve(A_ff @ x), x, rtol=1e-9, atol=0)
        np.testing.assert_allclose(pre.inverse_diagonal[c], 1.0 / A[c].diagonal(), rtol=1e-14, atol=0)
    B, _ = system.pressure_blocks()
    # D with the particles' volume flux lumped (fluid_krylov's docstring)
    D = [_zero_rows(div @ sp.diags(system.lumped_flux_weight(c)), system.pinned)
         for c, div in enumerate(system.operators.divergence)]
    L = -sum(d @ sp.diags(1.0 / a.diagonal()) @ b for d, a, b in zip(D, A, B))
    cells = np.flatnonzero(~system.pinned)
    L = (0.5 * (L + L.T)).tocsr()[cells][:, cells]
    x = rng.standard_normal(cells.size)
    np.testing.assert_allclose(pre.laplacian.solve(L @ x), x, rtol=1e-9, atol=0)


@pytest.mark.unit
def test_single_precision_factors_cost_no_iterations():
    # float32 factors (half a solve's memory traffic): FGMRES still reaches the true residual, to the
    # same solution, in the iterations the float64 factors take (a channel with parcels, from rest)
    problem = channel()
    solver = FluidSolver(problem, method="lsc")
    eps_c, eps_f, coupling = particle_step(problem, 2)
    system = solver._assemble(FluidState.at_rest(problem), 0.1, eps_c, solver._inflow_porosity(eps_f), coupling,
                              [np.zeros(l.size) for l in problem.face_lattices])
    orders = BandOrders(problem, solver._operators, reorder=False)
    scale = system.row_scale()
    solutions, iterations = [], []
    for single in (False, True):
        pre = LSCPreconditioner(system, orders, single=single)
        assert pre.laplacian.single == single and all(v.single == single for v in pre.velocity)
        x, residual, its = fgmres(lambda v: scale * system.matvec(v), scale * system.rhs, np.zeros(system.size),
                                  lambda r: pre(r / scale), 1e-10, 200)
        assert residual <= 1e-10
        solutions.append(x)
        iterations.append(its)
    assert abs(iterations[1] - iterations[0]) <= 1, iterations
    np.testing.assert_allclose(solutions[1], solutions[0], rtol=0, atol=1e-7 * np.abs(solutions[0]).max())


@pytest.mark.unit
def test_lsc_with_solid_walls_and_a_pinned_pressure_matches_direct():
    # axial flow in an annulus (volume-penalised solid cells pinned, a closed box in y and z): the
    # prescribed and pinned rows are identities the preconditioner passes through
    ri, ro, n = 0.025, 0.05, 24
    h = 2 * ro / n
    grid = Grid.from_box((0, -ro - h, -ro - h), (2 * h, ro + h, ro + h), (2, n + 2, n + 2), (True, False, False))
    solid = annulus_solid({"axis": 0, "centre": [0, 0, 0], "inner_radius": ri, "outer_radius": ro})
    problem = FluidProblem(grid, FluidProperties(1000.0, 0.01), mean_pressure_gradient=(-1.0, 0, 0), solid=solid)
    states = [FluidSolver(problem, method=m, rtol=1e-12).step(FluidState.at_rest(problem), 0.05)
              for m in ("lsc", "direct")]
    (a, report), (b, _) = states
    assert report.method == "lsc" and report.residual <= 1e-12 and report.iterations <= 20
    np.testing.assert_allclose(a.velocity[0], b.velocity[0], rtol=0, atol=1e-6 * np.abs(b.velocity[0]).max())


@pytest.mark.unit
def test_banded_cholesky_takes_the_narrower_order():
    n = 400
    laplacian = sp.diags([-np.ones(n - 1), 2.01 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1]).tocsr()
    rng = np.random.default_rng(0)
    x = rng.standard_normal(n)
    natural = BandedCholesky.of_matrix(laplacian)
    assert natural.bandwidth == 1 and natural.order is None
    np.testing.assert_allclose(natural.solve(laplacian @ x), x, rtol=1e-10)
    shuffle = rng.permutation(n)
    shuffled = laplacian[shuffle][:, shuffle]          # band lost in the given order, found by RCM
    assert BandedCholesky.of_matrix(shuffled).bandwidth > 300
    factor = BandedCholesky.of_matrix(shuffled, reorder=True)
    assert factor.bandwidth == 1
    np.testing.assert_allclose(factor.solve(shuffled @ x), x, rtol=1e-10)
    with pytest.raises(np.linalg.LinAlgError):
        BandedCholesky.of_matrix(-laplacian)


@pytest.mark.unit
def test_fgmres_reaches_the_true_residual_and_counts_iterations():
    # a nonsymmetric system with a poor (diagonal) preconditioner: restarts are needed
    n = 300
    rng = np.random.default_rng(2)
    A = sp.diags([-np.ones(n - 1), 2.5 * np.ones(n), -1.4 * np.ones(n - 1)], [-1, 0, 1]).tocsr()
    b = rng.standard_normal(n)
    x, residual, iterations = fgmres(lambda v: A @ v, b, np.zeros(n), lambda r: r / 2.5, 1e-12, 1000, restart=10)
    assert residual == pytest.approx(np.linalg.norm(b - A @ x) / np.linalg.norm(b)) and residual <= 1e-12
    assert 10 < iterations < 1000
    _, _, none = fgmres(lambda v: A @ v, A @ x, x, lambda r: r, 1e-12, 1000)
    assert none == 0                                   # an exact guess takes no iteration


@pytest.mark.unit
def test_auto_picks_lsc_for_the_channel_and_fieldsplit_for_a_wide_grid():
    narrow = FluidSolver(channel(400))
    assert narrow.resolved_method(10 ** 5) == "lsc" and narrow._operators.pressure_banding() == (False, 24)
    assert narrow.resolved_method(1000) == "direct"
    wide = Grid.from_box((0, 0, 0), (0.01, 0.1, 0.1), (5, 52, 52), (True, False, False))   # the annulus scenes'
    wide_solver = FluidSolver(FluidProblem(wide, FluidProperties(RHO, ETA)))
    assert wide_solver.resolved_method(10 ** 5) == "fieldsplit" and wide_solver._operators.pressure_banding()[0]


@pytest.mark.unit
def test_lsc_rebuilds_its_preconditioner_after_a_slow_solve():
    # a reused preconditioner gets rebuild_iterations; a solve it leaves unfinished goes on with a
    # fresh one, to the tolerance, and from then on every step gets a fresh one
    problem = channel(30)
    built, counts = {}, {}
    for slow in (True, False):
        solver = FluidSolver(problem, method="lsc", rtol=1e-12, preconditioner_reuse=100)
        state, preconditioners, iterations = FluidState.at_rest(problem), [], []
        for step in range(4):
            eps_c, eps_f, coupling = particle_step(problem, min(step, 2))   # steps 3 and 4 on one bed
            state, report = solver.step(state, 0.1, eps_c, eps_f, coupling)
            assert report.residual <= 1e-12
            preconditioners.append(solver._preconditioner)
            iterations.append(report.iterations)
            # slow: fewer iterations than the fresh preconditioner's first solve; else: plenty
            solver.rebuild_iterations = iterations[0] - 2 if slow else 1000
        built[slow], counts[slow] = preconditioners, iterations
    # the step-1 preconditioner on a new bed needs more than the fresh one's count
    assert counts[False][1] > counts[True][0] - 2, counts
    b = built[True]
    assert b[1] is not b[0] and b[2] is not b[1] and b[3] is not b[2]   # cut off, then every step
    assert all(p is built[False][0] for p in built[False])              # else kept for 100 steps


@pytest.mark.unit
def test_a_step_whose_lsc_solve_stagnates_is_solved_directly_and_counted():
    # lsc allowed too few iterations to converge: the step falls back to splu, to the same answer
    # as a direct solver's, and is counted; a system above fallback_limit still fails
    problem = channel()
    state = FluidState.at_rest(problem)
    eps_c, eps_f, coupling = particle_step(problem, 0)
    lsc = FluidSolver(problem, method="lsc", rtol=1e-8, max_iterations=2)
    new, report = lsc.step(state, 0.1, eps_c, eps_f, coupling)
    exact, _ = FluidSolver(problem, method="direct", rtol=1e-8, direct_limit=10 ** 6).step(state, 0.1, eps_c, eps_f,
                                                                                          coupling)
    assert report.method == "direct" and lsc.fallbacks == 1
    for a, b in zip(new.velocity + [new.pressure], exact.velocity + [exact.pressure]):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * np.abs(b).max())
    strict = FluidSolver(problem, method="lsc", rtol=1e-8, max_iterations=2, fallback_limit=10)
    with pytest.raises(FluidSolveError):
        strict.step(state, 0.1, eps_c, eps_f, coupling)
