"""Sweeps as Slurm job arrays: one array task per configuration, a dependent job for the table.

    fem-dns slurm CASE.toml [...] --partition P --time HH:MM:SS [--ranks N] [--nodes M]
                  [--mem-per-node GB] [--account A] [--time-margin F] [--out DIR]
    fem-dns task MANIFEST [--index I]      one array task (I defaults to SLURM_ARRAY_TASK_ID)
    fem-dns gather MANIFEST                the closure tables (output.table_csv) from the records

A task is one configuration: the expanded cases of the sweeps that differ only in fluid.Wi, run
in one process in increasing Wi, so that each Oldroyd-B case continues from the previous one's
state through one shared continuation checkpoint (the Wi continuation is the expensive part).
When the cases' Wi paths do not chain (a later path does not pass through an earlier Wi), each
case keeps its own checkpoint, so every result is the one ``fem-dns sweep`` computes.

``fem-dns slurm`` writes, to ``--out``: ``manifest.json`` (every expanded case in full, the
tasks, the estimates, a digest of the case definitions), one ``array_<k>.sbatch`` per resource
class (tasks of one model and mesh size: an array requests one size for all its tasks),
``gather.sbatch`` and ``submit.sh``, which submits the arrays and the gather job with
``--dependency=afterany`` on them. Resubmitting (``bash submit.sh`` again) resumes: a case whose
record exists is kept, an Oldroyd-B case that was killed or ran out of time continues from its
last converged Wi. Nothing is computed when the scripts are written.

Each task's memory and time come from :data:`RESOURCES` (measured figures, each with its
source) and the unknowns estimated before meshing from the fluid volume of the configuration
and h_sphere (:func:`estimate_unknowns`).

Refused before anything is written (``DnsError``: exit code 2, the option named): no partition,
no or a malformed time limit, a task whose memory per node exceeds ``--mem-per-node`` (with the
estimate), a single solve (one Wi step) longer than the time limit, an ``--out`` that holds the
manifest of other case definitions, and records of other case definitions under the cases'
names (:func:`fem_dns.records.check_no_conflicting_records`).
"""
from __future__ import annotations

from dataclasses import dataclass
import functools
import hashlib
import json
import math
import os
from pathlib import Path
import re
import shlex
import sys

from fem_dns.case import build_configuration, expand_sweep, wi_path
from fem_dns.errors import DnsError
from fem_dns.records import check_no_conflicting_records, definition
from vesuspend.provenance import atomic_write_json, atomic_write_text

MANIFEST_VERSION = 1


@dataclass(frozen=True)
class ModelResources:
    """Measured cost of one model's DNS on this project's meshes (random arrays, h_bulk = 2
    h_sphere; one rank unless a figure says otherwise), the figures a Slurm request is computed from.

    unknowns_per_fluid_volume : ((h_sphere, unknowns per a^3 of fluid), ...), increasing h
    bytes_per_unknown : peak resident memory over unknowns, largest measured run (Oldroyd-B: on
        2 ranks, beyond the ranks' own part)
    seconds_per_unknown : wall time of one solve (Oldroyd-B: one Wi step of the continuation)
        over unknowns, one core
    unknowns_per_vertex : unknowns over mesh vertices (for the meshing time)
    bytes_per_rank : what each rank holds whatever the mesh (Python, dolfinx, PETSc, the
        compiled forms): added per rank on top of the unknowns, so that small meshes on many
        ranks are covered too (at millions of unknowns it is a few per cent)
    source : where the figures were measured
    """

    unknowns_per_fluid_volume: tuple
    bytes_per_unknown: float
    seconds_per_unknown: float
    unknowns_per_vertex: float
    bytes_per_rank: float
    source: str


# Fluid volume of the measured arrays, units a^3: ns spheres at phi in a cube, (1 - phi) V_box.
_V_FLUID_24 = 24 * 4 / 3 * math.pi / 0.2 * 0.8
_V_FLUID_4 = 4 * 4 / 3 * math.pi / 0.2 * 0.8

