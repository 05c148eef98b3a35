"""Sweeps as Slurm job arrays (fem_dns.slurm), without Slurm: each array task's command line is
read from the generated script and run with SLURM_ARRAY_TASK_ID set, then the gather job's; the
table must be the one a plain ``fem-dns sweep`` of the same cases writes, number for number. A
task killed in the middle of its Wi path resumes, when run again, to the uninterrupted result.
Bad input is refused before anything is written (exit code 2, the option or key named).
"""
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fem_dns.case import load_case
from fem_dns.cli import main
from fem_dns.slurm import MARGIN, RESOURCES, plan_tasks

REPO = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, OMP_NUM_THREADS="1")
QUIET = {"stdout": subprocess.PIPE, "stderr": subprocess.PIPE, "text": True}

# simple cubic cells at two phi: two configurations, i.e. two array tasks
NEWTONIAN = """[case]
name = "sc"
[mesh]
h_sphere = 0.3
h_bulk = 0.6
out_dir = "meshes"
[mesh.configuration]
kind = "simple_cubic"
phi = 0.2
[drive]
U = 1.0
[output]
dir = "{out}"
table_csv = "{out}/table.csv"
[sweep]
"mesh.configuration.phi" = [0.1, 0.2]
"""
# one configuration's Wi path, 0.5 then 1 (the toy mesh: a few seconds a Wi)
OLDROYD_B = """[case]
name = "ob"
[mesh]
h_sphere = 0.6
h_bulk = 1.2
out_dir = "meshes"
[mesh.configuration]
kind = "simple_cubic"
phi = 0.2
[fluid]
model = "oldroyd_b"
beta = 0.5
Wi = 0.5
[drive]
U = 1.0
[oldroyd_b]
wi_path = [0.5]
[output]
dir = "{out}"
table_csv = "{out}/table.csv"
[sweep]
"fluid.Wi" = [0.5, 1.0]
"""


def _case_file(tmp, text, out, name="case.toml"):
    path = tmp / name
    path.write_text(text.format(out=out))
    return path


def _slurm(case, out, *extra):
    return main(["slurm", str(case), "--partition", "debug", "--time", "00:30:00", "--out", str(out), *extra])


def _command(script: Path) -> list[str]:
    """The command a job script runs, without its launcher (``srun --opt=...``): what each rank
    of the array task runs."""
    line = [line for line in script.read_text().splitlines() if line and not line.startswith("#")][-1]
    words = shlex.split(line)
    return words[words.index(sys.executable):]


def _task_commands(out: Path):
    manifest = json.loads((out / "manifest.json").read_text())
    for array in manifest["arrays"]:
        command = _command(out / f"array_{array['index']}.sbatch")
        for index in array["tasks"]:
            yield index, command


def _records(out: Path) -> dict:
    return {p.name: json.loads(p.read_text()) for p in sorted(out.glob("*.json"))}


