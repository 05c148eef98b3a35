"""Verification of the Oldroyd-B polymer stress on the grid (dpm.fluid_polymer)."""
import numpy as np
import pytest

from dpm.fluid import FluidProblem, FluidProperties, FluidSolver, FluidState
from dpm.fluid_polymer import PolymerStressDiverged, advance_polymer_stress
from dpm.grid import Grid


@pytest.mark.verification
def test_oldroyd_b_channel_reaches_the_exact_steady_state():
    # planar Poiseuille between walls at z = 0, H, beta = 0.5, Wi = lambda * gamma_dot_wall = 1:
    # u is the Newtonian profile at eta_0, tau_xz = eta_p gamma_dot, tau_xx = 2 lambda eta_p gamma_dot^2
    H, rho, eta0, beta, G, lam, nz = 1.0, 1.0, 1.0, 0.5, -8.0, 0.25, 16
    grid = Grid.from_box((0, 0, 0), (H / nz, H / nz, H), (1, 1, nz), (True, True, False))
    problem = FluidProblem(grid, FluidProperties(rho, beta * eta0, (1 - beta) * eta0, lam, polymer=True),
                           mean_pressure_gradient=(G, 0, 0))
    solver = FluidSolver(problem, method="direct")
    state = FluidState.at_rest(problem)
    for _ in range(300):
        state, _ = solver.step(state, 0.02)
    z = grid.cell_centres(2)
    gamma = -G / (2 * eta0) * (H - 2 * z)
    u = state.velocity[0]
    u_exact = -G / (2 * eta0) * z * (H - z)
    assert np.abs(u - u_exact).max() < 0.01 * u_exact.max()      # the MAC Poiseuille error at 16 cells
    tau = state.polymer_stress
    np.testing.assert_allclose(tau[:, 4], (1 - beta) * eta0 * gamma, atol=1e-3 * (1 - beta) * eta0 * 4)
    np.testing.assert_allclose(tau[:, 0], 2 * lam * (1 - beta) * eta0 * gamma ** 2, atol=1e-3 * 2 * lam * 8)
    np.testing.assert_allclose(tau[:, [1, 2, 3, 5]], 0, atol=1e-9)
    # Newtonian at eta_0 on the same grid: identical velocity (both-sides diffusion cancels at steady state)
    newtonian = FluidProblem(grid, FluidProperties(rho, eta0), mean_pressure_gradient=(G, 0, 0))
    steady, _ = FluidSolver(newtonian, method="direct").step(FluidState.at_rest(newtonian), np.inf)
    np.testing.assert_allclose(u, steady.velocity[0], rtol=1e-6)


@pytest.mark.unit
def test_polymer_advection_is_bounded_and_moves_at_the_flow_speed():
    n, U, lam = 64, 1.0, 1e12  # no relaxation: pure transport
    grid = Grid.from_box((0, 0, 0), (1.0, 1.0 / n, 1.0 / n), (n, 1, 1), (True, True, True))
    problem = FluidProblem(grid, FluidProperties(1.0, 1.0, 1.0, lam, polymer=True))
    state = FluidState.at_rest(problem)
    state.velocity[0][:] = U
    x = grid.cell_centres(0)
    tau = np.zeros((n, 6))
    tau[(x > 0.2) & (x < 0.4), 0] = 1.0
    moved = advance_polymer_stress(problem, state, tau, 0.25)
    assert moved[:, 0].min() >= -1e-12 and moved[:, 0].max() <= 1 + 1e-12   # no new extrema (TVD)
    centre = np.sum(x * moved[:, 0]) / moved[:, 0].sum()
    assert centre == pytest.approx(0.3 + 0.25 * U, abs=0.5 / n)               # carried by U t
    assert moved[:, 0].sum() == pytest.approx(tau[:, 0].sum(), rel=1e-12)     # conservative
    assert moved[:, 0].max() > 0.9   # limited, not smeared flat by first-order upwinding


@pytest.mark.unit
def test_polymer_advection_is_the_same_across_a_periodic_face():
    # translation invariance along a periodic axis: advancing a shifted stress field gives the shifted
    # result, so the cells by the periodic face see the same stencil as any other (the numpy form of
    # the scheme, before the Numba kernel, gave the limiter the wrong far cell there: 4e-3 off)
    nx, U = 12, 0.3
    grid = Grid.from_box((0, 0, 0), (1.2, 0.3, 0.5), (nx, 3, 5), (True, False, False))
    problem = FluidProblem(grid, FluidProperties(1.0, 0.5, 0.5, 0.7, polymer=True))
    state = FluidState.at_rest(problem)
    rng = np.random.default_rng(2)
    # u_x varies across the section, not along x
    state.velocity[0][:] = U * (1.0 + 0.3 * rng.random(state.velocity[0].size).reshape(nx, 3, 5).mean(axis=0)[None]
                                ).repeat(nx, axis=0).reshape(-1)
    tau = rng.normal(0.0, 1.0, (grid.shape[0] * 3 * 5, 6))

    def roll(t):
        return np.roll(t.reshape(nx, 3, 5, 6), 4, axis=0).reshape(-1, 6)
    moved = advance_polymer_stress(problem, state, tau, 0.5)
    np.testing.assert_allclose(advance_polymer_stress(problem, state, roll(tau), 0.5), roll(moved),
                               rtol=0, atol=1e-12 * np.abs(moved).max())
    assert np.abs(moved - tau).max() > 0.1    # and the field did move


