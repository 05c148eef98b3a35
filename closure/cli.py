"""``drag-closure``: fit, export, plot and evaluate drag closures (no dolfinx needed).

All quantities are dimensionless (DESIGN.md section 2): phi solid volume fraction, Wi = lambda U / a
(U superficial velocity, a sphere radius), <F> = (1 - phi) <F_t,i> / (6 pi eta_0 a U),
beta = eta_s / eta_0. Bad input prints ``error: ...`` and exits with status 2; nothing is written then.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from vesuspend.provenance import atomic_write_json, provenance

from .export import export, load_closure, DragClosure
from .laws import LAWS
from .study import fit_study, format_study, study_as_dict
from .table import DragTable, read_drag_table
from .validation import POLICIES, ClosureError, ClosureInputError

_TABLE_HELP = ("drag table CSV ('#' comments; columns phi, F, optional Wi (absent: 0), std_err or rel_std_err, "
               "nc, beta); repeat to combine tables")


def _key_values(text: str, option: str) -> dict:
    """``k1=60,k2=1.4`` -> {"k1": 60.0, "k2": 1.4}."""
    result = {}
    for item in filter(None, text.split(",")):
        key, sep, value = item.partition("=")
        try:
            result[key.strip()] = float(value)
        except ValueError:
            sep = ""
        if not sep:
            raise ClosureInputError(f"{option} takes NAME=NUMBER[,NAME=NUMBER...]; got {text!r}")
    return result


def _grid(text: str, option: str) -> np.ndarray:
    """``start:stop:count`` (inclusive linspace) or ``a,b,c``."""
    try:
        if ":" in text:
            start, stop, count = text.split(":")
            if int(count) < 1:
                raise ValueError
            return np.linspace(float(start), float(stop), int(count))
        return np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise ClosureInputError(f"{option} takes START:STOP:COUNT (COUNT >= 1) or a comma list; got {text!r}") from None


def _tables(args) -> DragTable:
    tables = [read_drag_table(path) for path in args.table]
    for exclusion in args.exclude:
        column, sep, value = exclusion.partition("=")
        if not sep:
            raise ClosureInputError(f"--exclude takes COLUMN=VALUE; got {exclusion!r}")
        tables = [t.exclude(column, value) for t in tables]
    return tables[0] if len(tables) == 1 else DragTable.concatenate(tables)


def _fit_record(path: str) -> dict:
    """A record written by ``drag-closure fit --out``."""
    try:
        record = json.loads(Path(path).read_text())
        if not (isinstance(record["fit"]["law"], str) and isinstance(record["fit"]["coefficients"], dict)):
            raise TypeError("fit.law must be a name and fit.coefficients a mapping")
        return record
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ClosureInputError(f"--from-fit {path}: not a `drag-closure fit` record ({exc})") from None


def _law_and_coefficients(args) -> tuple[str, dict]:
    """From --from-fit or from --law and --coefficients."""
    if args.from_fit:
        fit = _fit_record(args.from_fit)["fit"]
        return fit["law"], fit["coefficients"]
    return args.law, _key_values(args.coefficients, "--coefficients")


def _add_table_options(parser) -> None:
    parser.add_argument("--table", action="append", required=True, metavar="CSV", help=_TABLE_HELP)
    parser.add_argument("--exclude", action="append", default=[], metavar="COLUMN=VALUE",
                        help="drop rows whose text column equals VALUE, e.g. wall_region=included (repeatable)")


def _add_law_options(parser, coefficients: bool = True) -> None:
    parser.add_argument("--law", default="seed_eq15", choices=list(LAWS),
                        help="registered drag law (default seed_eq15, seed Eq. 15)")
    if coefficients:
        parser.add_argument("--coefficients", default="", metavar="NAME=VALUE,...",
                            help="override the law's coefficients (dimensionless), e.g. k1=60.66,k2=1.4467")
        parser.add_argument("--from-fit", metavar="JSON",
                            help="take law and coefficients from a `drag-closure fit --out` record "
                                 "(plot: also draws its first --richer law in Fig. 5c)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drag-closure", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)

    fit = commands.add_parser("fit", help="Levenberg-Marquardt fit of a law to DNS means",
                              description="Fit a law's coefficients to a drag table; print coefficients with "
                                          "standard errors, R^2, RMSE, mean and max relative error.")
    _add_table_options(fit)
    _add_law_options(fit, coefficients=False)
    fit.add_argument("--free", default="", metavar="NAME,...", help="coefficients to fit (default: all of the law's)")
    fit.add_argument("--initial", default="", metavar="NAME=VALUE,...",
                     help="starting values, and values of the coefficients kept fixed (default: the law's)")
    fit.add_argument("--weighted", action="store_true",
                     help="weight residuals by 1/std_err (absolute standard error of <F>, seed Eq. 7)")
    fit.add_argument("--richer", action="append", default=[], choices=list(LAWS), metavar="LAW",
                     help="also fit this richer law (nesting --law) and F-test its extra coefficients (repeatable), "
                          "e.g. seed_eq15_cross")
    fit.add_argument("--out", metavar="JSON", help="write the fit record (with provenance) here")

    exp = commands.add_parser("export", help="write the closure as a CSV grid and a JSON file for dpm/",
                              description="Evaluate a closure on a (phi, Wi) grid; write CSV (with a header "
                                          "recording law, coefficients, normalisation, validity) and JSON.")
    _add_law_options(exp)
    exp.add_argument("--phi", default="0.01:0.2:20", metavar="GRID",
                     help="solid volume fractions, START:STOP:COUNT or a comma list (default 0.01:0.2:20)")
    exp.add_argument("--Wi", default="0:4:9", metavar="GRID",
                     help="Weissenberg numbers lambda U / a, START:STOP:COUNT or a comma list (default 0:4:9)")
    exp.add_argument("--beta", type=float, default=0.5,
                     help="viscosity ratio eta_s/eta_0 in (0, 1] (default 0.5; Oldroyd-B laws hold at 0.5 only)")
    exp.add_argument("--out-of-range", default="error", choices=POLICIES,
                     help="grid points outside the validity range (seed Eq. 15: phi > 0.2 or Wi > 4): "
                          "error, clamp to the range, or extrapolate; also the JSON's default (default error)")
    exp.add_argument("--csv", required=True, help="output CSV of phi, Wi, <F>")
    exp.add_argument("--json", required=True, help="output closure JSON (read by dpm/)")

    plot = commands.add_parser("plot", help="figures like seed Fig. 2 and Fig. 5 (PNG)",
                               description="Fig. 2: Newtonian laws and the Wi = 0 data; Fig. 5: <F>(phi, Wi) and "
                                           "<F>/F0(Wi) with the closure.")
    _add_table_options(plot)
    _add_law_options(plot)
    plot.add_argument("--out", required=True, metavar="DIR",
                      help="folder for fig2_newtonian.png and (if the data have Wi > 0) fig5_oldroyd_b.png")

    evaluate = commands.add_parser("evaluate", help="evaluate a closure at given (phi, Wi)",
                                   description="Print <F>(phi, Wi); phi and Wi lists broadcast against each other.")
    evaluate.add_argument("--closure", metavar="JSON", help="closure JSON from `drag-closure export` (else --law)")
    _add_law_options(evaluate)
    evaluate.add_argument("--beta", type=float, default=0.5, help="eta_s/eta_0 in (0, 1] when using --law (default 0.5)")
    evaluate.add_argument("--phi", type=float, nargs="+", required=True, help="solid volume fraction(s), 0 < phi < 0.637")
    evaluate.add_argument("--Wi", type=float, nargs="+", default=[0.0], help="Weissenberg number(s) lambda U / a >= 0")
    evaluate.add_argument("--out-of-range", choices=POLICIES,
                          help="policy outside the validity range (default: the closure file's, or error)")
    return parser


def _run_fit(args) -> None:
    start = time.perf_counter()
    table = _tables(args)
    free = [name.strip() for name in args.free.split(",") if name.strip()] or None
    study = fit_study(table, args.law, free=free, initial=_key_values(args.initial, "--initial"),
                      weighted=args.weighted, richer=args.richer)
    print(format_study(study))
    if args.out:
        record = {**study_as_dict(study), "provenance": provenance(
            command="drag-closure fit", tables=args.table, exclude=args.exclude, law=args.law, free=free,
            weighted=args.weighted, solver="scipy.optimize.least_squares(method='lm')",
            wall_time_s=time.perf_counter() - start)}
        atomic_write_json(args.out, record)
        print(f"fit record: {args.out}")


def _run_export(args) -> None:
    law, coefficients = _law_and_coefficients(args)
    summary = export(law, coefficients, _grid(args.phi, "--phi"), _grid(args.Wi, "--Wi"), args.csv, args.json,
                     beta=args.beta, policy=args.out_of_range,
                     extra_provenance={"command": "drag-closure export", "from_fit": args.from_fit})
    print(f"{summary['points']} grid points ({summary['out_of_range']} outside the validity range, "
          f"policy {args.out_of_range})\ngrid CSV: {summary['csv']}\nclosure JSON: {summary['json']}")


def _run_plot(args) -> None:
    from .plot import plot_newtonian, plot_oldroyd_b  # matplotlib only for this command

    table = _tables(args)
    law, coefficients = _law_and_coefficients(args)
    curve = (f"{law} ({LAWS[law].equation})", law, LAWS[law].resolve_coefficients(coefficients))
    richer = _fit_record(args.from_fit)["richer"] if args.from_fit else []
    alternative = (f"{richer[0]['fit']['law']} (fitted)", richer[0]["fit"]["law"], richer[0]["fit"]["coefficients"]
                   ) if richer else None
    print(f"Fig. 2: {plot_newtonian([table], Path(args.out) / 'fig2_newtonian.png', curve)}")
    if (table.Wi > 0).any():
        print(f"Fig. 5: {plot_oldroyd_b(table, Path(args.out) / 'fig5_oldroyd_b.png', curve, alternative)}")


def _run_evaluate(args) -> None:
    if args.closure:
        closure = load_closure(args.closure, policy=args.out_of_range)
    else:
        law, coefficients = _law_and_coefficients(args)
        closure = DragClosure(law, coefficients, args.beta, policy=args.out_of_range or "error")
    try:
        phi, Wi = np.broadcast_arrays(np.array(args.phi), np.array(args.Wi))
    except ValueError:
        raise ClosureInputError(f"--phi ({len(args.phi)} values) and --Wi ({len(args.Wi)} values) must have "
                                f"the same length, or one of them a single value") from None
    drag = closure.evaluate(phi, Wi)
    print("phi,Wi,F")
    for row in zip(phi.tolist(), Wi.tolist(), drag.tolist()):
        print(",".join(repr(v) for v in row))
    print(closure.report(), file=sys.stderr)


def exit_status(command, *args) -> int:
    """Run ``command(*args)``; bad input (a :class:`ClosureError`) -> ``error: ...`` on stderr and 2."""
    try:
        command(*args)
    except ClosureError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


def main(argv=None) -> int:
    """Entry point of ``drag-closure``; returns the exit status."""
    args = build_parser().parse_args(argv)
    runner = {"fit": _run_fit, "export": _run_export, "plot": _run_plot, "evaluate": _run_evaluate}[args.command]
    return exit_status(runner, args)


if __name__ == "__main__":
    sys.exit(main())
