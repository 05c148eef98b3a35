"""gmsh meshes of sphere configurations (meshes.mesher) and the CLI."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from meshes import build_mesh, cli, spheres as S, tags
from meshes.mesher import MeshingError
from vesuspend import DATA

REPO = Path(__file__).resolve().parent.parent


def _area_deficit_bounds(rec):
    """Sphere volume missed by the inscribed polyhedra: at least a/3 times the area missed
    (V = sum A_f d_f / 3 with face distances d_f <= a) and, for fine triangles, at most a times it."""
    deficit = sum(4 * math.pi * r ** 2 - A for r, A in zip(rec["radii"], rec["sphere_area_mesh"]))
    return deficit * rec["radius"] / 3, deficit * rec["radius"]


@pytest.fixture(scope="module")
def sc_mesh(tmp_path_factory):
    return build_mesh(S.lattice("sc", 0.216), cli.DEFAULT_H_SPHERE, 0.5, tmp_path_factory.mktemp("sc"), "sc")


@pytest.mark.verification
def test_simple_cubic_cell_geometry(sc_mesh):
    rec = json.loads(sc_mesh.json_path.read_text())
    assert sc_mesh.msh_path.is_file()
    # each sphere's surface within 1% of 4 pi a^2 at the default resolution
    assert rec["sphere_area_rel_error_max"] < 0.01
    assert all(A < 4 * math.pi for A in rec["sphere_area_mesh"])  # inscribed
    lo, hi = _area_deficit_bounds(rec)
    excess = rec["V_fluid_mesh"] - rec["V_fluid_exact"]
    assert lo <= excess <= hi
    assert rec["phi_mesh"] == pytest.approx(0.216, abs=0.005)
    for ax in "xyz":
        match = rec["periodic_match"][ax]
        assert match["nodes_min"] == match["nodes_max"] > 10
        assert match["max_distance"] < 1e-10
        # identical triangles, hence identical edges and P2 mid-edge nodes
        assert match["triangles_min"] == match["triangles_max"] and match["max_triangle_distance"] < 1e-10
    assert rec["sphere_tags"] == [tags.SPHERE_BASE]
    for key in ("kind", "radius", "centres", "images", "box_min", "box_max", "periodic", "phi_nominal", "V_box",
                "V_fluid_exact", "gap_min", "seed", "h_sphere", "h_bulk", "n_tetrahedra", "quality",
                "gmsh_version", "wall_time_s", "provenance"):
        assert key in rec
    assert rec["quality"]["min"] > 0.05


def _zick_homsy_fractions():
    import csv

    with open(DATA / "zick_homsy_simple_cubic.csv") as fh:
        return [float(row["c"]) for row in csv.DictReader(line for line in fh if not line.startswith("#"))]


@pytest.mark.verification
@pytest.mark.parametrize("c", _zick_homsy_fractions())
def test_simple_cubic_cells_of_zick_homsy(tmp_path, c):
    """Every solid fraction of the Zick & Homsy table meshes, up to c = 0.45 where the sphere is
    0.05 a from the faces (gap to its image 0.10 a, refined)."""
    rec = build_mesh(S.lattice("sc", c), cli.DEFAULT_H_SPHERE, 0.5, tmp_path, "sc").record
    assert rec["phi_nominal"] == c
    assert rec["sphere_area_rel_error_max"] < 0.01
    lo, hi = _area_deficit_bounds(rec)
    assert lo <= rec["V_fluid_mesh"] - rec["V_fluid_exact"] <= hi
    assert all(m["max_triangle_distance"] < 1e-10 for m in rec["periodic_match"].values())
    if c == 0.45:
        assert rec["size_field"]["gap_refinements"] > 0 and rec["quality"]["min"] > 0.1


@pytest.mark.verification
def test_fluid_volume_error_falls_as_h_squared(tmp_path):
    """Inscribed polyhedral spheres miss a volume ~ h^2: the observed order between h = 0.2 and
    0.1 must be 2 within 0.3."""
    config = S.lattice("sc", 0.216)
    errors = []
    for h in (0.2, 0.1):
        rec = build_mesh(config, h, h * 2.5, tmp_path, f"h{h}").record
        errors.append(rec["V_fluid_mesh"] / rec["V_fluid_exact"] - 1.0)
    order = math.log(errors[0] / errors[1]) / math.log(2.0)
    assert errors[1] > 0
    assert order == pytest.approx(2.0, abs=0.3)


@pytest.mark.verification
def test_tube_mesh_groups_and_volume(tmp_path):
    rec = build_mesh(S.tube(0.5, 12), 0.25, 0.8, tmp_path, "tube").record
    assert {str(tags.INLET), str(tags.OUTLET), str(tags.TUBE_WALL)} <= set(rec["n_triangles"])
    assert rec["tube_radius"] == 2.0 and rec["tube_length"] == 12
    # the tube wall is a polygon of chord h_wall = h_sphere R / a: V error below 1%
    assert abs(rec["V_fluid_rel_error"]) < 0.01
    assert rec["sphere_area_rel_error_max"] < 0.015


@pytest.mark.verification
@pytest.mark.parametrize("seed", [3, 4])
def test_random_periodic_array_meshes(tmp_path, seed):
    """phi = 0.2 with 24 spheres (the 5-seed, 100+-sphere sweep is in benchmarks/bench_meshes.py).

    Every bound holds for any placement: the sphere-area error is set by h_sphere on each sphere
    alone (measured 7.98e-3 to 8.14e-3 over seeds 0-4 with 24 and 100 spheres, benchmarks/meshes.md),
    the fluid-volume excess is bracketed by that area deficit, and the periodic match is exact."""
    config = S.random_periodic(0.2, 24, seed=seed)
    rec = build_mesh(config, cli.DEFAULT_H_SPHERE, 0.8, tmp_path, f"r{seed}").record
    assert len(rec["sphere_area_mesh"]) == 24
    assert rec["sphere_area_rel_error_max"] < 0.01
    lo, hi = _area_deficit_bounds(rec)
    assert lo <= rec["V_fluid_mesh"] - rec["V_fluid_exact"] <= hi
    for match in rec["periodic_match"].values():
        assert match["nodes_min"] == match["nodes_max"] and match["max_distance"] < 1e-10
        assert match["triangles_min"] == match["triangles_max"] and match["max_triangle_distance"] < 1e-10
    assert sum(map(len, rec["images"])) > 0
    assert rec["seed"] == seed and rec["gap_min"] == 0.05


@pytest.mark.verification
def test_dolfinx_reads_the_mesh_with_its_tags(sc_mesh):
    pytest.importorskip("dolfinx")
    import dolfinx
    import ufl
    from mpi4py import MPI

    from meshes.dolfinx_io import read_dolfinx_mesh

    mesh, cell_tags, facet_tags = read_dolfinx_mesh(sc_mesh.msh_path, MPI.COMM_WORLD)
    rec = sc_mesh.record
    assert mesh.topology.index_map(3).size_global == rec["n_tetrahedra"]
    assert set(np.unique(facet_tags.values)) == {tags.X_MIN, tags.X_MAX, tags.Y_MIN, tags.Y_MAX, tags.Z_MIN,
                                                 tags.Z_MAX, tags.SPHERE_BASE}
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=facet_tags)
    one = dolfinx.fem.Constant(mesh, 1.0)
    area = dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * ds(tags.SPHERE_BASE)))
    volume = dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * ufl.dx(domain=mesh)))
    assert area == pytest.approx(rec["sphere_area_mesh"][0], rel=1e-12)
    assert volume == pytest.approx(rec["V_fluid_mesh"], rel=1e-12)
    # P2 dofs (vertices and mid-edge nodes) on opposite faces coincide after the translation
    from scipy.spatial import cKDTree

    V = dolfinx.fem.FunctionSpace(mesh, ("Lagrange", 2))
    x = V.tabulate_dof_coordinates()
    side = rec["box_max"][0] - rec["box_min"][0]
    for k, (t_min, t_max) in enumerate(tags.PERIODIC_PAIRS.values()):
        lo, hi = (x[dolfinx.fem.locate_dofs_topological(V, 2, facet_tags.find(t))] for t in (t_min, t_max))
        shifted = lo + side * np.eye(3)[k]
        assert len(lo) == len(hi) > 0
        assert cKDTree(hi).query(shifted)[0].max() < 1e-10


@pytest.mark.verification
@pytest.mark.mpi
def test_dolfinx_reads_the_mesh_under_mpirun(sc_mesh):
    script = (
        "import sys, dolfinx, ufl\n"
        "from mpi4py import MPI\n"
        "from meshes.dolfinx_io import read_dolfinx_mesh\n"
        "m, c, f = read_dolfinx_mesh(sys.argv[1], MPI.COMM_WORLD)\n"
        "one = dolfinx.fem.Constant(m, 1.0)\n"
        "v = MPI.COMM_WORLD.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * ufl.dx(domain=m))))\n"
        "owned = MPI.COMM_WORLD.gather(m.topology.index_map(3).size_local)\n"
        "if MPI.COMM_WORLD.rank == 0:\n"
        "    print('result', repr(v), *owned)\n")
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMP_NUM_THREADS="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    out = subprocess.run(["mpirun", "-n", "2", sys.executable, "-c", script, str(sc_mesh.msh_path)],
                         capture_output=True, text=True, timeout=180, env=env, cwd=REPO)
    assert out.returncode == 0, out.stderr[-2000:]
    result = [line.split()[1:] for line in out.stdout.splitlines() if line.startswith("result")][0]
    assert float(result[0]) == pytest.approx(sc_mesh.record["V_fluid_mesh"], rel=1e-12)
    owned = [int(n) for n in result[1:]]
    assert len(owned) == 2 and min(owned) > 0 and sum(owned) == sc_mesh.record["n_tetrahedra"]


# ---------------------------------------------------------------------------- bad input and the CLI

@pytest.mark.unit
@pytest.mark.parametrize("h_sphere, h_bulk, match", [(0.0, 0.5, "h_sphere"), (1.5, 2.0, "h_sphere"),
                                                     (0.3, 0.2, "h_bulk")])
def test_bad_sizes_name_the_parameter(tmp_path, h_sphere, h_bulk, match):
    with pytest.raises(MeshingError, match=match):
        build_mesh(S.lattice("sc", 0.1), h_sphere, h_bulk, tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.unit
def test_gmsh_failure_leaves_nothing(tmp_path, monkeypatch):
    import gmsh

    def fail(dim=3):
        raise Exception("simulated meshing failure")

    monkeypatch.setattr(gmsh.model.mesh, "generate", fail)
    with pytest.raises(MeshingError, match="any surface algorithm.*simulated meshing failure"):
        build_mesh(S.lattice("sc", 0.1), 0.3, 0.6, tmp_path / "out", isolate=False)
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.unit
@pytest.mark.parametrize("argv, match", [
    (["lattice", "--kind", "sc", "--phi", "0.6"], "phi must be in"),
    (["random", "--phi", "0.36", "--ns", "40", "--seed", "1"], "fewer spheres"),
    (["tube", "--a-over-R", "0.5", "--length", "20", "--h-bulk", "0.1"], "h_bulk"),
])
def test_cli_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, argv, match):
    out = tmp_path / "case"
    assert cli.main(argv + ["-o", str(out)]) == 2
    assert match in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.unit
def test_cli_writes_mesh_and_record(tmp_path, capsys):
    out = tmp_path / "case"
    assert cli.main(["lattice", "--kind", "sc", "--phi", "0.1", "--h-sphere", "0.3", "--h-bulk", "0.6",
                     "-o", str(out), "--name", "cell"]) == 0
    rec = json.loads((out / "cell.json").read_text())
    assert (out / "cell.msh").is_file() and rec["kind"] == "simple_cubic" and rec["h_sphere"] == 0.3
    assert sorted(p.name for p in out.iterdir()) == ["cell.json", "cell.msh"]


@pytest.mark.verification
@pytest.mark.parametrize("kind, phi", [("bcc", 0.3), ("fcc", 0.4)])
def test_bcc_fcc_cells_with_spheres_cut_by_the_faces(tmp_path, kind, phi):
    rec = build_mesh(S.lattice(kind, phi), cli.DEFAULT_H_SPHERE, 0.5, tmp_path, kind).record
    assert len(rec["images"][0]) == 7  # the corner sphere is cut into octants
    assert rec["sphere_area_rel_error_max"] < 0.01
    lo, hi = _area_deficit_bounds(rec)
    assert lo <= rec["V_fluid_mesh"] - rec["V_fluid_exact"] <= hi
    assert all(m["max_distance"] < 1e-10 and m["nodes_min"] == m["nodes_max"] for m in rec["periodic_match"].values())


@pytest.mark.verification
def test_short_duct_mesh(tmp_path):
    """The seed's duct, shortened (L = 12a, TL = 24a): inlet/outlet, periodic lateral faces only."""
    config = S.duct(0.1, seed=1, L=12, TL=24)
    rec = build_mesh(config, 0.25, 1.0, tmp_path, "duct").record
    present = set(rec["n_triangles"]) - {"spheres"}
    assert present == {str(t) for t in (tags.INLET, tags.OUTLET, tags.Y_MIN, tags.Y_MAX, tags.Z_MIN, tags.Z_MAX)}
    assert sorted(rec["periodic_match"]) == ["y", "z"]
    assert all(m["max_distance"] < 1e-10 and m["nodes_min"] == m["nodes_max"] for m in rec["periodic_match"].values())
    assert rec["section"] == [6.0, 18.0] and len(rec["sphere_tags"]) == config.ns
    lo, hi = _area_deficit_bounds(rec)
    assert lo <= rec["V_fluid_mesh"] - rec["V_fluid_exact"] <= hi


