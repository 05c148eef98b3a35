"""drag-closure CLI and the demo: exit codes, messages, outputs; closure never imports dolfinx."""
import json
import subprocess
import sys

import pytest

from closure import cli, demo


def _tables(reference_dir):
    return ["--table", str(reference_dir / "seed_table1_newtonian.csv"),
            "--table", str(reference_dir / "seed_table2_oldroydb.csv"), "--exclude", "wall_region=included"]


@pytest.mark.unit
@pytest.mark.parametrize("command", ["fit", "export", "plot", "evaluate"])
def test_help_explains_options_with_units(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main([command, "--help"])
    assert exit_.value.code == 0
    text = capsys.readouterr().out
    assert "--law" in text and ("lambda U / a" in text or "std_err" in text or "eta_s/eta_0" in text)


@pytest.mark.unit
def test_fit_prints_table_and_writes_record(reference_dir, tmp_path, capsys):
    out = tmp_path / "fit.json"
    assert cli.main(["fit", *_tables(reference_dir), "--richer", "seed_eq15_cross", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "k1 = 60.66" in text and "30 points" in text and "Wi trend" in text
    record = json.loads(out.read_text())
    assert record["fit"]["law"] == "seed_eq15" and len(record["fit"]["residuals"]) == 30
    assert record["provenance"]["solver"].startswith("scipy")

    grid, closure = tmp_path / "g.csv", tmp_path / "c.json"
    assert cli.main(["export", "--from-fit", str(out), "--csv", str(grid), "--json", str(closure)]) == 0
    assert json.loads(closure.read_text())["coefficients"] == record["fit"]["coefficients"]


@pytest.mark.unit
@pytest.mark.parametrize("argv, message", [
    (["evaluate", "--phi", "0.7"], "phi"), (["evaluate", "--phi", "0.1", "--Wi", "-1"], "Wi"),
    (["evaluate", "--phi", "0.1", "--beta", "0"], "beta"), (["evaluate", "--phi", "0.25"], "validity range"),
    (["evaluate", "--phi", "nan"], "phi"), (["export", "--phi", "0.1:0.3:3", "--csv", "{t}/g.csv", "--json", "{t}/c.json"],
                                            "validity range"),
    (["export", "--coefficients", "k1", "--csv", "{t}/g.csv", "--json", "{t}/c.json"], "NAME=NUMBER")])
def test_bad_input_exits_2_with_message_and_writes_nothing(argv, message, tmp_path, capsys):
    assert cli.main([a.format(t=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.unit
def test_evaluate_reports_out_of_range_count(capsys):
    assert cli.main(["evaluate", "--phi", "0.1", "0.3", "--Wi", "2", "--out-of-range", "clamp"]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines()[0] == "phi,Wi,F" and len(captured.out.splitlines()) == 3
    assert "1 of 2 evaluation(s) outside" in captured.err


@pytest.mark.unit
def test_demo_writes_every_output(tmp_path, capsys):
    outputs = demo.run(tmp_path)
    text = capsys.readouterr().out
    assert "seed_eq15_cross" in text and "R^2" in text and str(tmp_path / "closure.json") in text
    for path in outputs.values():
        assert path.is_file() and path.stat().st_size > 0
    assert (tmp_path / "fig5_oldroyd_b.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.unit
def test_closure_and_dpm_import_no_earlier_stage():
    # data flows meshes -> fem_dns -> closure -> dpm: closure/ and dpm/ load every module of
    # theirs without gmsh, dolfinx or the meshing and DNS packages (shared helpers: vesuspend/)
    code = ("import sys, pkgutil, importlib, closure, dpm\n"
            "for pkg in (closure, dpm):\n"
            "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
            "        importlib.import_module(m.name)\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in "
            "('dolfinx', 'ufl', 'dolfinx_mpc', 'gmsh', 'meshes', 'fem_dns')))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


@pytest.mark.unit
def test_dpm_import_path_stays_light():
    # dpm/ imports load_closure; it must not drag in the fitting or plotting stacks
    code = ("import sys, closure.export; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'dolfinx') "
            "or m.startswith('scipy.optimize')))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"