#: The one place of the measured figures. The Oldroyd-B bytes per unknown is the figure a memory
#: reduction (issue 18 part 1) changes: update ``bytes_per_unknown`` below and nothing else.
RESOURCES = {
    "newtonian": ModelResources(
        unknowns_per_fluid_volume=((0.15, 860264 / _V_FLUID_24), (0.2, 500734 / _V_FLUID_24),
                                   (0.3, 267958 / _V_FLUID_24), (0.4, 181621 / _V_FLUID_24)),
        bytes_per_unknown=5554 * 2**20 / 860264,        # 5554 MiB peak at 860k unknowns
        seconds_per_unknown=254.5 / 860264,             # 254.5 s run, 201 s of it the solve
        unknowns_per_vertex=30945 / 1479,               # make demo's simple cubic cell, h 0.15 / 0.4
        bytes_per_rank=200e6,                           # 213 MiB peak at 8k unknowns; +144-152 MiB a rank
        source="benchmarks/dns_stokes.md: random array phi 0.2, ns 24, h_sphere 0.15-0.4, "
               "MINRES + BoomerAMG, 1 rank (loaded 2-core VM); per rank: its simple cubic rows"),
    "oldroyd_b": ModelResources(
        unknowns_per_fluid_volume=((0.22, 106930 / _V_FLUID_4), (0.3, 65878 / _V_FLUID_4),
                                   (0.4, 47808 / _V_FLUID_4)),
        # on 2 ranks with the compact pattern (benchmarks/oldroyd_memory.md, "On N ranks"): peak
        # minus the ranks' RSS once the mesh is read, 7.92 kB at 66k unknowns to Wi 0.5 (7.91 at 48k),
        # + 400 B for the basis filled to 100 directions; one rank takes 6.1 kB, dolfinx_mpc's
        # pattern 20.5 kB on 2 ranks (the old 15.7 kB was one rank's, before issue 18)
        bytes_per_unknown=8300.0,
        seconds_per_unknown=1734 / 4 / 106930,          # 1734 s for the 4 Wi steps to Wi 2
        unknowns_per_vertex=36.0,                       # NOTES.md session 5
        bytes_per_rank=350e6,                           # 11.6k-unknown cell: 338 MiB on 1 rank, 685 on 2
        source="benchmarks/oldroyd_arrays.md, last section: random array phi 0.2, ns 4, "
               "h_sphere 0.22-0.4, fieldsplit FGMRES, 1 rank (NOTES.md session 5; the h 0.22 run "
               "shared the cores, so its time per unknown is an upper bound); memory: "
               "benchmarks/oldroyd_memory.md, the same array on 2 ranks, h_sphere 0.3-0.4; per "
               "rank: benchmarks/slurm_one_node.md, the toy cell on 1 and 2 ranks"),
}
#: Wall time on N ranks = one-rank time / (N x efficiency) (oldroyd_arrays.md: 2 ranks 1.69-1.75x;
#: more ranks were not measured here).
PARALLEL_EFFICIENCY = 0.85
#: Meshing (gmsh, serial on rank 0) per mesh vertex: benchmarks/meshes.md, 100 spheres at phi 0.2,
#: h_sphere 0.2, the slowest of five seeds (36.8 s, 79,007 nodes).
MESH_SECONDS_PER_VERTEX = 36.8 / 79007
#: Start-up allowance of a task: imports, reading the mesh, the form compiler's first JIT (about a
#: minute on this VM; not a measured per-unknown figure).
STARTUP_SECONDS = 120.0
#: Margin of a Slurm request over the estimate (the unknowns of a random mesh vary by ~10%).
MARGIN = 1.25


