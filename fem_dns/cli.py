"""``fem-dns``: run DNS cases, sweeps, or build a mesh.

    fem-dns run CASE.toml [CASE.toml ...]     one JSON record per case, rows in the run CSV
    fem-dns sweep CASE.toml [...]             the same, for cases with a [sweep] table, and the
                                              closure table (output.table_csv) at the end
    fem-dns mesh ...                          forwarded to ``sphere-mesh`` (meshes.cli)
    mpirun -n N fem-dns run CASE.toml         in parallel (the record holds N)

A case whose record from an earlier run of the identical case exists is kept, not recomputed,
so a killed sweep resumes where it stopped (``--fresh`` recomputes).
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
    sub.add_parser("mesh", help="build a mesh (arguments of sphere-mesh)", add_help=False)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "mesh":
        from meshes.cli import main as mesh_main
        return mesh_main(argv[1:])
    args = _parser().parse_args(argv)
    if args.verbose:
        import logging

        from fem_dns import console
        console.setLevel(logging.INFO)
    try:
        from fem_dns.case import load_case
        cases = [load_case(path) for path in args.cases]
        if args.command == "sweep" and not all(c.get("sweep") for c in cases):
            raise DnsError("fem-dns sweep needs a [sweep] table in every case file (use 'run' otherwise)")
        from fem_dns.runner import run_cases
        run_cases(cases, progress=(lambda *a, **k: None) if args.quiet else print, resume=not args.fresh)
    except DnsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
