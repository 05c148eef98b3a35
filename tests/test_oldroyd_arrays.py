"""Oldroyd-B (beta = 0.5) through periodic sphere arrays on coarse meshes: a simple cubic cell
(c = 0.2, h_sphere 0.3 a) and a small random array (phi = 0.04, 2 spheres, h_sphere 0.6 a, about
100 s; the same array at phi = 0.2 took 250 s and would push `make test` past 20 min, and the
simple cubic cell is the phi = 0.2 case). Tested: Wi -> 0 against the Newtonian K of the same
mesh, continuation to Wi = 4 by steady Newton with the fieldsplit Krylov solver, the periodic
force balance with polymer stress (exact for the discrete reaction forces), U = 1 imposed by the
bordered G, and exp(Psi) SPD with the largest eigenvalue of c reported. The seed's grid is a
benchmark (bench_oldroyd_arrays.py).

Numbers measured when this was written (benchmarks/oldroyd_arrays.md), simple cubic: K_N = 6.8580,
K(0.01) = 6.8592 (+1.8e-4), K(0.5) = 6.172, K(1) = 6.263, K(2) = 6.336, K(4) = 5.960;
consistent force balance 2.6e-5, traction 2.7%; max eigenvalue of c 494 at Wi = 4.

The random cell (RSA seed 1) against seeds 1-5 (benchmarks/seed_spread_oldroyd.md): every seed
reaches Wi = 4 by steady Newton with a quadratic tail, SPD c, a max eigenvalue rising with Wi
(85-187 at Wi 4, > 10 asserted) and the force balance to 1e-14; the last Newton residual is 1.4e-10
to 9.9e-10 (seed 1 the largest): the 1e-9 bound is Newton's own absolute stopping tolerance, so it
holds whenever the solve converges on it.
"""
import functools
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import ufl

pytest.importorskip("dolfinx")
from dolfinx import fem  # noqa: E402

from fem_dns import oldroyd_b  # noqa: E402
from fem_dns.forces import fluid_volume  # noqa: E402
from fem_dns.linear_solvers import LinearSolverSettings  # noqa: E402
from fem_dns.periodic import periodic_constraint  # noqa: E402
from fem_dns.problem import load_problem  # noqa: E402
from fem_dns.runner import newtonian_result  # noqa: E402
from fem_dns.viscoelastic_forms import mixed_element  # noqa: E402
from fem_dns.viscoelastic_newton import MonolithicNewton  # noqa: E402
from meshes import build_mesh  # noqa: E402
from meshes.spheres import lattice, random_periodic  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
WI_PATH = [0.01, 0.5, 1.0, 2.0, 4.0]
# name: (sphere configuration, h_sphere, h_bulk)
CELLS = {"simple_cubic_c0.2": (lambda: lattice("simple_cubic", 0.2), 0.3, 0.6),
         "random_phi0.04_ns2": (lambda: random_periodic(phi=0.04, ns=2, seed=1), 0.6, 1.2)}
SIMPLE_CUBIC = "simple_cubic_c0.2"


def quiet(*args, **kwargs):
    pass


@pytest.fixture(scope="module")
def cell_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("ob_cells")


@functools.lru_cache(maxsize=None)
def solved_cell(name, out_dir):
    """Mesh path, the Newtonian result and the Oldroyd-B result along WI_PATH (one continuation)."""
    configuration, h_sphere, h_bulk = CELLS[name]
    mesh_path = build_mesh(configuration(), h_sphere, h_bulk, out_dir, name=name).msh_path
    newtonian = newtonian_result(load_problem(mesh_path, eta_s=1.0, G=1.0),
                                 LinearSolverSettings(method="direct"), U_target=1.0)["result"]
    problem = load_problem(mesh_path, eta_s=0.5, G=1.0)  # G is found by the bordered Newton
    result = oldroyd_b.solve(problem, {"fluid": {"beta": 0.5, "Wi": WI_PATH[-1]},
                                       "oldroyd_b": {"wi_path": WI_PATH[:-1]}}, log=quiet)
    return mesh_path, problem, newtonian, result


# the random cell's Wi path to 4 takes minutes: `make test-long` (CI runs both)
@pytest.fixture(scope="module", params=[name if name == SIMPLE_CUBIC else pytest.param(name, marks=pytest.mark.long)
                                        for name in CELLS])
def runs(request, cell_dir):
    """(problem, Newtonian result, Oldroyd-B result) of each cell."""
    return solved_cell(request.param, cell_dir)[1:]


@pytest.fixture(scope="module")
def mesh_path(cell_dir):
    return solved_cell(SIMPLE_CUBIC, cell_dir)[0]


