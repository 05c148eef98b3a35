"""The Oldroyd-B solver's memory (issue 18, benchmarks/oldroyd_memory.md): the compact Jacobian
pattern of ``fem_dns.sparsity`` and the FGMRES restart length.

The compact matrix must hold exactly what dolfinx_mpc's full pattern holds after assembly (every
value, at the initial state, at a random state and with the pseudo-time term on), in a third of
the entries, on one rank and on two (where the same continuation must take the same Newton and
Krylov iterations to the same K on either pattern). The bound on stored entries a row is deterministic (a pattern, not a measured RSS,
which moves with the allocator and the process's history): going back to dolfinx_mpc's pattern
(about 330 entries a row on this cell) fails it.
"""
import ctypes
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")
import dolfinx_mpc  # noqa: E402
from petsc4py import PETSc  # noqa: E402

import fem_dns.continuation as continuation  # noqa: E402
from fem_dns import oldroyd_b  # noqa: E402
from fem_dns.linear_solvers import ViscoelasticLinearSettings, viscoelastic_ksp  # noqa: E402
from fem_dns.problem import load_problem  # noqa: E402
from fem_dns.sparsity import stored_entries  # noqa: E402
from fem_dns.stokes import _field_index_sets  # noqa: E402
from meshes import build_mesh  # noqa: E402
from meshes.spheres import lattice  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


class _Built(Exception):
    """Raised once the steady-state solver of oldroyd_b.solve exists (it carries it)."""


@pytest.fixture(scope="module")
def mesh_path(tmp_path_factory):
    """A coarse simple cubic cell (c = 0.2, h_sphere 0.5, ~12k unknowns)."""
    return build_mesh(lattice("simple_cubic", 0.2), 0.5, 1.0, tmp_path_factory.mktemp("ob_memory"),
                      name="sc").msh_path


@pytest.fixture(scope="module")
def solver(mesh_path):
    return built_solver(mesh_path)


def built_solver(mesh_path):
    """The SteadyStateSolver (system and Newton) that ``oldroyd_b.solve`` builds for the mesh,
    caught before it solves anything."""
    problem = load_problem(mesh_path, eta_s=0.5, G=1.0)

    class Caught(continuation.SteadyStateSolver):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            raise _Built(self)

    original, oldroyd_b.SteadyStateSolver = oldroyd_b.SteadyStateSolver, Caught
    try:
        oldroyd_b.solve(problem, {"fluid": {"beta": 0.5, "Wi": 1.0}}, log=lambda *a, **k: None)
    except _Built as built:
        return built.args[0]
    finally:
        oldroyd_b.SteadyStateSolver = original
    raise AssertionError("oldroyd_b.solve built no steady-state solver")


@pytest.mark.verification
def test_compact_jacobian_holds_every_value_of_the_full_pattern(solver):
    entries, differences = compare_with_full_pattern(solver)
    rows = solver.newton.A.getSize()[0]
    assert entries["compact"] < 0.4 * entries["full"]
    assert entries["compact"] < 150 * rows  # measured 126 (dolfinx_mpc: 382)
    for label, (norm, difference) in differences.items():
        assert difference == 0.0 and norm > 1.0, label