@pytest.mark.unit
def test_seed_grid_is_one_command_of_150_systems_per_mesh(capsys, tmp_path):
    """The shipped grid: 5 phi x 5 seeds x (Newtonian + 5 Wi) = 150 cases per h_sphere, one task
    per configuration and model (the five Wi in one task), each request from RESOURCES."""
    cases = [load_case(REPO / "fem_dns" / "cases" / f"seed_grid_h{h}.toml") for h in ("022", "016")]
    tasks, expanded = plan_tasks(cases, ranks=32)
    assert len(expanded) == 300 and len(tasks) == 100
    assert sorted(len(t["cases"]) for t in tasks) == [1] * 50 + [5] * 50
    for task in tasks:
        names = task["cases"]
        Wi = [next(c for c in expanded if c["case"]["name"] == n)["fluid"]["Wi"] for n in names]
        assert Wi == sorted(Wi)
        if task["class"][0] == "oldroyd_b":
            assert len(set(task["checkpoints"])) == 1  # one continuation 0.25, 0.5, 1, 2, 3, 4
            assert task["solves"] == 6
    # the seed's box at phi 0.2 and h 0.22 against NOTES.md session 5's arithmetic (36 vertices
    # per a^3 of box x 36 unknowns a vertex x 2571 a^3 = 3.3M; ~45-50 GB at ~15 kB an unknown)
    phi02 = [t for t in tasks if t["class"] == ["oldroyd_b", 0.22, 0.44] and "phi=0.2_" in t["cases"][0]]
    assert len(phi02) == 5
    for task in phi02:
        assert task["unknowns"] == pytest.approx(36 * 36 * 2571, rel=0.03)
        assert task["memory_bytes"] == pytest.approx(
            task["unknowns"] * RESOURCES["oldroyd_b"].bytes_per_unknown + 32 * RESOURCES["oldroyd_b"].bytes_per_rank)
    out = tmp_path / "grid"
    assert main(["slurm", *(str(REPO / "fem_dns" / "cases" / f"seed_grid_h{h}.toml") for h in ("022", "016")),
                 "--partition", "p", "--time", "2-00:00:00", "--ranks", "32", "--nodes", "2",
                 "--mem-per-node", "256", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "total: 100 tasks, 300 cases" in printed and "core-hours" in printed
    scripts = sorted(p.name for p in out.glob("array_*.sbatch"))
    assert scripts == [f"array_{k}.sbatch" for k in range(4)]
    text = (out / "array_3.sbatch").read_text()
    assert "#SBATCH --array=75-99" in text and "#SBATCH --nodes=2" in text and "--ntasks=32" in text
    assert "sbatch --parsable --dependency=afterany$deps gather.sbatch" in (out / "submit.sh").read_text()


@pytest.mark.unit
def test_wi_paths_that_do_not_chain_keep_one_checkpoint_per_case(tmp_path, capsys):
    """Wi = 1.5 is not on the default path of Wi = 2 (0.25, 0.5, 1, 2): continuing 1.5 -> 2 would
    converge along another path than fem-dns sweep's, so each case keeps its own checkpoint,
    and the summary says so."""
    text = OLDROYD_B.replace("wi_path = [0.5]\n", "").replace('[0.5, 1.0]', '[1.5, 2.0]')
    case = _case_file(tmp_path, text, tmp_path / "out")
    tasks, _ = plan_tasks([load_case(case)])
    assert len(tasks) == 1 and len(set(tasks[0]["checkpoints"])) == 2
    assert tasks[0]["solves"] == 4 + 4  # 0.25 0.5 1 1.5 and 0.25 0.5 1 2
    assert _slurm(case, tmp_path / "slurm") == 0
    assert "note: in 1 task(s) a case's Wi path does not pass through" in capsys.readouterr().out


@pytest.mark.unit
@pytest.mark.parametrize("args, match", [
    (["--time", "00:30:00"], "--partition is required"),
    (["--partition", "debug"], "--time is required"),
    (["--partition", "debug", "--time", "30 min"], r"--time must be \[D-\]HH:MM:SS"),
    (["--partition", "debug", "--time", "00:30:00", "--nodes", "2"], r"--nodes must be in \[1, --ranks = 1\]"),
    (["--partition", "debug", "--time", "00:30:00", "--time-margin", "0.5"], r"--time-margin must be >= 1"),
    (["--partition", "debug", "--time", "00:30:00", "--mem-per-node", "0.1"],
     r"--mem-per-node = 0.1 GB is too small for ob__Wi=0.5 \(task 0\): estimated [\d,]+ unknowns"),
])
def test_bad_slurm_options_are_refused_before_anything_is_written(tmp_path, capsys, args, match):
    case = _case_file(tmp_path, OLDROYD_B, tmp_path / "out")
    out = tmp_path / "slurm"
    assert main(["slurm", str(case), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ")
    assert re.search(match, err), err
    assert not out.exists()


@pytest.mark.unit
def test_a_time_limit_shorter_than_one_wi_step_is_refused(tmp_path, capsys):
    grid = REPO / "fem_dns" / "cases" / "seed_grid_h016.toml"
    out = tmp_path / "slurm"
    assert main(["slurm", str(grid), "--partition", "p", "--time", "00:05:00", "--out", str(out)]) == 2
    assert "--time = 00:05:00 is shorter than the start and one solve" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.unit
def test_another_sweep_under_the_same_out_is_refused(tmp_path, capsys):
    case = _case_file(tmp_path, OLDROYD_B, tmp_path / "out")
    out = tmp_path / "slurm"
    assert _slurm(case, out) == 0
    assert _slurm(case, out, "--ranks", "2") == 0  # same cases, other resources: rewritten
    manifest = (out / "manifest.json").read_bytes()
    changed = _case_file(tmp_path, OLDROYD_B.replace("h_bulk = 1.2", "h_bulk = 1.0"), tmp_path / "out")
    capsys.readouterr()
    assert _slurm(changed, out) == 2
    assert "holds the manifest of another sweep" in capsys.readouterr().err
    assert (out / "manifest.json").read_bytes() == manifest


@pytest.mark.unit
def test_a_task_that_is_not_one_mpi_job_or_not_in_the_manifest_is_refused(tmp_path, capsys, monkeypatch):
    case = _case_file(tmp_path, OLDROYD_B, tmp_path / "out")
    assert _slurm(case, tmp_path / "slurm") == 0
    manifest = str(tmp_path / "slurm" / "manifest.json")
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "1")
    capsys.readouterr()
    assert main(["task", manifest]) == 2
    assert "task index 1 is not in [0, 0] of this manifest" in capsys.readouterr().err
    monkeypatch.setenv("SLURM_ARRAY_TASK_ID", "0")
    monkeypatch.setenv("SLURM_STEP_NUM_TASKS", "2")  # srun started 2 processes, each its own MPI job
    assert main(["task", manifest]) == 2
    assert "srun started 2 processes that are not one MPI job" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.verification
def test_array_tasks_and_gather_give_the_plain_sweeps_table(tmp_path, capsys):
    """Two Newtonian configurations: the array tasks (their command from the script, with
    SLURM_ARRAY_TASK_ID) and the gather job write the table fem-dns sweep writes; a changed case
    under the same names is refused and overwrites nothing; a missing record stops the gather."""
    pytest.importorskip("dolfinx")
    case = _case_file(tmp_path, NEWTONIAN, tmp_path / "array")
    out = tmp_path / "slurm"
    assert _slurm(case, out) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert [len(t["cases"]) for t in manifest["tasks"]] == [1, 1]
    for index, command in _task_commands(out):
        proc = subprocess.run(command, cwd=REPO, env=dict(ENV, SLURM_ARRAY_TASK_ID=str(index)), **QUIET)
        assert proc.returncode == 0, proc.stderr[-2000:]
    gather = _command(out / "gather.sbatch")
    proc = subprocess.run(gather, cwd=REPO, env=ENV, **QUIET)
    assert proc.returncode == 0, proc.stderr[-2000:]
    plain = _case_file(tmp_path, NEWTONIAN, tmp_path / "plain", "plain.toml")
    assert main(["sweep", str(plain), "--quiet"]) == 0
    table = (tmp_path / "array" / "table.csv").read_text()
    assert table == (tmp_path / "plain" / "table.csv").read_text()
    assert len(table.strip().splitlines()) == 4  # comment, header, phi 0.1 and 0.2
    array, sweep = _records(tmp_path / "array"), _records(tmp_path / "plain")
    assert sorted(array) == sorted(sweep) and len(array) == 2
    for name in array:
        assert array[name]["result"]["F"] == sweep[name]["result"]["F"]
        # the request covers the mesh that was built (estimated before meshing); at phi 0.2, the
        # phi of the measured densities, the estimate is close (more bulk fluid at phi 0.1 meshed
        # at h_bulk: 2.2x fewer unknowns than the estimate, an upper bound)
        task = next(t for t in manifest["tasks"] if t["cases"] == [name[:-5]])
        built = array[name]["solver"]["global_size"]
        assert built < task["unknowns"] * MARGIN
        if "phi=0.2" in name:
            assert task["unknowns"] < 1.5 * built

    # the same sweep with a changed table under the same names: refused, nothing overwritten
    before = {p: p.read_bytes() for p in (tmp_path / "plain").iterdir() if p.is_file()}
    changed = _case_file(tmp_path, NEWTONIAN.replace("h_bulk = 0.6", "h_bulk = 0.5"), tmp_path / "plain", "plain.toml")
    capsys.readouterr()
    assert main(["sweep", str(changed), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "sc__phi=0.1: " in err and "mesh.h_bulk: 0.6 -> 0.5" in err
    assert {p: p.read_bytes() for p in (tmp_path / "plain").iterdir() if p.is_file()} == before
    assert _slurm(changed, tmp_path / "slurm2") == 2
    assert "holds a different case" in capsys.readouterr().err and not (tmp_path / "slurm2").exists()

    # a task that never finished: the gather names it and writes no table
    (tmp_path / "array" / "sc__phi=0.2.json").unlink()
    (tmp_path / "array" / "table.csv").unlink()
    proc = subprocess.run(gather, cwd=REPO, env=ENV, **QUIET)
    assert proc.returncode == 1 and "in tasks 1:" in proc.stderr
    assert not (tmp_path / "array" / "table.csv").exists()


@pytest.mark.verification
@pytest.mark.long
def test_a_killed_task_resumes_to_the_uninterrupted_result(tmp_path):
    """One Oldroyd-B configuration, Wi 0.5 then 1 in one task. Killed (SIGKILL, as Slurm does
    after a time limit's grace) during Wi = 1, the task run again keeps Wi = 0.5, continues from
    its checkpoint and gives what the uninterrupted fem-dns sweep gives."""
    pytest.importorskip("dolfinx")
    plain = _case_file(tmp_path, OLDROYD_B, tmp_path / "plain", "plain.toml")
    assert main(["sweep", str(plain), "--quiet"]) == 0
    case = _case_file(tmp_path, OLDROYD_B, tmp_path / "array")
    out = tmp_path / "slurm"
    assert _slurm(case, out) == 0
    [(index, command)] = list(_task_commands(out))
    env = dict(ENV, SLURM_ARRAY_TASK_ID=str(index))
    first = tmp_path / "array" / "ob__Wi=0.5.json"
    proc = subprocess.Popen(command, cwd=REPO, env=env, **QUIET)
    deadline = time.monotonic() + 600
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)  # inside the Wi = 1 solve (seconds on this mesh)
    proc.send_signal(signal.SIGKILL)
    proc.communicate()
    assert first.exists() and not (tmp_path / "array" / "ob__Wi=1.0.json").exists()
    again = subprocess.run(command, cwd=REPO, env=env, **QUIET)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "ob__Wi=0.5] done in an earlier run" in again.stdout
    assert "resumed from checkpoint at Wi = 0.5" in again.stdout
    assert subprocess.run(_command(out / "gather.sbatch"), cwd=REPO, env=ENV,
                          **QUIET).returncode == 0
    array, sweep = _records(tmp_path / "array"), _records(tmp_path / "plain")
    assert sorted(array) == ["ob__Wi=0.5.json", "ob__Wi=1.0.json"] == sorted(sweep)
    for name in array:
        assert array[name]["result"]["F"] == pytest.approx(sweep[name]["result"]["F"], rel=1e-10, abs=0)
        assert array[name]["result"]["G"] == pytest.approx(sweep[name]["result"]["G"], rel=1e-10, abs=0)
    assert (tmp_path / "array" / "table.csv").read_text() == (tmp_path / "plain" / "table.csv").read_text()
