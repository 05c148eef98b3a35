"""Verification of the two-way coupling (dpm.coupling, dpm.drag, dpm.simulation): settling
velocities against exact values, exact conservation, determinism.

Random configurations (seeded) appear in the hindered-settling check on a random placement, whose
bound comes from a measured spread over seeds (benchmarks/bench_settling_fluctuations.py), and in
the conservation and determinism checks, which are identities for any placement (checked with
shifted seeds by benchmarks/bench_seed_audit.py)."""
import json

import numpy as np
import pytest

from closure.export import export
from closure.laws import single_sphere_oldroyd_b
from dpm.collisions import make_collision_model
from dpm.drag import DragInputError, make_drag_model
from dpm.fluid import FluidProblem, FluidProperties, FluidSolver
from dpm.grid import Grid
from dpm.particles import Particles
from dpm.simulation import SettlingProblem, SettlingSolver, Simulation

# the seed's annulus materials (section 5.2): d = 200 um glass-like spheres in a 0.01 Pa s oil
D, RHO_P, RHO_F, ETA, G = 200e-6, 5000.0, 1000.0, 0.01, 9.81
U_STOKES = (RHO_P - RHO_F) * G * D ** 2 / (18 * ETA)  # 8.72 mm/s
TAU_P = RHO_P * D ** 2 / (18 * ETA)                    # 1.1 ms: the particle response time


def settling_solver(grid, drag, mean_gradient=(0, 0, 0), relaxation_time=0.0, gravity=(0, 0, -G)):
    """Newtonian fluid, or Oldroyd-B (beta = 0.5, polymer stress solved on the grid) when lambda > 0."""
    elastic = relaxation_time > 0
    properties = FluidProperties(RHO_F, ETA / 2 if elastic else ETA, ETA / 2 if elastic else 0.0, relaxation_time,
                                 polymer=elastic)
    fluid = FluidProblem(grid, properties, mean_pressure_gradient=mean_gradient)
    problem = SettlingProblem(fluid, gravity, drag, make_collision_model("none"))
    return SettlingSolver(problem, FluidSolver(fluid, method="direct"))


def single_sphere_velocity(drag, relaxation_time=0.0, steps=25, dt=0.01):
    """Settling velocity history (m/s, downward positive) of one sphere in a closed 4 cm box of 8^3
    cells (cell = 25 d, so that the sphere's own disturbance, spread over a cell, is below 0.3%)."""
    L = 0.04
    solver = settling_solver(Grid.from_box((0, 0, 0), (L, L, L), (8, 8, 8)), drag, relaxation_time=relaxation_time)
    particles = Particles(np.array([[0.51 * L, 0.52 * L, 0.8 * L]]), D, RHO_P)
    state = solver.initial_state(particles)
    history = []
    for _ in range(steps):
        solver.step(state, dt)
        history.append(-particles.v[0, 2])
    return np.array(history)


@pytest.mark.verification
def test_single_sphere_reaches_stokes_velocity_without_overshoot():
    history = single_sphere_velocity(make_drag_model("stokes"), dt=0.01)  # dt = 9 tau_p
    assert history[-1] / U_STOKES == pytest.approx(1.0, abs=0.01)
    assert np.all(history <= history[-1] * (1 + 1e-6))  # relaxes monotonically, never overshoots


@pytest.fixture
def oldroyd_b_closure(tmp_path):
    json_path = tmp_path / "f0.json"
    export("single_sphere_oldroyd_b", None, [0.01, 0.1], [0.0, 1.0, 4.0], tmp_path / "f0.csv", json_path,
           policy="clamp")
    return json_path


@pytest.mark.verification
@pytest.mark.parametrize("wi_target, elastic_effect", [(1.0, 0.002), (3.5, 0.03)])
def test_single_sphere_in_oldroyd_b_settles_at_stokes_over_f0(oldroyd_b_closure, wi_target, elastic_effect):
    # lambda chosen so that Wi = lambda U / a is near wi_target at the Stokes velocity
    relaxation_time = wi_target * (D / 2) / U_STOKES
    drag = make_drag_model("closure", file=str(oldroyd_b_closure), law="single_sphere_oldroyd_b")
    u = single_sphere_velocity(drag, relaxation_time)[-1]
    wi = relaxation_time * u / (D / 2)
    expected = U_STOKES / single_sphere_oldroyd_b(np.array([0.0]), np.array([wi]))[0]
    assert u / expected == pytest.approx(1.0, abs=0.01)
    assert abs(expected / U_STOKES - 1) > elastic_effect  # F0 = 0.997 near Wi = 1, 1.08 near Wi = 3.5