def _density(model: str, h_sphere: float) -> float:
    """Unknowns per a^3 of fluid at h_sphere: log-log interpolation between measured meshes; finer
    than the finest as h^-3 (refining the volume, an upper bound), coarser than the coarsest at
    the coarsest's density (an upper bound)."""
    points = RESOURCES[model].unknowns_per_fluid_volume
    (h0, n0), (h1, n1) = points[0], points[-1]
    if h_sphere <= h0:
        return n0 * (h0 / h_sphere) ** 3
    if h_sphere >= h1:
        return n1
    for (ha, na), (hb, nb) in zip(points, points[1:]):
        if ha <= h_sphere <= hb:
            t = math.log(h_sphere / ha) / math.log(hb / ha)
            return math.exp(math.log(na) + t * math.log(nb / na))
    raise AssertionError("unreachable: points increase in h")


def fluid_volume(case: dict) -> tuple[float, float]:
    """(fluid volume a^3, h_sphere) of a case's mesh, before meshing: from the configuration it
    would be built from (geometry only), or the JSON beside a given mesh file."""
    mesh = case["mesh"]
    if mesh["file"] is not None:
        meta_path = Path(mesh["file"]).with_suffix(".json")
        if not meta_path.is_file():
            raise DnsError(f"{case['case']['name']}: mesh.file {mesh['file']} has no .json beside it "
                           "(needed for the fluid volume and h_sphere)")
        meta = json.loads(meta_path.read_text())
        return float(meta["V_fluid_exact"]), float(meta["h_sphere"])
    return _configuration_fluid_volume(json.dumps(mesh["configuration"], sort_keys=True)), float(mesh["h_sphere"])


@functools.lru_cache(maxsize=None)
def _configuration_fluid_volume(spec: str) -> float:
    """Exact fluid volume of a configuration (a random one placed by its seed: ~0.5 s for 122
    spheres, so each is built once however many cases and meshes share it)."""
    return float(build_configuration(json.loads(spec)).V_fluid_exact)


def estimate_unknowns(case: dict) -> tuple[int, float]:
    """(unknowns, h_sphere) of a case's DNS before meshing: unknowns per a^3 of fluid at its
    h_sphere (:data:`RESOURCES`) times its fluid volume."""
    volume, h_sphere = fluid_volume(case)
    return int(math.ceil(_density(case["fluid"]["model"], h_sphere) * volume)), h_sphere


def _solves(cases: list[dict], shared: bool) -> int:
    """Solves a task runs: one per Newtonian case; one per Wi step of the Oldroyd-B continuation
    (the union of the paths if the cases share a checkpoint, else every path in full)."""
    if cases[0]["fluid"]["model"] != "oldroyd_b":
        return len(cases)
    if shared:
        return len({w for c in cases for w in wi_path(c)})
    return sum(len(wi_path(c)) for c in cases)


def _chained(cases: list[dict]) -> bool:
    """Whether each case's Wi path begins with the previous case's whole path (then one
    continuation through all of them converges at exactly the Wi each case alone would)."""
    paths = [wi_path(c) for c in cases]
    return all(b[:len(a)] == a for a, b in zip(paths, paths[1:]))


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _configuration_key(case: dict) -> dict:
    """A case's definition without what varies along one configuration's Wi path."""
    key = definition(case)
    key["case"] = {k: v for k, v in key["case"].items() if k != "name"}
    key["fluid"] = {k: v for k, v in key["fluid"].items() if k != "Wi"}
    return key