def compare_with_full_pattern(solver):
    """Stored entries of the compact and of dolfinx_mpc's matrix, and the Frobenius norm of the
    full-pattern Jacobian and of its difference from the compact one at the initial state, at a
    random state, and at a random state with the pseudo-time term. Both skip added zeros, as
    the compact matrix does: on N ranks they then stash and sum the same values for other ranks
    in the same order (without that, 3.5e-15 apart at the initial state on 2 ranks)."""
    newton = solver.newton
    full = dolfinx_mpc.assemble_matrix(newton.J, newton.mpc, bcs=newton.bcs)
    full.setOption(PETSc.Mat.Option.IGNORE_ZERO_ENTRIES, True)
    entries = {"compact": stored_entries(newton.A), "full": stored_entries(full)}
    rng = np.random.default_rng(5)
    state = newton.state
    differences = {}
    for label, inv_dt in (("initial state", 0.0), ("random state", 0.0), ("random state, pseudo-time", 3.0)):
        if label != "initial state":
            state.x.array[:] = rng.uniform(-1.0, 1.0, state.x.array.size)
            state.x.scatter_forward()
        solver.system.params.inv_dt.value = inv_dt
        newton.A.zeroEntries()
        newton._assemble_matrix(newton.A)
        dolfinx_mpc.assemble_matrix(newton.J, newton.mpc, bcs=newton.bcs, A=full)
        difference = full.copy()
        difference.axpy(-1.0, newton.A, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
        differences[label] = (full.norm(), difference.norm())
    return entries, differences


@pytest.mark.mpi
def test_compact_jacobian_on_two_ranks(solver, mesh_path):
    """On 2 ranks (ghost rows sent to their owners, masters owned by the other rank) the compact
    matrix holds every value of dolfinx_mpc's (difference 0.0 at three states: a nonzero outside
    the pattern would be dropped and show), stores exactly the entries it stores on one rank, and
    the continuation Wi = 0.01 -> 0.5 takes the same Newton and Krylov iterations on either
    pattern to the same K. Before the owner's component of such masters was used, 15% of the
    entries were missing on the coarser sc cell (difference norm 14.7 of 149.7)."""
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", OMP_NUM_THREADS="1")
    script = ("import sys; sys.path.insert(0, 'tests'); import test_oldroyd_memory as t; "
              "t.report_two_patterns(sys.argv[1])")
    proc = subprocess.run(["mpirun", "-n", "2", sys.executable, "-c", script, str(mesh_path)],
                          capture_output=True, text=True, env=env, timeout=900, cwd=REPO)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("{")))
    assert report["ranks"] == 2
    assert report["entries"]["compact"] == stored_entries(solver.newton.A)  # one rank's, same mesh
    assert report["entries"]["compact"] < 0.4 * report["entries"]["full"]
    for label, (norm, difference) in report["differences"].items():
        assert difference == 0.0 and norm > 1.0, label
    compact, full = report["continuation"]["compact"], report["continuation"]["full"]
    assert [r["Wi"] for r in compact] == [0.01, 0.5]
    for a, b in zip(compact, full):
        assert a["method"] == b["method"] == "steady_newton"
        assert (a["newton_iterations"], a["ksp_iterations"]) == (b["newton_iterations"], b["ksp_iterations"])
        assert a["K"] == pytest.approx(b["K"], rel=1e-12)


def report_two_patterns(mesh_path):
    """(Under mpirun.) Print on rank 0, as one JSON line, the compact pattern against dolfinx_mpc's
    (``compare_with_full_pattern``) and the continuation Wi = 0.01 -> 0.5 on each from the same
    start, on one partition (the mesh is read once: partitions differ between reads, and so do
    the Krylov iterations)."""
    import fem_dns.viscoelastic_newton as viscoelastic_newton

    entries, differences = compare_with_full_pattern(built_solver(mesh_path))
    G_start = 1.0
    problem = load_problem(mesh_path, eta_s=0.5, G=G_start)
    case = {"fluid": {"beta": 0.5, "Wi": 0.5}, "oldroyd_b": {"wi_path": [0.01], "linear_solver": "fieldsplit"}}
    compact_matrix = viscoelastic_newton.compact_matrix
    create_matrix = viscoelastic_newton.MonolithicNewton._create_matrix

    def full_pattern_skipping_zeros(newton):
        """dolfinx_mpc's matrix, skipping added zeros as the compact one does (see above)."""
        A = create_matrix(newton)
        A.setOption(PETSc.Mat.Option.IGNORE_ZERO_ENTRIES, True)
        return A

    continuation_records = {}
    for pattern in ("compact", "full"):
        viscoelastic_newton.compact_matrix = compact_matrix if pattern == "compact" else (lambda *a, **k: None)
        viscoelastic_newton.MonolithicNewton._create_matrix = (create_matrix if pattern == "compact"
                                                               else full_pattern_skipping_zeros)
        problem.G = G_start  # a solve leaves its converged G there, the next one's first guess
        records = oldroyd_b.solve(problem, case, log=lambda *a, **k: None)["viscoelastic"]["records"]
        continuation_records[pattern] = [{"Wi": r["Wi"], "K": r["F"], "method": r["method"],
                                          "newton_iterations": r["newton_iterations"],
                                          "ksp_iterations": r["ksp_iterations"]} for r in records]
    viscoelastic_newton.compact_matrix = compact_matrix
    viscoelastic_newton.MonolithicNewton._create_matrix = create_matrix
    comm = problem.mesh.comm
    if comm.rank == 0:
        print(json.dumps({"ranks": comm.size, "entries": entries, "differences": differences,
                          "continuation": continuation_records}), flush=True)