def homogeneous_suspension(phi, n_cells=3, L=4e-3, seed=1, placement="random"):
    """A triply periodic box of spheres at volume fraction near phi whose mean pressure gradient
    carries the suspension's excess weight (no net force on the box).

    ``placement="random"`` draws the centres uniformly with ``seed``; ``"lattice"`` puts m^3 spheres
    on a simple cubic lattice with m a multiple of ``n_cells`` nearest the count for phi, so every
    cell holds the same spheres at the same offsets and the porosity is uniform (``seed`` unused).
    Returns the solver, its initial state and the box's actual volume fraction."""
    n = int(round(phi * L ** 3 / (np.pi / 6 * D ** 3)))
    if placement == "lattice":
        m = n_cells * max(1, int(round(n ** (1 / 3) / n_cells)))
        x = (np.stack(np.meshgrid(*[np.arange(m)] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.5) * (L / m)
    elif placement == "random":
        x = np.random.default_rng(seed).random((n, 3)) * L
    else:
        raise ValueError(f"placement must be random or lattice, got {placement!r}")
    n = len(x)
    gradient = n * np.pi / 6 * D ** 3 * (RHO_P - RHO_F) * (-G) / L ** 3
    grid = Grid.from_box((0, 0, 0), (L, L, L), (n_cells,) * 3, (True, True, True))
    solver = settling_solver(grid, make_drag_model("richardson_zaki"), mean_gradient=(0, 0, gradient))
    particles = Particles(x, D, RHO_P)
    return solver, solver.initial_state(particles), n * np.pi / 6 * D ** 3 / L ** 3


def settling_error(solver, state, phi_box):
    """Mean settling velocity relative to the zero-volume-flux frame, as the relative error against
    Richardson-Zaki's U_Stokes (1 - phi)^4.65 at the box's phi."""
    V = np.prod(solver.problem.fluid.grid.upper)
    fluid_flux = state.fluid.momentum(solver.problem.fluid)[2] / RHO_F / V    # mean eps u_z
    slip = state.particles.v[:, 2].mean() - fluid_flux / (1 - phi_box)
    settling = -(1 - phi_box) * slip
    return settling / U_STOKES / (1 - phi_box) ** 4.65 - 1


def hindered_settling_error(phi, duration=0.04, dt=2e-3, **suspension):
    """:func:`settling_error` after ``duration`` s (36 particle response times at 0.04 s) of
    :func:`homogeneous_suspension` (phi, **suspension)."""
    solver, state, phi_box = homogeneous_suspension(phi, **suspension)
    Simulation(solver, state, dt).run(duration)
    return settling_error(solver, state, phi_box)


@pytest.mark.verification
@pytest.mark.parametrize("phi", [0.05, 0.1, 0.2])
def test_hindered_settling_follows_richardson_zaki(phi):
    """On a lattice placement (uniform porosity) the coupled suspension settles at the mean-field
    law U_Stokes (1 - phi)^4.65 in the zero-volume-flux frame: the porosity, the drag, the mean
    pressure gradient carrying the excess weight and the fluid's back-flow must all be right for
    that to hold. Measured error on 2^3 to 8^3 cells, phi 0.05-0.3, t = 0.02-0.08 s: at most 3e-16
    (benchmarks/settling_fluctuations.md); 1e-12 leaves round-off room and nothing else.
    (A random placement is the next test: its porosity fluctuations drive a convection of their
    own, +3% to +16% at phi 0.2 depending on the seed, which is not the mean-field law.)"""
    assert abs(hindered_settling_error(phi, placement="lattice")) < 1e-12


def closed_column_settling(phi, steps, dt=0.03):
    """A simple cubic lattice at solid fraction phi filling a column of 2 x 2 x 16 cells, two
    spheres a cell along each axis, periodic across and closed at the bottom and top, released from
    rest. Returns, after each step, the mean settling velocity of the spheres in the middle half of
    the column (m/s, downward positive)."""
    a = (np.pi / 6 * D ** 3 / phi) ** (1 / 3)           # lattice spacing for phi
    n = (4, 4, 32)
    x = (np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), -1).reshape(-1, 3) + 0.5) * a
    grid = Grid.from_box((0, 0, 0), tuple(a * m for m in n), (2, 2, 16), (True, True, False))
    solver = settling_solver(grid, make_drag_model("richardson_zaki"))
    state = solver.initial_state(Particles(x, D, RHO_P))
    middle = (x[:, 2] > 0.25 * a * n[2]) & (x[:, 2] < 0.75 * a * n[2])
    history = []
    for _ in range(steps):
        solver.step(state, dt)
        history.append(-state.particles.v[middle, 2].mean())
    return np.array(history)