def plan_tasks(cases: list[dict], ranks: int = 1) -> tuple[list[dict], list[dict]]:
    """The array tasks of validated cases, and the cases with their sweeps expanded. A task is
    one configuration: its case names in increasing Wi, each case's checkpoint stem (None for
    Newtonian) and the estimates. Tasks are ordered by resource class (model, h_sphere, h_bulk)."""
    expanded = [c for case in cases for c in expand_sweep(case)]
    groups: dict[str, list[int]] = {}
    for i, c in enumerate(expanded):
        groups.setdefault(_digest(_configuration_key(c)), []).append(i)
    tasks = []
    for digest, indices in groups.items():
        indices.sort(key=lambda i: expanded[i]["fluid"]["Wi"])
        members = [expanded[i] for i in indices]
        if len({c["fluid"]["Wi"] for c in members}) < len(members):
            raise DnsError(f"{members[0]['case']['name']}: two cases of one configuration at the same "
                           "fluid.Wi (they differ in case.name only): drop one")
        model = members[0]["fluid"]["model"]
        shared = model == "oldroyd_b" and _chained(members)
        stem = str(Path(members[0]["output"]["dir"]) / "checkpoints" / digest[:16])
        if model != "oldroyd_b":
            checkpoints = [None] * len(members)
        elif shared:
            checkpoints = [stem] * len(members)
        else:
            checkpoints = [f"{stem}_Wi={c['fluid']['Wi']:g}" for c in members]
        unknowns, h_sphere = estimate_unknowns(members[0])
        res = RESOURCES[model]
        solves = _solves(members, shared)
        speedup = 1.0 if ranks == 1 else ranks * PARALLEL_EFFICIENCY
        solve_s = unknowns * res.seconds_per_unknown / speedup
        setup_s = STARTUP_SECONDS + unknowns / res.unknowns_per_vertex * MESH_SECONDS_PER_VERTEX
        tasks.append({
            "cases": [c["case"]["name"] for c in members], "case_indices": indices,
            "checkpoints": checkpoints, "chained": shared,
            "class": [model, h_sphere, members[0]["mesh"]["h_bulk"]],
            "unknowns": unknowns, "solves": solves, "solve_s": solve_s, "setup_s": setup_s,
            "time_s": setup_s + solves * solve_s,
            "memory_bytes": unknowns * res.bytes_per_unknown + ranks * res.bytes_per_rank})
    tasks.sort(key=lambda t: (t["class"][0], t["class"][1], str(t["class"][2])))
    for index, task in enumerate(tasks):
        task["index"] = index
    return tasks, expanded


_TIME = re.compile(r"^(?:(\d+)-)?(\d+):([0-5]\d):([0-5]\d)$")


def parse_time(text: str | None) -> int:
    """Seconds of a Slurm time limit given as [D-]HH:MM:SS.

    Raises
    ------
    DnsError
        No value or another format (the option --time is named).
    """
    if not text:
        raise DnsError("--time is required: the Slurm time limit of one array task, [D-]HH:MM:SS "
                       "(a task that runs out of it resumes when resubmitted)")
    match = _TIME.match(text)
    if not match:
        raise DnsError(f"--time must be [D-]HH:MM:SS (e.g. 12:00:00 or 2-00:00:00), got {text!r}")
    days, hours, minutes, seconds = (int(g) if g else 0 for g in match.groups())
    total = ((days * 24 + hours) * 60 + minutes) * 60 + seconds
    if total <= 0:
        raise DnsError(f"--time must be > 0, got {text!r}")
    return total


def format_time(seconds: float) -> str:
    """[D-]HH:MM:SS of a duration, rounded up to the minute."""
    minutes = max(1, math.ceil(seconds / 60))
    days, rest = divmod(minutes, 24 * 60)
    text = f"{rest // 60:02d}:{rest % 60:02d}:00"
    return f"{days}-{text}" if days else text


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.0f} min" if seconds < 5400 else f"{seconds / 3600:.3g} h"


def _gb(nbytes: float) -> str:
    return f"{nbytes / 1e9:.3g} GB"


#: How a task starts its ranks. Debian's Open MPI under Debian's slurm-wlm starts only through
#: PMIx (plain srun: "OMPI was not built with SLURM's PMI support"); "srun" leaves the MPI plugin
#: to the cluster's MpiDefault; mpirun inside the allocation works without Slurm PMI.
LAUNCHERS = {"srun-pmix": "srun --mpi=pmix --ntasks={ranks} --kill-on-bad-exit=1",
             "srun": "srun --ntasks={ranks} --kill-on-bad-exit=1",
             "mpirun": "mpirun -n {ranks}"}