def test_fgmres_restart_is_the_default_setting(solver):
    """The FGMRES basis (2 restart vectors of full length) is what the defaults say."""
    newton = solver.newton
    settings = ViscoelasticLinearSettings(method="fieldsplit")
    W = newton.state.function_space
    ksp = viscoelastic_ksp(newton.A, settings, _field_index_sets(W, newton.mpc.function_space))
    assert ksp.getType() == "fgmres"
    assert _gmres_restart(ksp) == settings.restart == ViscoelasticLinearSettings.restart == 100
    ksp.destroy()


@pytest.mark.unit
def test_a_solve_frees_its_block_preconditioner(mesh_path):
    """PETSc holds the PCPYTHON context (BlockGaussSeidel: copies of the Jacobian's diagonal
    blocks and their KSPs), so nothing of it was freed when a solve returned: a sweep of chained Wi
    cases in one process grew by ~1.2 GB a case at 208k unknowns (issue 18, h_sphere 0.16), 68 MB
    at 15k. After each of two solves no context may be left alive."""
    import gc
    from fem_dns.linear_solvers import BlockGaussSeidel

    def alive():
        gc.collect()
        return {id(o) for o in gc.get_objects() if isinstance(o, BlockGaussSeidel)}

    before = alive()                # other tests' solvers (the module's fixture) may hold theirs
    case = {"fluid": {"beta": 0.5, "Wi": 0.01}, "oldroyd_b": {"wi_path": [0.01], "linear_solver": "fieldsplit"}}
    for _ in range(2):
        result = oldroyd_b.solve(load_problem(mesh_path, eta_s=0.5, G=1.0), case, log=lambda *a, **k: None)
        assert result["K"] > 1
        assert alive() <= before


def _gmres_restart(ksp) -> int:
    """KSPGMRESGetRestart (petsc4py 3.18 has no wrapper): the restart PETSc will use."""
    petsc = ctypes.CDLL("libpetsc_real.so.3.18")
    restart = np.zeros(1, dtype=PETSc.IntType)
    assert petsc.KSPGMRESGetRestart(ctypes.c_void_p(ksp.handle), restart.ctypes.data_as(ctypes.c_void_p)) == 0
    return int(restart[0])



@pytest.mark.verification
def test_block_gauss_seidel_is_petsc_multiplicative_fieldsplit(solver):
    """BlockGaussSeidel is PCFIELDSPLIT's multiplicative sweep without its row-block copies: the
    same FGMRES iterations and solution on one Newton system (Wi = 0.5, initial state)."""
    newton = solver.newton
    solver.system.params.Wi.value = 0.5
    solver.system.params.inv_dt.value = 0.0
    newton.impose_boundary_values()
    newton.residual_norm()  # b = F(w)
    newton.A.zeroEntries()
    newton._assemble_matrix(newton.A)
    newton.A.assemble()
    W = newton.state.function_space
    fields = _field_index_sets(W, newton.mpc.function_space)
    settings = ViscoelasticLinearSettings(method="fieldsplit")
    solutions, iterations = [], []
    for outer in ("python", "fieldsplit"):
        ksp = viscoelastic_ksp(newton.A, settings, fields)
        pc = ksp.getPC()
        assert pc.getType() == "python"
        if outer == "fieldsplit":
            splits = pc.getPythonContext().splits
            pc.setType("fieldsplit")
            pc.setFieldSplitType(PETSc.PC.CompositeType.MULTIPLICATIVE)
            pc.setFieldSplitIS(*splits)
            ksp.setFromOptions()
        x = newton.b.duplicate()
        ksp.solve(newton.b, x)
        assert ksp.getConvergedReason() > 0
        iterations.append(ksp.getIterationNumber())
        solutions.append(x)
        ksp.destroy()
    assert iterations[0] == iterations[1] > 10
    difference = solutions[0].copy()
    difference.axpy(-1.0, solutions[1])
    assert difference.norm() <= 1e-10 * solutions[1].norm()
