"""Result records and tables of the DNS (no dolfinx here: closure/ and the tests read these).

- one JSON record per case (provenance, parameters, mesh, solver record, wall time per phase,
  forces and drag), written atomically;
- a run CSV, one row per case (:data:`RUN_COLUMNS`), appended;
- the table closure/ fits, one row per (phi, Wi, beta) over the nc configurations:
  columns :data:`TABLE_COLUMNS`, the standard error by seed Eq. (7).
"""
from __future__ import annotations

import csv
import fcntl
import io
import json
from pathlib import Path

import numpy as np

from fem_dns.errors import DnsError
from vesuspend.provenance import atomic_write_json, atomic_write_text, json_default

RUN_COLUMNS = ("case", "kind", "phi", "Wi", "beta", "ns", "seed", "U", "G", "K", "F", "K_traction",
               "force_balance_rel_diff", "n_dofs", "n_ranks", "solver", "iterations", "wall_s",
               "record")
TABLE_COLUMNS = ("phi", "Wi", "F", "std_err", "rel_std_err", "nc", "beta")


def record_path(case: dict) -> Path:
    """Where the JSON record of a validated case goes: ``output.dir / <case.name>.json``."""
    return Path(case["output"]["dir"]) / f"{case['case']['name']}.json"


def case_entry(case: dict) -> dict:
    """The case as its record stores it: the sweep table dropped (the case is one point of it),
    values in the JSON types the record is written with, so that a read record compares equal."""
    return json.loads(json.dumps({k: v for k, v in case.items() if k != "sweep"}, default=json_default))


def definition(case: dict) -> dict:
    """What a case computes: its record's case entry without the file it was read from."""
    return {k: v for k, v in case_entry(case).items() if k != "source"}


def _differences(old, new, prefix="") -> list[str]:
    """The dotted keys at which two case definitions differ, with both values."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for k in sorted(set(old) | set(new))
                for d in _differences(old.get(k), new.get(k), f"{prefix}{k}.")]
    return [] if old == new else [f"{prefix[:-1]}: {old!r} -> {new!r}"]


def check_no_conflicting_records(cases) -> None:
    """Refuse (before anything is computed or written) cases whose record path holds a record of
    a different case definition: rerunning a sweep whose tables changed under the same case.name
    and output.dir would overwrite the earlier results. Two cases of one call with one record
    path and different definitions are refused alike.

    Raises
    ------
    DnsError
        Naming each such case and the keys that differ (old -> new).
    """
    seen, problems = {}, []
    for case in cases:
        path, mine = record_path(case), definition(case)
        if path in seen:
            if seen[path] != mine:
                problems.append(f"{case['case']['name']}: two cases of this run write {path} "
                                f"({'; '.join(_differences(seen[path], mine))})")
            continue
        seen[path] = mine
        if not path.is_file():
            continue
        try:
            old = json.loads(path.read_text()).get("case")
        except json.JSONDecodeError:
            continue  # written atomically: only a foreign file fails to parse; run_case replaces it
        if old is not None:
            old = {k: v for k, v in old.items() if k != "source"}
            if old != mine:
                problems.append(f"{case['case']['name']}: {path} holds a different case "
                                f"({'; '.join(_differences(old, mine)[:4])})")
    if problems:
        raise DnsError("case definitions changed under the same case.name and output.dir, so their "
                       "earlier records would be overwritten: " + " | ".join(problems[:5])
                       + (f" | ... ({len(problems)} cases)" if len(problems) > 5 else "")
                       + ". Give the changed sweep another case.name or output.dir, or remove "
                       "the old records.")


def write_record(path, record: dict) -> None:
    """Write one case's JSON record atomically (never half-written)."""
    atomic_write_json(path, record)


def run_row(record: dict, record_path="") -> dict:
    """The run-CSV row of a record."""
    case, result = record["case"], record["result"]
    return {
        "case": case["case"]["name"], "kind": record["mesh"]["kind"], "phi": record["mesh"]["phi"],
        "Wi": case["fluid"]["Wi"], "beta": case["fluid"]["beta"], "ns": record["mesh"]["n_spheres"],
        "seed": record["mesh"].get("seed", ""), "U": result["U"], "G": result["G"],
        "K": result["K"], "F": result["F"], "K_traction": result.get("K_traction", ""),
        "force_balance_rel_diff": result.get("force_balance_rel_diff", ""),
        "n_dofs": record["solver"]["global_size"], "n_ranks": record["n_ranks"],
        "solver": record["solver"]["method"], "iterations": record["solver"]["iterations"],
        "wall_s": record["wall_s"]["total"], "record": str(record_path),
    }


def check_run_csv(path) -> str:
    """The run CSV's current text ('' if absent); raises if it is not a run CSV of this version
    (so that a run can refuse before it computes anything)."""
    path = Path(path)
    old = path.read_text() if path.is_file() else ""
    if old and old.splitlines()[0].split(",") != list(RUN_COLUMNS):
        raise DnsError(f"{path} is not a fem_dns run CSV of this version (header {old.splitlines()[0]!r}; "
                       f"expected {','.join(RUN_COLUMNS)}): choose another output.run_csv")
    return old


def append_run_csv(path, row: dict) -> None:
    """Append one row to the run CSV (header written with the first row). The file is rewritten
    through a rename so that a killed run never leaves a torn line, under an exclusive lock of
    ``.<name>.lock`` beside it so that the tasks of a Slurm array that share one run CSV lose no row."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.name}.lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        old = check_run_csv(path)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=RUN_COLUMNS, lineterminator="\n")
        if not old:
            writer.writeheader()
        writer.writerow({k: row.get(k, "") for k in RUN_COLUMNS})
        atomic_write_text(path, old + buf.getvalue())


def read_run_csv(path) -> list[dict]:
    """Rows of a run CSV as dicts of strings."""
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def standard_error(values) -> float:
    """Standard error of the mean over nc configurations, seed Eq. (7):
    sqrt( sum_i (F_i - mean)^2 / (nc (nc - 1)) ); NaN for a single configuration."""
    values = np.asarray(values, dtype=float)
    nc = len(values)
    if nc < 2:
        return float("nan")
    return float(np.sqrt(np.sum((values - values.mean()) ** 2) / (nc * (nc - 1))))


def aggregate(rows) -> list[dict]:
    """The closure table: rows grouped by (phi, Wi, beta) (phi rounded to 1e-3, since each random
    configuration's phi differs slightly from the nominal one), mean <F>, Eq. (7) std_err."""
    groups: dict[tuple, list[float]] = {}
    for row in rows:
        key = (round(float(row["phi"]), 3), float(row["Wi"]), float(row["beta"]))
        groups.setdefault(key, []).append(float(row["F"]))
    table = []
    for (phi, Wi, beta), values in sorted(groups.items()):
        mean = float(np.mean(values))
        err = standard_error(values)
        table.append({"phi": phi, "Wi": Wi, "F": mean, "std_err": err,
                      "rel_std_err": err / mean if mean else float("nan"),
                      "nc": len(values), "beta": beta})
    return table


def write_table(path, table, comment: str = "") -> None:
    """Write the closure table CSV ('#' comment lines first)."""
    buf = io.StringIO()
    for line in comment.splitlines():
        buf.write(f"# {line}\n")
    writer = csv.DictWriter(buf, fieldnames=TABLE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in table:
        writer.writerow({k: (f"{row[k]:.6g}" if isinstance(row[k], float) else row[k])
                         for k in TABLE_COLUMNS})
    atomic_write_text(path, buf.getvalue())