@dataclass
class SlurmOptions:
    """What ``fem-dns slurm`` asks for; :meth:`check` names a bad option."""

    partition: str | None
    time: str | None
    ranks: int = 1
    nodes: int = 1
    mem_per_node_gb: float | None = None
    account: str | None = None
    launcher: str = "srun-pmix"
    time_margin: float = MARGIN

    def check(self) -> int:
        """Validate; return the time limit in seconds."""
        if not self.partition:
            raise DnsError("--partition is required: the Slurm partition the arrays are submitted to")
        limit = parse_time(self.time)
        if self.ranks < 1:
            raise DnsError(f"--ranks must be >= 1 (MPI ranks of one task), got {self.ranks}")
        if not 1 <= self.nodes <= self.ranks:
            raise DnsError(f"--nodes must be in [1, --ranks = {self.ranks}], got {self.nodes}")
        if self.mem_per_node_gb is not None and not self.mem_per_node_gb > 0:
            raise DnsError(f"--mem-per-node must be > 0 (GB), got {self.mem_per_node_gb}")
        if not self.time_margin >= 1:
            raise DnsError(f"--time-margin must be >= 1 (the time request over the estimate), got {self.time_margin}")
        if self.launcher not in LAUNCHERS:
            raise DnsError(f"--launcher must be one of {sorted(LAUNCHERS)}, got {self.launcher!r}")
        return limit


def plan_arrays(tasks: list[dict], options: SlurmOptions, limit_s: int) -> list[dict]:
    """One array per resource class: its task indices and its request (memory per node and time
    of its largest task, times :data:`MARGIN` and ``--time-margin``; the time capped at the limit).

    Raises
    ------
    DnsError
        A task that needs more memory per node than ``--mem-per-node``, or one solve (Wi step)
        longer than the time limit (it could never finish, whatever the resubmissions).
    """
    arrays = []
    for task in tasks:
        if arrays and arrays[-1]["class"] == task["class"]:
            arrays[-1]["tasks"].append(task)
        else:
            arrays.append({"class": task["class"], "tasks": [task]})
    for k, array in enumerate(arrays):
        worst = max(array["tasks"], key=lambda t: t["memory_bytes"])
        per_node = worst["memory_bytes"] * MARGIN / options.nodes
        cap, res = options.mem_per_node_gb, RESOURCES[worst["class"][0]]
        if cap is not None and per_node > cap * 1e9:
            raise DnsError(
                f"--mem-per-node = {cap:g} GB is too small for {worst['cases'][0]} (task {worst['index']}): "
                f"estimated {worst['unknowns']:,} unknowns x {res.bytes_per_unknown:.3g} B + {options.ranks} "
                f"rank(s) x {_gb(res.bytes_per_rank)} = {_gb(worst['memory_bytes'])}, {_gb(per_node)} per node "
                f"with the {MARGIN:g}x margin over {options.nodes} node(s); use more --nodes, a larger "
                f"--mem-per-node or a coarser mesh.h_sphere")
        slowest = max(array["tasks"], key=lambda t: t["time_s"])
        longest = max(array["tasks"], key=lambda t: t["setup_s"] + t["solve_s"])
        first_step = (longest["setup_s"] + longest["solve_s"]) * MARGIN
        if first_step > limit_s:
            raise DnsError(f"--time = {options.time} is shorter than the start and one solve of {longest['cases'][0]} "
                           f"(estimated {format_time(first_step)} with the margin; an Oldroyd-B solve is one "
                           "Wi step): a task checkpoints only after a converged Wi, so it would never "
                           "finish; use a longer --time or more --ranks")
        want = slowest["time_s"] * options.time_margin
        array.update(index=k, first=array["tasks"][0]["index"], last=array["tasks"][-1]["index"],
                     mem_mb=int(math.ceil(per_node / 2**20)), time_s=min(want, limit_s),
                     submissions=int(math.ceil(want / limit_s)))
    return arrays