def _seed_duct(flow=1.0, stabilisation=1.0):
    """The seed channel's cross-section (W 1 mm across y, H 5 mm up z, channel_el30's 4 x 10 cells),
    8 cells long and periodic along x, its fluid (eta_0 0.1 Pa s, beta 0.5, lambda 0.366 s), driven
    to U ~ 5.6 mm/s (Q = 100 cm3/h) times ``flow``: a wall Weissenberg number lambda gamma_dot ~ 12
    times ``flow`` (1.6: the flow over a bed 37% of H deep)."""
    grid = Grid.from_box((0, 0, 0), (4e-3, 1e-3, 5e-3), (8, 4, 10), (True, False, False))
    fluid = FluidProperties(1220.0, 0.05, 0.05, 0.366, polymer=True, stabilisation=stabilisation)
    return FluidProblem(grid, fluid, mean_pressure_gradient=(-6.6e3 * flow, 0, 0))


def _steady(problem, dt, t=10.0):
    solver, state = FluidSolver(problem, method="direct"), FluidState.at_rest(problem)
    for _ in range(int(round(t / dt))):
        state, _ = solver.step(state, dt)
    return state


def _newtonian_flow_rate(problem):
    fluid = problem.fluid
    newtonian = FluidProblem(problem.grid, FluidProperties(fluid.density, fluid.zero_shear_viscosity),
                             mean_pressure_gradient=problem.mean_pressure_gradient)
    steady, _ = FluidSolver(newtonian, method="direct").step(FluidState.at_rest(newtonian), np.inf)
    return steady.velocity[0].mean()


@pytest.mark.verification
def test_the_seed_duct_at_channel_el30s_step_reaches_the_step_independent_steady_state():
    # channel_el30's step (0.05 s) and half of it reach one steady state, independent of the step; its
    # flow rate is the Newtonian duct's at eta_0 (in the continuum Oldroyd-B duct flow is, N2 = 0). Not
    # cell by cell: the stress divergence is differenced apart from the viscous operator, which the
    # both-sides diffusion cancels exactly only in plane flow; 4 cells across W leave up to 8% in the
    # corner cells
    problem = _seed_duct()
    states = {dt: _steady(problem, dt) for dt in (0.05, 0.025)}
    U = _newtonian_flow_rate(problem)
    assert U == pytest.approx(5.58e-3, rel=0.01)
    for state in states.values():
        assert state.velocity[0].mean() == pytest.approx(U, rel=0.01)
    np.testing.assert_allclose(states[0.05].velocity[0], states[0.025].velocity[0], rtol=0, atol=1e-3 * U)
    tau = [states[dt].polymer_stress for dt in (0.05, 0.025)]
    assert 15.0 < np.abs(tau[0][:, 0]).max() < 45.0     # tau_xx ~ 2 lambda eta_p gamma_dot^2 = 42 Pa at the wall
    np.testing.assert_allclose(tau[0], tau[1], rtol=0, atol=1e-3 * np.abs(tau[1]).max())


@pytest.mark.verification
def test_a_stronger_both_sides_diffusion_holds_the_flow_over_a_bed_with_the_same_steady_state():
    # 1.6 times the flow (over a bed 37% of H deep; wall Wi ~ 19) at dt 0.05 s: K = 1 diverges (as
    # does 1.3 times it), K = 3 (channel_el30's) and K = 4 reach one steady state, the Newtonian flow
    # rate's: the factor moves the step limit, not the answer
    with pytest.raises(PolymerStressDiverged):
        _steady(_seed_duct(1.3), 0.05)
    states = [_steady(_seed_duct(1.6, k), 0.05) for k in (3.0, 4.0)]
    U = _newtonian_flow_rate(_seed_duct(1.6))
    for state in states:
        assert state.velocity[0].mean() == pytest.approx(U, rel=0.01)
    np.testing.assert_allclose(states[0].velocity[0], states[1].velocity[0], rtol=0, atol=1e-4 * U)
    np.testing.assert_allclose(states[0].polymer_stress, states[1].polymer_stress, rtol=0,
                               atol=1e-4 * np.abs(states[1].polymer_stress).max())


@pytest.mark.unit
def test_a_diverging_polymer_stress_is_reported_with_the_step_to_reduce():
    # at twice channel_el30's step the explicit polymer force diverges (t ~ 5 s from rest): a clear
    # error naming time.dt, not a NaN deep in a solver
    problem = _seed_duct()
    solver, state = FluidSolver(problem, method="direct"), FluidState.at_rest(problem)
    with pytest.raises(PolymerStressDiverged, match=r"polymer stress diverged at t = .* time.dt = 0.1 s"):
        for _ in range(200):
            state, _ = solver.step(state, 0.1)