@pytest.fixture(scope="module")
def simple_cubic(cell_dir):
    return solved_cell(SIMPLE_CUBIC, cell_dir)[2:]


@pytest.mark.verification
def test_initial_state_is_periodic_after_imposing_boundary_values(mesh_path):
    """dolfinx_mpc's backsubstitution adds the master value to the slave entry: the uniform
    initial velocity must stay uniform (it used to read 2 on every slave, 1 on the masters)."""
    problem = load_problem(mesh_path, eta_s=0.5, G=1.0)
    W = fem.FunctionSpace(problem.mesh, mixed_element(problem.mesh, oldroyd_b.GEOMETRY))
    bcs = problem.dirichlet_bcs(W)
    mpc = periodic_constraint(W, problem.box_min, problem.box_max, problem.periodic_axes, bcs)
    state = fem.Function(W)
    state.sub(0).interpolate(lambda x: np.vstack([np.ones(x.shape[1]), 0 * x[0], 0 * x[0]]))
    v = ufl.TestFunctions(W)[0]
    F = ufl.inner(ufl.split(state)[0], v) * ufl.dx
    newton = MonolithicNewton(F, ufl.derivative(F, state), state, bcs, mpc=mpc)
    newton.impose_boundary_values()
    _, ux_dofs = W.sub(0).sub(0).collapse()
    values = np.unique(np.round(state.x.array[ux_dofs], 12))
    assert set(values) == {0.0, 1.0}  # 0 on the spheres, 1 everywhere else, slaves included


@pytest.mark.verification
def test_small_wi_recovers_the_newtonian_drag_of_the_same_mesh(simple_cubic):
    """K(Wi) - K_N = O(Wi^2) + the DEVSS-G gap O(h^2): at Wi = 0.01 far below the elastic
    effect at Wi = 0.5 (10% on this cell). On the simple cubic cell's h_sphere 0.3 only: the
    random cell's h_sphere 0.6 has a DEVSS gap of ~1e-3 (measured), which says nothing new."""
    newtonian, result = simple_cubic
    K = {r["Wi"]: r["F"] for r in result["viscoelastic"]["records"]}
    gap = abs(K[0.01] / newtonian["K"] - 1)
    assert gap < 1e-3, (K[0.01], newtonian["K"])
    assert abs(K[0.5] / newtonian["K"] - 1) > 50 * gap


@pytest.mark.verification
def test_continuation_reaches_wi_4_by_steady_newton(runs):
    _, _, result = runs
    records = result["viscoelastic"]["records"]
    assert [r["Wi"] for r in records] == WI_PATH
    for r in records:
        assert r["converged"] and r["method"] == "steady_newton", (r["Wi"], r["method"])
        newton = [h for h in r["history"] if h["kind"] == "steady_newton"][-1]
        # quadratic convergence at the end: a step from below 0.1 gains at least half again as many
        # digits (a wrong Jacobian converges linearly); the last residual is at the round-off floor
        res = newton["residuals"]
        assert res[-1] < 1e-9 and any(b < a ** 1.5 for a, b in zip(res, res[1:]) if a < 0.1), res
        # every Krylov solve converged (a diverged one is an error, never a step)
        assert r["ksp_reasons"] and all(name.startswith("CONVERGED") for name in r["ksp_reasons"])
        assert r["conformation"]["spd"] and np.isfinite(r["conformation"]["c_max_eigenvalue"])
    # the elastic stretch grows with Wi and is reported
    eig = [r["conformation"]["c_max_eigenvalue"] for r in records]
    assert all(b > a for a, b in zip(eig, eig[1:])) and eig[-1] > 10
    assert result["viscoelastic"]["c_max_eigenvalue"] == eig[-1]


@pytest.mark.verification
def test_force_balance_with_polymer_stress_and_imposed_flux(runs):
    """sum_i F_t,i = G V_box at Wi = 4. The reaction forces meet it exactly up to the curved mesh's
    volume error: the momentum residual summed over all velocity test functions is -G V_fluid of
    the mesh, so sum_i F_t,i - G V_box = G (V_fluid,mesh - V_fluid,exact), to solver tolerance.
    U = 1 is met by the bordered Newton to round-off."""
    problem, _, result = runs
    assert result["U"] == pytest.approx(1.0, abs=1e-10)
    volume_error = (fluid_volume(problem) - (problem.V_box - problem.n_spheres * problem.sphere_volume))
    total = sum(f[0] for f in result["forces"])
    assert total == pytest.approx(result["G"] * (problem.V_box + volume_error), rel=1e-8)