def _array_script(array: dict, options: SlurmOptions, name: str, out: Path, manifest: Path) -> str:
    model, h_sphere, h_bulk = array["class"]
    python = shlex.quote(sys.executable)
    launch = LAUNCHERS[options.launcher].format(ranks=options.ranks)
    worst = max(array["tasks"], key=lambda t: t["memory_bytes"])
    lines = [
        "#!/bin/bash",
        f"# fem-dns sweep {name}: array {array['index']}, {len(array['tasks'])} task(s), {model}, "
        f"h_sphere {h_sphere}, h_bulk {h_bulk}",
        f"# Largest task: ~{worst['unknowns']:,} unknowns, {_gb(worst['memory_bytes'])} on {options.ranks} "
        f"rank(s), {worst['solves']} solve(s) of ~{format_time(worst['solve_s'])} (fem_dns.slurm.RESOURCES).",
        "# A task that is killed or runs out of time resumes from its records and checkpoint when",
        "# resubmitted: bash submit.sh (finished cases are kept).",
        f"#SBATCH --job-name={name}_{array['index']}",
        f"#SBATCH --partition={options.partition}",
    ]
    if options.account:
        lines.append(f"#SBATCH --account={options.account}")
    lines += [
        f"#SBATCH --array={array['first']}-{array['last']}",
        f"#SBATCH --nodes={options.nodes}",
        f"#SBATCH --ntasks={options.ranks}",
        "#SBATCH --cpus-per-task=1",
        f"#SBATCH --mem={array['mem_mb']}M",
        f"#SBATCH --time={format_time(array['time_s'])}",
        f"#SBATCH --chdir={shlex.quote(str(Path.cwd()))}",
        f"#SBATCH --output={shlex.quote(str(out / 'logs'))}/%x_%A_%a.out",
        "export OMP_NUM_THREADS=1",
        f"{launch} {python} -m fem_dns.cli task {shlex.quote(str(manifest))}",
        "",
    ]
    return "\n".join(lines)


def _gather_script(options: SlurmOptions, name: str, out: Path, manifest: Path) -> str:
    lines = ["#!/bin/bash",
             f"# fem-dns sweep {name}: the closure tables from the array tasks' records",
             f"#SBATCH --job-name={name}_gather",
             f"#SBATCH --partition={options.partition}"]
    if options.account:
        lines.append(f"#SBATCH --account={options.account}")
    lines += ["#SBATCH --ntasks=1", "#SBATCH --mem=2000M", "#SBATCH --time=00:30:00",
              f"#SBATCH --chdir={shlex.quote(str(Path.cwd()))}",
              f"#SBATCH --output={shlex.quote(str(out / 'logs'))}/%x_%j.out",
              f"{shlex.quote(sys.executable)} -m fem_dns.cli gather {shlex.quote(str(manifest))}", ""]
    return "\n".join(lines)


def _submit_script(arrays: list[dict], out: Path) -> str:
    lines = ["#!/bin/bash", "# Submit the arrays, then the gather job once they have ended (afterany).",
             "# Run again to resubmit: finished cases are kept, killed ones resume.", "set -e",
             f"cd {shlex.quote(str(out))}", "mkdir -p logs", "deps="]
    for array in arrays:
        lines.append(f"id=$(sbatch --parsable array_{array['index']}.sbatch); id=${{id%%;*}}; deps=$deps:$id; "
                     f"echo \"array {array['index']}: job $id\"")
    lines += ["id=$(sbatch --parsable --dependency=afterany$deps gather.sbatch); echo \"gather: job ${id%%;*}\"", ""]
    return "\n".join(lines)


