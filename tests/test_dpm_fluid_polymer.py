"""Verification of the Oldroyd-B polymer stress on the grid (dpm.fluid_polymer)."""
import numpy as np
import pytest

from dpm.fluid import FluidProblem, FluidProperties, FluidSolver, FluidState
from dpm.fluid_polymer import advance_polymer_stress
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