@pytest.mark.verification
def test_traction_quadrature_with_polymer_stress_meets_the_balance(simple_cubic):
    """The direct traction quadrature with tau_p, independent of the residual, meets
    sum_i F_t,i = G V_box at Wi = 4 to its discretisation error on the simple cubic cell's
    h_sphere 0.3 (2.2% for the Newtonian flow, 2.7% measured at Wi 4). (On the random cell's
    h_sphere 0.6 it is 6-7%: the stress layers at Wi 4 are barely resolved there.)"""
    _, result = simple_cubic
    assert result["force_balance_rel_diff"] < 0.05


@pytest.mark.verification
def test_bad_time_step_is_rejected_and_retried(simple_cubic, mesh_path):
    """The steady Newton solve is limited to one iteration (so it fails) and a pseudo-time step to
    three; the march starts at dt = 10 a/U, a thousand relaxation times at Wi = 0.01, far too long
    for three iterations from the uniform initial flow. Each failed step must be rejected and
    retried from the last accepted state at dt / 4, and the run must still reach the steady state
    that steady Newton finds on this mesh (no rejected state is kept). Measured: four rejections
    (dt 10 -> 0.156), then steps from dt 0.039 up, and the polish by steady Newton."""
    problem = load_problem(mesh_path, eta_s=0.5, G=1.0)
    result = oldroyd_b.solve(problem, {"fluid": {"beta": 0.5, "Wi": 0.01},
                                       "oldroyd_b": {"dt_initial": 10.0, "newton_max_iterations": 1,
                                                     "pseudo_newton_max_iterations": 3}}, log=quiet)
    (record,) = result["viscoelastic"]["records"]
    history = record["history"]
    assert history[0]["kind"] == "steady_newton" and not history[0]["converged"]
    first = next(i for i, h in enumerate(history) if h["kind"] == "pseudo_step")
    before = history[1:first]
    assert before and all(h["kind"] == "pseudo_step_rejected" for h in before)
    assert [h["dt"] for h in before[:2]] == [10.0, 2.5]
    assert history[first]["dt"] == before[-1]["dt"] / 4  # retried at a quarter of the failed step
    assert all(np.isfinite(h["F"]) for h in history if h["kind"] == "pseudo_step")
    assert record["converged"] and record["method"].startswith("pseudo_time")
    assert record["conformation"]["spd"]
    _, steady = simple_cubic
    K_steady = {r["Wi"]: r["F"] for r in steady["viscoelastic"]["records"]}[0.01]
    assert record["F"] == pytest.approx(K_steady, rel=1e-6)


@pytest.mark.verification
@pytest.mark.mpi
def test_mpirun_two_ranks_reproduces_serial(simple_cubic, mesh_path, tmp_path):
    """The case runner on 2 ranks (bjacobi + ILU on Psi instead of ILU) reaches the same steady
    state: K at Wi = 0.5 and the force balance agree with the serial continuation. Its checkpoint
    (dofs named by sub-space, component and coordinate, since the partition is not reproducible)
    resumes a second 2-rank run at Wi = 0.5 with the same K."""
    _, serial = simple_cubic
    K_serial = {r["Wi"]: r["F"] for r in serial["viscoelastic"]["records"]}
    case = tmp_path / "ob_mpi.toml"
    case.write_text(f'[case]\nname = "ob_mpi"\n[mesh]\nfile = "{mesh_path}"\n'
                    f'[fluid]\nmodel = "oldroyd_b"\nbeta = 0.5\nWi = 0.5\n[drive]\nU = 1.0\n'
                    f'[oldroyd_b]\nwi_path = [0.01]\ncheckpoint = "{tmp_path / "ck"}"\n'
                    f'[output]\ndir = "{tmp_path / "out"}"\n')
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", OMP_NUM_THREADS="1")
    command = ["mpirun", "-n", "2", sys.executable, "-m", "fem_dns.cli", "run", str(case)]
    proc = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    parallel = json.loads((tmp_path / "out" / "ob_mpi.json").read_text())
    assert sorted(p.name for p in tmp_path.glob("ck*")) == ["ck.json", "ck.npz"]
    (tmp_path / "out" / "ob_mpi.json").unlink()
    again = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600, cwd=REPO)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "resumed from checkpoint at Wi = 0.5" in again.stdout, again.stdout[-2000:]
    resumed = json.loads((tmp_path / "out" / "ob_mpi.json").read_text())
    # the same state on another partition (they differ from run to run): forces summed in another order
    assert resumed["result"]["K"] == pytest.approx(parallel["result"]["K"], rel=1e-12)
    assert parallel["n_ranks"] == 2
    assert parallel["result"]["K"] == pytest.approx(K_serial[0.5], rel=1e-7)
    assert parallel["result"]["U"] == pytest.approx(1.0, abs=1e-10)
    assert parallel["result"]["force_balance_rel_diff_consistent"] < 1e-4