@pytest.mark.verification
@pytest.mark.parametrize("phi", [0.3, 0.55])
def test_dense_suspension_in_a_closed_column_settles_at_richardson_zaki(phi):
    """In a closed column the mixture's volume flux is zero, so the spheres in the column's
    uniform middle settle at U_Stokes (1 - phi)^4.65 in the frame of the walls, once they have
    reached it; the fluid must make room for them in the step they move. With d(eps)/dt taken from
    the previous step instead, the back-flow the fluid made for last step's motion carried the
    stiff spheres (dt / tau = 27) back: at phi 0.55 the mean swung 2.2, -0.5, 2.8, -1.2, 3.7, ...
    times the law from step to step, at phi 0.6 2.5, -1.3, 4.4, -4.1, 8.6 (it grows once phi /
    (1 - phi) > 1). Measured with the volume flux implicit, from the fourth step on: within 4.1e-4
    of the law at phi 0.3 and 0.55 (the first steps start from rest with no pressure field; the
    top and bottom layers, where the porosity jumps, reach the middle only after ~10 steps)."""
    law = U_STOKES * (1 - phi) ** 4.65
    history = closed_column_settling(phi, steps=6) / law
    print(f"phi {phi}: settling / Richardson-Zaki by step " + " ".join(f"{h:.5f}" for h in history))
    assert np.all(np.abs(history[3:] - 1) < 1e-3)


#: Random placement on the 3^3 grid at phi 0.2, t = 0.04 s: mean and standard deviation over seeds
#: of the error against Richardson-Zaki (benchmarks/settling_fluctuations.md, seeds 1-20).
RANDOM_PLACEMENT_BIAS = (0.0853, 0.0330)


@pytest.mark.verification
@pytest.mark.parametrize("first_seed", [1, 101])
def test_random_placement_settles_faster_than_richardson_zaki_by_the_measured_bias(first_seed):
    """A random placement's porosity fluctuations on a coarse grid drive a convection that raises
    the mean settling velocity above the mean-field law: on this 3^3 grid at phi 0.2, seeds 1-20
    give +2.7% to +15.5% (mean +8.5%, std dev 3.3%; more cells or larger phi give more, up to +61%
    on 8^3 cells, benchmarks/settling_fluctuations.md). A single seed is +-10% of the law only by
    chance (4 of those 20 are not), so the check is on the mean of five seeds: above the law, and
    within four standard deviations of a five-seed mean (4 x 3.3% / sqrt 5 = 5.9%) of the measured
    bias. All 15504 five-seed subsets of seeds 1-20 lie within it (+4.8% to +13.0%); the second
    case runs seeds the bound was not measured on."""
    seeds = range(first_seed, first_seed + 5)
    errors = [hindered_settling_error(0.2, seed=s) for s in seeds]
    print(f"seeds {list(seeds)}: errors against Richardson-Zaki " + " ".join(f"{e:+.4f}" for e in errors))
    mean, sigma = RANDOM_PLACEMENT_BIAS
    assert np.mean(errors) > 0
    assert abs(np.mean(errors) - mean) < 4 * sigma / np.sqrt(len(errors)), (list(seeds), errors)


@pytest.mark.unit
def test_momentum_exchange_is_exact_and_total_momentum_conserved():
    solver, state, _ = homogeneous_suspension(0.05, seed=3)
    parts = state.particles
    parts.v[:] = np.random.default_rng(4).normal(0, U_STOKES, parts.v.shape)  # a stirred start
    fluid = solver.problem.fluid
    p0 = parts.momentum().copy()
    for _ in range(5):
        solver.step(state, 2e-3)
    # gravity and the mean gradient balance exactly: nothing acts on the box as a whole
    total = state.fluid.momentum(fluid) + parts.momentum()
    scale = np.abs(p0).max() + np.abs(parts.momentum()).max()
    assert np.abs(total - p0).max() < 1e-11 * scale
    # what the fluid gained from drag is what the particles lost to it (to round-off)
    np.testing.assert_allclose(state.exchanged_momentum, -state.drag_impulse, rtol=0,
                               atol=1e-12 * np.abs(state.drag_impulse).max())
    assert np.abs(state.drag_impulse).max() > 0.1 * scale  # and the exchange was not negligible