@pytest.mark.unit
def test_cli_meshes_a_user_csv(tmp_path, capsys):
    src = tmp_path / "two.csv"
    src.write_text("# two spheres, one across the x faces\nx,y,z,r\n0.5,3,3,1\n3.5,3.2,2.9,1\n")
    assert cli.main(["csv", str(src), "--box-min", "0", "0", "0", "--box-max", "6", "6", "6", "--h-sphere", "0.3",
                     "--h-bulk", "0.8", "-o", str(tmp_path / "case")]) == 0
    rec = json.loads((tmp_path / "case" / "user.json").read_text())
    assert rec["kind"] == "user" and rec["images"][0] == [[6.0, 0.0, 0.0]] and rec["images"][1] == []
    assert rec["periodic_match"]["x"]["max_distance"] < 1e-10
    assert cli.main(["csv", str(src), "--box-min", "0", "0", "0", "--box-max", "4", "6", "6",
                     "-o", str(tmp_path / "bad")]) == 2
    assert "overlap" in capsys.readouterr().err and not (tmp_path / "bad").exists()


@pytest.mark.unit
def test_cli_geometry_only_writes_the_configuration(tmp_path):
    out = tmp_path / "case"
    assert cli.main(["duct", "--phi", "0.1", "--seed", "2", "--L", "12", "--TL", "24", "--exclude-wall",
                     "--geometry-only", "-o", str(out)]) == 0
    rec = json.loads((out / "duct.json").read_text())
    assert [p.name for p in out.iterdir()] == ["duct.json"]
    assert rec["exclude_wall"] is True and rec["seed"] == 2 and len(rec["centres"]) == rec["ns"] == 18
    assert rec["provenance"]["stage"] == "meshes"