def summary(tasks: list[dict], arrays: list[dict], options: SlurmOptions) -> str:
    """The table ``fem-dns slurm`` prints: per array the tasks, unknowns, memory and time per
    task, the request, and the total core-hours of the estimate."""
    rows = [("array", "model", "h_sphere", "tasks", "cases", "unknowns/task", "memory/task",
             "time/task", "request mem/node", "request time", "submissions", "core-h")]
    total = 0.0
    for a in arrays:
        ts = a["tasks"]
        core_h = sum(t["time_s"] for t in ts) * options.ranks / 3600
        total += core_h
        unknowns = sorted(t["unknowns"] for t in ts)
        memory = sorted(t["memory_bytes"] for t in ts)
        times = sorted(t["time_s"] for t in ts)
        span = (lambda lo, hi, f: f(lo) if f(lo) == f(hi) else f"{f(lo)}-{f(hi)}")
        rows.append((str(a["index"]), a["class"][0], f"{a['class'][1]:g}", str(len(ts)),
                     str(sum(len(t["cases"]) for t in ts)), span(unknowns[0], unknowns[-1], lambda x: f"{x / 1e6:.3g}M"),
                     span(memory[0], memory[-1], _gb), span(times[0], times[-1], _duration),
                     _gb(a["mem_mb"] * 2**20), format_time(a["time_s"]), str(a["submissions"]),
                     f"{core_h:,.0f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    text = "\n".join("  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows)
    text += (f"\ntotal: {len(tasks)} tasks, {sum(len(t['cases']) for t in tasks)} cases, "
             f"~{total:,.0f} core-hours on {options.ranks} rank(s) a task")
    unchained = [t for t in tasks if t["class"][0] == "oldroyd_b" and len(t["cases"]) > 1 and not t["chained"]]
    if unchained:
        text += (f"\nnote: in {len(unchained)} task(s) a case's Wi path does not pass through the Wi of "
                 f"the case before it (e.g. {unchained[0]['cases'][-1]}), so each case runs its own "
                 "continuation; list the swept Wi in [oldroyd_b] wi_path to run them as one")
    return text


def write_slurm(cases: list[dict], options: SlurmOptions, out: str | os.PathLike | None = None,
                say=print) -> Path:
    """Plan and write the job arrays of ``cases`` (see the module docstring); return the
    manifest path. Every check runs before the first file is written.

    Raises
    ------
    DnsError
        Bad options, a request that does not fit, an ``out`` with another sweep's manifest,
        records of other definitions under these cases' names.
    """
    limit_s = options.check()
    tasks, expanded = plan_tasks(cases, options.ranks)
    check_no_conflicting_records(expanded)
    arrays = plan_arrays(tasks, options, limit_s)
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", cases[0]["case"]["name"])
    out = Path(out if out is not None else Path(expanded[0]["output"]["dir"]) / f"slurm_{name}").resolve()
    manifest_path = out / "manifest.json"
    digest = _digest([definition(c) for c in expanded])
    if manifest_path.is_file():
        try:
            old = json.loads(manifest_path.read_text()).get("digest")
        except json.JSONDecodeError:
            old = None
        if old != digest:
            raise DnsError(f"--out {out} holds the manifest of another sweep (its case definitions "
                           "differ), whose tasks may still be running or queued: choose another --out "
                           "or remove it")
    manifest = {
        "version": MANIFEST_VERSION, "name": name, "digest": digest,
        "options": {k: getattr(options, k) for k in options.__dataclass_fields__},
        "resources": {m: {"bytes_per_unknown": r.bytes_per_unknown, "seconds_per_unknown": r.seconds_per_unknown,
                          "source": r.source} for m, r in RESOURCES.items()},
        "margin": MARGIN, "cases": expanded, "tasks": tasks,
        "arrays": [{k: v for k, v in a.items() if k != "tasks"} | {"tasks": [t["index"] for t in a["tasks"]]}
                   for a in arrays],
    }
    atomic_write_json(manifest_path, manifest)
    for array in arrays:
        atomic_write_text(out / f"array_{array['index']}.sbatch", _array_script(array, options, name, out, manifest_path))
    atomic_write_text(out / "gather.sbatch", _gather_script(options, name, out, manifest_path))
    atomic_write_text(out / "submit.sh", _submit_script(arrays, out))
    (out / "logs").mkdir(exist_ok=True)
    say(summary(tasks, arrays, options))
    scripts = ", ".join(f"array_{a['index']}.sbatch" for a in arrays)
    say(f"wrote {out}/: manifest.json, {scripts}, gather.sbatch; submit with: bash {out}/submit.sh")
    return manifest_path


def read_manifest(path) -> dict:
    """A manifest written by :func:`write_slurm` (its version checked)."""
    path = Path(path)
    if not path.is_file():
        raise DnsError(f"manifest {path} not found")
    manifest = json.loads(path.read_text())
    if manifest.get("version") != MANIFEST_VERSION:
        raise DnsError(f"{path} is not a fem-dns Slurm manifest of version {MANIFEST_VERSION}")
    return manifest


def task_index(index: int | None, manifest: dict) -> int:
    """The task to run: ``index``, else SLURM_ARRAY_TASK_ID; checked against the manifest."""
    if index is None:
        text = os.environ.get("SLURM_ARRAY_TASK_ID")
        if text is None:
            raise DnsError("no task index: give --index or run as a Slurm array task (SLURM_ARRAY_TASK_ID)")
        try:
            index = int(text)
        except ValueError:
            raise DnsError(f"SLURM_ARRAY_TASK_ID must be an integer, got {text!r}") from None
    if not 0 <= index < len(manifest["tasks"]):
        raise DnsError(f"task index {index} is not in [0, {len(manifest['tasks']) - 1}] of this manifest")
    return index


def run_task(manifest_path, index: int | None = None, progress=print) -> list[dict]:
    """Run one array task: its cases in increasing Wi, each kept if its record exists, an
    Oldroyd-B case resumed from its checkpoint. Returns the records."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    step_tasks = int(os.environ.get("SLURM_STEP_NUM_TASKS", "1"))
    if step_tasks > 1 and comm.size == 1:
        raise DnsError(f"srun started {step_tasks} processes that are not one MPI job (the MPI did not "
                       "connect to Slurm): write the scripts with another --launcher "
                       f"({', '.join(sorted(LAUNCHERS))})")
    manifest = read_manifest(manifest_path)
    task = manifest["tasks"][task_index(index, manifest)]
    from fem_dns.runner import finished_record, run_case
    cases = [manifest["cases"][i] for i in task["case_indices"]]
    check_no_conflicting_records(cases)
    say = progress if comm.rank == 0 else (lambda *a, **k: None)
    say(f"task {task['index']}: {len(cases)} case(s), ~{task['unknowns']:,} unknowns (estimate), "
        f"{comm.size} rank(s)", flush=True)
    records = []
    for case, checkpoint in zip(cases, task["checkpoints"]):
        done = finished_record(case)
        if done is not None:
            say(f"[{case['case']['name']}] done in an earlier run: <F> = {done['result']['F']:.5g} (kept)", flush=True)
            records.append(done)
        else:
            records.append(run_case(case, comm, progress, checkpoint=checkpoint))
    return records


def gather(manifest_path, say=print) -> int:
    """Write the closure tables of a manifest's cases from their records; 0 when every case has
    its record, else 1 with the tasks to resubmit (and nothing written)."""
    from fem_dns.runner import finished_record, write_tables

    manifest = read_manifest(manifest_path)
    cases = manifest["cases"]
    records = [finished_record(c) for c in cases]
    missing = {i for i, r in enumerate(records) if r is None}
    if missing:
        tasks = [t["index"] for t in manifest["tasks"] if missing & set(t["case_indices"])]
        print(f"error: {len(missing)} of {len(cases)} cases have no record yet, in tasks "
              f"{','.join(map(str, tasks))}: resubmit (bash {Path(manifest_path).parent}/submit.sh keeps "
              "the finished ones) and gather again; no table written", file=sys.stderr)
        return 1
    write_tables(cases, records)
    tables = sorted({c["output"]["table_csv"] for c in cases if c["output"]["table_csv"]})
    say(f"{len(cases)} cases gathered -> {', '.join(tables) if tables else 'no output.table_csv named'}")
    return 0