@pytest.mark.unit
def test_multirate_dem_keeps_the_momentum_exchange_exact():
    """The same balance with multi-rate DEM: a stirred lattice whose spheres are mostly free (one
    exact push a step) and partly sub-stepped; the drag the fluid receives is the mean of what each
    sphere felt, so the exchange closes to round-off and the box's total momentum is kept (contact
    forces cancel pairwise)."""
    solver, state, _ = homogeneous_suspension(0.05, seed=3, placement="lattice")
    parts = state.particles
    parts.v[:] = np.random.default_rng(4).normal(0, U_STOKES, parts.v.shape)
    model = make_collision_model("dem_hertz", multirate=True)
    model.prepare(parts, solver.problem.fluid.grid, 2e-3)
    solver.problem.collisions = model
    p0 = parts.momentum().copy()
    for _ in range(5):
        solver.step(state, 2e-3)
    total = state.fluid.momentum(solver.problem.fluid) + parts.momentum()
    scale = np.abs(p0).max() + np.abs(parts.momentum()).max()
    assert np.abs(total - p0).max() < 1e-11 * scale
    np.testing.assert_allclose(state.exchanged_momentum, -state.drag_impulse, rtol=0,
                               atol=1e-12 * np.abs(state.drag_impulse).max())
    assert 0 < model.stats["active"] < model.stats["steps"] * parts.n     # both kinds of sphere


@pytest.mark.unit
def test_closed_box_volume_balance_closes_with_porosity():
    L = 4e-3
    solver = settling_solver(Grid.from_box((0, 0, 0), (L, L, L), (4, 4, 4)), make_drag_model("stokes"))
    particles = Particles(np.random.default_rng(5).uniform(0.2 * L, 0.8 * L, (300, 3)), D, RHO_P)
    state = solver.initial_state(particles)
    volume_flux = particles.parcel_volume.sum() * U_STOKES / L   # scale of d(eps)/dt * V per cell
    for _ in range(4):
        report = solver.step(state, 2e-3)
        assert abs(report["volume_imbalance"]) < 1e-10 * volume_flux
        assert report["max_divergence"] < 1e-10 * U_STOKES / L
    # fluid plus particle volume fills the box
    fluid_volume = state.fluid.porosity.sum() * solver.problem.fluid.grid.cell_volume
    assert fluid_volume + particles.parcel_volume.sum() == pytest.approx(L ** 3, rel=1e-12)


@pytest.mark.unit
def test_same_seed_same_answer_bit_for_bit():
    runs = []
    for _ in range(2):
        solver, state, _ = homogeneous_suspension(0.1, seed=7)
        for _ in range(3):
            solver.step(state, 2e-3)
        runs.append((state.particles.x.tobytes(), state.particles.v.tobytes(),
                     b"".join(u.tobytes() for u in state.fluid.velocity)))
    assert runs[0] == runs[1]


@pytest.mark.unit
def test_closure_of_wrong_law_or_version_is_rejected(oldroyd_b_closure, tmp_path):
    with pytest.raises(DragInputError, match="drag.law"):
        make_drag_model("closure", file=str(oldroyd_b_closure), law="seed_eq15")
    document = json.loads(oldroyd_b_closure.read_text())
    document["version"] = 2
    bad = tmp_path / "v2.json"
    bad.write_text(json.dumps(document))
    with pytest.raises(DragInputError, match="version"):
        make_drag_model("closure", file=str(bad), law="single_sphere_oldroyd_b")
    with pytest.raises(DragInputError, match="drag.model"):
        make_drag_model("schiller_naumann")


@pytest.mark.unit
def test_weissenberg_number_on_the_shear_scale_is_lambda_times_the_local_shear_rate():
    from dpm.drag import DragModel

    seen = []

    def probe(phi, Wi):  # a drag law that records the Wi it is asked for
        seen.append(np.array(Wi))
        return np.ones_like(phi)

    L, n, shear, lam = 1e-2, 8, 3.0, 0.2
    grid = Grid.from_box((0, 0, 0), (L, L, L), (2, 2, n), (True, True, False))
    fluid = FluidProblem(grid, FluidProperties(RHO_F, ETA, relaxation_time=lam))
    problem = SettlingProblem(fluid, (0, 0, 0), DragModel("probe", probe, "probe"), make_collision_model("none"),
                              weissenberg_scale="shear")
    solver = SettlingSolver(problem, FluidSolver(fluid, method="direct"))
    state = solver.initial_state(Particles(np.array([[0.3 * L, 0.6 * L, 0.45 * L]]), D, RHO_F))
    z = fluid.face_lattices[0].coordinates(2)
    state.fluid.velocity[0][:] = np.tile(shear * z, fluid.face_lattices[0].size // n)  # u = gamma_dot z
    solver.step(state, 1e-3)
    assert seen[0][0] == pytest.approx(lam * shear, rel=1e-9)