@pytest.mark.verification
def test_a_sphere_cap_left_flat_is_caught(tmp_path, monkeypatch):
    """With the sphere poles left on the z axis (no _pole_axis), gmsh 4.8's Frontal-Delaunay leaves
    the cap of sphere 89 of this array (cut by the y faces) as a flat disk of boundary nodes,
    silently. The surface check must catch it; with no other algorithm left, build_mesh fails
    without output."""
    import gmsh

    from meshes import mesher

    if not gmsh.__version__.startswith("4.8"):
        pytest.skip("the flat cap is a gmsh 4.8 behaviour")
    monkeypatch.setattr(mesher, "_pole_axis", lambda *args: np.array([0.0, 0.0, 1.0]))
    monkeypatch.setattr(mesher, "SURFACE_ALGORITHMS", {6: "Frontal-Delaunay"})
    with pytest.raises(MeshingError, match=r"sphere\(s\) \[89\] came out flat"):
        build_mesh(S.random_periodic(0.2, 100, seed=0), 0.2, 0.8, tmp_path / "out", isolate=False)
    assert not (tmp_path / "out").exists()


@pytest.mark.unit
def test_an_aborting_gmsh_becomes_a_meshing_error(tmp_path, monkeypatch):
    """gmsh 4.8 can abort the process (a C++ exception nobody catches); each attempt runs in a
    child, so the caller gets a MeshingError naming the exit status and nothing is written."""
    from meshes import mesher

    monkeypatch.setattr(mesher, "_CHILD_COMMAND", [sys.executable, "-c", "import os; print('Error   : boom', flush=True); os.abort()"])
    with pytest.raises(MeshingError, match=r"aborted the meshing process \(exit status -6\): Error   : boom"):
        build_mesh(S.lattice("sc", 0.1), 0.3, 0.6, tmp_path / "out")
    assert not (tmp_path / "out").exists()
