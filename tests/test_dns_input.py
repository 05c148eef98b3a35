"""Bad input to fem_dns: clear messages naming the parameter, exit code 2, no record written;
and the Eq. 7 standard error and the run CSV format (no dolfinx needed for most)."""
import json

import numpy as np
import pytest

from fem_dns.case import load_case, validate_case
from fem_dns.errors import DnsError
from fem_dns.records import aggregate, append_run_csv, read_run_csv, standard_error, RUN_COLUMNS


def _write(tmp_path, text, name="case.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD = '[case]\nname = "x"\n[mesh]\nfile = "m.msh"\n[drive]\nG = 1.0\n'


@pytest.mark.unit
def test_standard_error_is_eq7():
    F = [4.0, 4.4, 4.9, 4.2, 4.5]
    mean = np.mean(F)
    assert standard_error(F) == pytest.approx(np.sqrt(np.sum((np.array(F) - mean) ** 2) / (5 * 4)))
    assert standard_error(F) == pytest.approx(np.std(F, ddof=1) / np.sqrt(5))
    assert np.isnan(standard_error([4.0]))


@pytest.mark.unit
def test_aggregate_groups_by_phi_wi_beta():
    rows = [{"phi": 0.2001, "Wi": 0.0, "beta": 1.0, "F": 4.0}, {"phi": 0.1999, "Wi": 0.0, "beta": 1.0, "F": 5.0},
            {"phi": 0.1, "Wi": 0.0, "beta": 1.0, "F": 2.0}]
    table = aggregate(rows)
    assert [t["phi"] for t in table] == [0.1, 0.2]
    assert table[1]["F"] == 4.5 and table[1]["nc"] == 2
    assert table[1]["std_err"] == pytest.approx(0.5)
    assert table[1]["rel_std_err"] == pytest.approx(0.5 / 4.5)


@pytest.mark.unit
def test_run_csv_appends_and_refuses_foreign_file(tmp_path):
    path = tmp_path / "runs.csv"
    append_run_csv(path, {"case": "a", "F": 1.0})
    append_run_csv(path, {"case": "b", "F": 2.0})
    rows = read_run_csv(path)
    assert [r["case"] for r in rows] == ["a", "b"] and list(rows[0]) == list(RUN_COLUMNS)
    other = tmp_path / "other.csv"
    other.write_text("x,y\n1,2\n")
    with pytest.raises(DnsError, match="not a fem_dns run CSV of this version"):
        append_run_csv(other, {"case": "a"})


@pytest.mark.unit
def test_case_defaults_and_paths(tmp_path):
    case = load_case(_write(tmp_path, GOOD))
    assert case["fluid"] == {"model": "newtonian", "beta": 1.0, "Wi": 0.0}
    assert case["solver"]["method"] == "auto"
    assert case["mesh"]["file"] == str((tmp_path / "m.msh").resolve())


@pytest.mark.unit
def test_a_sweep_of_tables_varies_their_keys_together(tmp_path):
    from fem_dns.case import expand_sweep
    text = ('[case]\nname = "r"\n[mesh]\nh_sphere = 0.3\nh_bulk = 0.6\n[mesh.configuration]\n'
            'kind = "random_periodic"\nphi = 0.1\nns = 4\nseed = 1\n[drive]\nU = 1.0\n[sweep]\n'
            '"mesh.configuration" = [{phi = 0.04, ns = 2}, {phi = 0.2, ns = 8}]\n'
            '"mesh" = [{h_sphere = 0.2, h_bulk = 0.4}]\n')
    cases = expand_sweep(load_case(_write(tmp_path, text)))
    assert [c["case"]["name"] for c in cases] == ["r__h_bulk=0.4_h_sphere=0.2_ns=2_phi=0.04",
                                                  "r__h_bulk=0.4_h_sphere=0.2_ns=8_phi=0.2"]
    assert [c["mesh"]["configuration"] for c in cases] == [
        {"kind": "random_periodic", "phi": 0.04, "ns": 2, "seed": 1},
        {"kind": "random_periodic", "phi": 0.2, "ns": 8, "seed": 1}]
    assert all(c["mesh"]["h_sphere"] == 0.2 and c["mesh"]["h_bulk"] == 0.4 for c in cases)
    bad = load_case(_write(tmp_path, text.replace('"mesh" = [', '"mesh.h_sphere" = ['), "bad.toml"))
    with pytest.raises(DnsError, match=r"sweep.mesh.h_sphere holds tables, but mesh.h_sphere is not a table"):
        expand_sweep(bad)


@pytest.mark.unit
@pytest.mark.parametrize("text, message", [
    (GOOD + "[output]\nfeilds = true\n", r"unknown key\(s\) \['feilds'\] in \[output\]"),
    (GOOD + "[solvers]\nmethod = 'direct'\n", r"unknown table\(s\) \['solvers'\]"),
    ('[mesh]\nfile = "m.msh"\n', "missing value case.name"),
    ('[case]\nname = "x"\n[drive]\nG = 1.0\n', "exactly one of 'file'"),
    (GOOD + "[fluid]\nmodel = 'maxwell'\n", "fluid.model must be one of"),
    (GOOD + "[fluid]\nmodel = 'oldroyd_b'\nbeta = 1.5\nWi = 1.0\n", r"fluid.beta must be in \(0, 1\]"),
    (GOOD + "[fluid]\nWi = 1.0\n", "a newtonian fluid has Wi = 0"),
    (GOOD.replace("G = 1.0", "G = -1.0"), "drive.G must be > 0"),
    (GOOD + "[solver]\nmethod = 'cg'\n", "solver.method must be one of"),
    (GOOD + "[solver]\nrtol = 'small'\n", "solver.rtol must be of type float"),
    ('[case]\nname = "x"\n[mesh]\nh_sphere = 0.1\n[mesh.configuration]\nkind = "simple_cubic"\n',
     "mesh.h_bulk must be > 0"),
    ("[case\nname = 1", "not valid TOML"),
])
def test_bad_case_files_name_the_parameter(tmp_path, text, message):
    path = _write(tmp_path, text)
    if "solver" in message:
        from fem_dns.linear_solvers import LinearSolverSettings
        with pytest.raises(DnsError, match=message):
            LinearSolverSettings(**load_case(path)["solver"])
        return
    with pytest.raises(DnsError, match=message):
        load_case(path)


@pytest.mark.unit
def test_sweep_expands_and_rejects_unknown_tables(tmp_path):
    from fem_dns.case import expand_sweep
    case = load_case(_write(tmp_path, GOOD + '[sweep]\n"drive.G" = [1.0, 2.0]\n'))
    cases = expand_sweep(case)
    assert [c["drive"]["G"] for c in cases] == [1.0, 2.0]
    assert cases[1]["case"]["name"] == "x__G=2.0"
    bad = load_case(_write(tmp_path, GOOD + '[sweep]\n"nothere.G" = [1.0]\n', "bad.toml"))
    with pytest.raises(DnsError, match="names no table"):
        expand_sweep(bad)


@pytest.mark.verification
def test_cli_bad_input_exit_code_and_no_record(tmp_path, capsys):
    """Missing mesh file; a mesh without the sphere's physical group; phi inconsistent with the
    mesh: 'error: ...', exit 2, nothing written."""
    pytest.importorskip("dolfinx")
    from fem_dns.cli import main
    from meshes import build_mesh
    from meshes.spheres import lattice

    out = tmp_path / "out"
    missing = _write(tmp_path, f'[case]\nname = "m"\n[mesh]\nfile = "nope.msh"\n[drive]\nG = 1.0\n'
                               f'[output]\ndir = "{out}"\n', "missing.toml")
    assert main(["run", str(missing)]) == 2
    assert "mesh file" in capsys.readouterr().err

    mesh = build_mesh(lattice("simple_cubic", 0.216), 0.3, 0.6, tmp_path / "meshes", name="sc")
    meta = json.loads(mesh.json_path.read_text())
    meta["sphere_tags"] = [101]   # a sphere surface the mesh does not have
    mesh.json_path.write_text(json.dumps(meta))
    no_group = _write(tmp_path, f'[case]\nname = "g"\n[mesh]\nfile = "{mesh.msh_path}"\n[drive]\nG = 1.0\n'
                                f'[output]\ndir = "{out}"\n', "group.toml")
    assert main(["run", str(no_group)]) == 2
    assert "lacks the physical groups ['sphere surface 101']" in capsys.readouterr().err

    meta["sphere_tags"] = [100]
    mesh.json_path.write_text(json.dumps(meta))
    bad_phi = _write(tmp_path, f'[case]\nname = "p"\n[mesh]\nfile = "{mesh.msh_path}"\nphi = 0.3\n'
                               f'[drive]\nG = 1.0\n[output]\ndir = "{out}"\n', "phi.toml")
    assert main(["run", str(bad_phi)]) == 2
    assert "inconsistent with the mesh" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.verification
def test_diverged_solve_is_an_error(tmp_path):
    """A Krylov solve capped at 3 iterations must raise, not return a result."""
    pytest.importorskip("dolfinx")
    from fem_dns.errors import SolverDivergedError
    from fem_dns.runner import run_case
    from meshes import build_mesh
    from meshes.spheres import lattice

    mesh = build_mesh(lattice("simple_cubic", 0.216), 0.3, 0.6, tmp_path / "meshes", name="sc")
    raw = {"case": {"name": "div"}, "mesh": {"file": str(mesh.msh_path)}, "drive": {"G": 1.0},
           "solver": {"method": "krylov", "max_it": 3}, "output": {"dir": str(tmp_path / "out")}}
    with pytest.raises(SolverDivergedError, match="did not converge.*DIVERGED_MAX_IT"):
        run_case(validate_case(raw, "div", tmp_path), progress=lambda *a, **k: None)
    assert not (tmp_path / "out").exists()
