"""``fem-dns``: run DNS cases, sweeps, or build a mesh.

    fem-dns run CASE.toml [CASE.toml ...]     one JSON record per case, rows in the run CSV
    fem-dns sweep CASE.toml [...]             the same, for cases with a [sweep] table, and the
                                              closure table (output.table_csv) at the end
    fem-dns slurm CASE.toml [...] --partition P --time HH:MM:SS [--ranks N] [--nodes M]
                  [--mem-per-node GB] [--account A] [--time-margin F] [--out DIR]
                                              the same sweeps as Slurm job arrays, one task per
                                              configuration, and a job that gathers the table
                                              (fem_dns.slurm); prints the resources they request
    fem-dns task MANIFEST [--index I]         one array task (I from SLURM_ARRAY_TASK_ID)
    fem-dns gather MANIFEST                   the closure tables from the tasks' records
    fem-dns mesh ...                          forwarded to ``sphere-mesh`` (meshes.cli)
    mpirun -n N fem-dns run CASE.toml         in parallel (the record holds N)

A case whose record from an earlier run of the identical case exists is kept, not recomputed,
so a killed sweep resumes where it stopped (``--fresh`` recomputes); a sweep whose case
definitions changed under the same name and output directory is refused.
Bad input or a diverged solve: ``error: ...`` on stderr, exit code 2, no record written.
"""
from __future__ import annotations

import argparse
import sys

from fem_dns.errors import DnsError


def _parser():
    parser = argparse.ArgumentParser(prog="fem-dns", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for command, text in (("run", "run one or more case files"),
                          ("sweep", "run case files with [sweep] tables and write the closure table")):
        p = sub.add_parser(command, help=text)
        p.add_argument("cases", nargs="+", help="TOML case files (see fem_dns/cases/)")
        p.add_argument("--quiet", action="store_true", help="no progress messages")
        p.add_argument("--verbose", action="store_true",
                       help="also show the log of the form compiler (FFCx/cffi build lines)")
        p.add_argument("--fresh", action="store_true",
                       help="recompute cases whose record from an earlier identical run exists")
    p = sub.add_parser("slurm", help="write Slurm job arrays for case files (sweeps) and the gather job")
    p.add_argument("cases", nargs="+", help="TOML case files (see fem_dns/cases/)")
    p.add_argument("--partition", help="Slurm partition (required)")
    p.add_argument("--time", help="time limit of one array task, [D-]HH:MM:SS (required)")
    p.add_argument("--ranks", type=int, default=1, help="MPI ranks of one task (default 1)")
    p.add_argument("--nodes", type=int, default=1, help="nodes of one task (default 1)")
    p.add_argument("--mem-per-node", type=float, default=None, metavar="GB",
                   help="memory of a node; a task whose estimate does not fit is refused")
    p.add_argument("--account", help="Slurm account")
    p.add_argument("--launcher", default="srun-pmix",
                   help="how a task starts its ranks: srun-pmix (default, srun --mpi=pmix), srun "
                        "(the cluster's MpiDefault) or mpirun")
    p.add_argument("--time-margin", type=float, default=1.25,
                   help="time request over the estimate (default 1.25; more on a shared or slower machine), "
                        "capped at --time")
    p.add_argument("--out", help="folder of the scripts and manifest (default <output.dir>/slurm_<case.name>)")
    for command, text in (("task", "run one array task of a manifest"),
                          ("gather", "write the closure tables of a manifest from its records")):
        p = sub.add_parser(command, help=text)
        p.add_argument("manifest", help="manifest.json written by fem-dns slurm")
        if command == "task":
            p.add_argument("--index", type=int, default=None, help="task index (default SLURM_ARRAY_TASK_ID)")
        p.add_argument("--quiet", action="store_true", help="no progress messages")
    sub.add_parser("mesh", help="build a mesh (arguments of sphere-mesh)", add_help=False)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "mesh":
        from meshes.cli import main as mesh_main
        return mesh_main(argv[1:])
    args = _parser().parse_args(argv)
    if getattr(args, "verbose", False):
        import logging

        from fem_dns import console
        console.setLevel(logging.INFO)
    progress = (lambda *a, **k: None) if getattr(args, "quiet", False) else print
    try:
        if args.command == "task":
            from fem_dns.slurm import run_task
            run_task(args.manifest, args.index, progress=progress)
            return 0
        if args.command == "gather":
            from fem_dns.slurm import gather
            return gather(args.manifest, say=progress)
        from fem_dns.case import load_case
        cases = [load_case(path) for path in args.cases]
        if args.command == "sweep" and not all(c.get("sweep") for c in cases):
            raise DnsError("fem-dns sweep needs a [sweep] table in every case file (use 'run' otherwise)")
        if args.command == "slurm":
            from fem_dns.slurm import SlurmOptions, write_slurm
            write_slurm(cases, SlurmOptions(partition=args.partition, time=args.time, ranks=args.ranks,
                                            nodes=args.nodes, mem_per_node_gb=args.mem_per_node,
                                            account=args.account, launcher=args.launcher,
                                            time_margin=args.time_margin), args.out)
            return 0
        from fem_dns.runner import run_cases
        run_cases(cases, progress=progress, resume=not args.fresh)
    except DnsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
