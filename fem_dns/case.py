"""Case files (TOML): everything one DNS run needs, validated before anything is computed.

A case file has these tables (defaults in :data:`SCHEMA`; an unknown table or key, a missing
required value or a value of the wrong type is an error that names it)::

    [case]     name (required), description
    [mesh]     file = "path.msh"            an existing mesh (its .json beside it), or
               h_sphere, h_bulk, out_dir    to build one with meshes.build_mesh from
    [mesh.configuration]  kind = "simple_cubic" | "bcc" | "fcc" | "random_periodic" | "duct" | "tube"
                          and the keyword arguments of that constructor in meshes.spheres
                          (e.g. phi, ns, seed, a_over_R, length)
               phi                          optional: the volume fraction the case expects
    [fluid]    model = "newtonian" | "oldroyd_b", beta (eta_s / eta_0), Wi (lambda U / a)
    [drive]    G (mean pressure gradient, periodic box) and/or U (superficial velocity the box
               is scaled to by linearity; inflow velocity of duct and tube)
    [solver]   method = "auto" | "direct" | "krylov", direct_max_dofs, rtol, atol, max_it, velocity_pc
    [output]   dir, run_csv, table_csv, fields (write u, p for ParaView), cut_png (seed Fig. 3 cut),
               histogram_png (seed Fig. 4a)
    [oldroyd_b]  free-form options handed to fem_dns.oldroyd_b.solve (checked there)
    [sweep]    "dotted.key" = [values, ...]: the case is run for every combination; a value that
               is a table is merged into the table the key names, so that keys vary together:
               "mesh.configuration" = [{phi = 0.04, ns = 24}, {phi = 0.2, ns = 122}]

Relative paths are relative to the case file.
"""
from __future__ import annotations

import copy
import itertools
from pathlib import Path
import tomllib

from fem_dns.errors import DnsError

REQUIRED = object()
MODELS = ("newtonian", "oldroyd_b")

SCHEMA = {
    "case": {"name": (str, REQUIRED), "description": (str, "")},
    "mesh": {"file": (str, None), "h_sphere": (float, None), "h_bulk": (float, None),
             "out_dir": (str, "results/meshes"), "phi": (float, None), "configuration": (dict, None)},
    "fluid": {"model": (str, "newtonian"), "beta": (float, 1.0), "Wi": (float, 0.0)},
    "drive": {"G": (float, None), "U": (float, None)},
    "solver": {"method": (str, "auto"), "direct_max_dofs": (int, 10_000), "rtol": (float, 1e-9),
               "atol": (float, 1e-13), "max_it": (int, 1000), "velocity_pc": (str, "hypre")},
    "output": {"dir": (str, "results/fem_dns"), "run_csv": (str, None), "table_csv": (str, None),
               "fields": (bool, False), "cut_png": (bool, False), "histogram_png": (bool, False)},
    "oldroyd_b": None,   # free-form, validated by fem_dns.oldroyd_b
    "sweep": None,       # free-form, expanded by expand_sweep
}
PATH_KEYS = (("mesh", "file"), ("mesh", "out_dir"), ("output", "dir"), ("output", "run_csv"),
             ("output", "table_csv"))


def _typed(value, kind, where):
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if kind is int and isinstance(value, bool) or not isinstance(value, kind):
        raise DnsError(f"{where} must be of type {kind.__name__}, got {value!r}")
    return value


def validate_case(raw: dict, source: str = "<case>", base_dir: Path | None = None) -> dict:
    """Check a parsed case against :data:`SCHEMA`, fill defaults, resolve paths.

    Raises
    ------
    DnsError
        Unknown tables or keys, missing required values, wrong types, values out of range.
    """
    unknown = sorted(set(raw) - set(SCHEMA))
    if unknown:
        raise DnsError(f"{source}: unknown table(s) {unknown}; valid tables are {sorted(SCHEMA)}")
    case = {}
    for table, keys in SCHEMA.items():
        given = raw.get(table, {})
        if not isinstance(given, dict):
            raise DnsError(f"{source}: [{table}] must be a table")
        if keys is None:
            case[table] = copy.deepcopy(given)
            continue
        bad = sorted(set(given) - set(keys))
        if bad:
            raise DnsError(f"{source}: unknown key(s) {bad} in [{table}]; valid keys are {sorted(keys)}")
        case[table] = {}
        for key, (kind, default) in keys.items():
            if given.get(key) is not None:  # None: an unset optional value of an expanded case
                case[table][key] = _typed(given[key], kind, f"{source}: {table}.{key}")
            elif default is REQUIRED:
                raise DnsError(f"{source}: missing value {table}.{key}")
            else:
                case[table][key] = default
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    for table, key in PATH_KEYS:
        if case[table][key] is not None:
            case[table][key] = str((base_dir / case[table][key]).resolve())
    _check_ranges(case, source)
    return case


def _check_ranges(case: dict, source: str) -> None:
    mesh, fluid, drive = case["mesh"], case["fluid"], case["drive"]
    if (mesh["file"] is None) == (mesh["configuration"] is None):
        raise DnsError(f"{source}: [mesh] needs exactly one of 'file' or a [mesh.configuration] table")
    if mesh["configuration"] is not None:
        if "kind" not in mesh["configuration"]:
            raise DnsError(f"{source}: missing value mesh.configuration.kind")
        for key in ("h_sphere", "h_bulk"):
            if mesh[key] is None or not mesh[key] > 0:
                raise DnsError(f"{source}: mesh.{key} must be > 0 (units of a) to build a mesh, got {mesh[key]}")
    if mesh["phi"] is not None and not (0.0 < mesh["phi"] < 0.74):
        raise DnsError(f"{source}: mesh.phi must be in (0, 0.74), got {mesh['phi']}")
    if fluid["model"] not in MODELS:
        raise DnsError(f"{source}: fluid.model must be one of {MODELS}, got {fluid['model']!r}")
    if not (0.0 < fluid["beta"] <= 1.0):
        raise DnsError(f"{source}: fluid.beta must be in (0, 1], got {fluid['beta']}")
    if fluid["Wi"] < 0.0:
        raise DnsError(f"{source}: fluid.Wi must be >= 0, got {fluid['Wi']}")
    if fluid["model"] == "newtonian" and (fluid["Wi"] != 0.0 or fluid["beta"] != 1.0):
        raise DnsError(f"{source}: a newtonian fluid has Wi = 0 and beta = 1 "
                       f"(got Wi = {fluid['Wi']}, beta = {fluid['beta']}); use model = 'oldroyd_b'")
    for key in ("G", "U"):
        if drive[key] is not None and not drive[key] > 0.0:
            raise DnsError(f"{source}: drive.{key} must be > 0, got {drive[key]}")


def load_case(path) -> dict:
    """Read and validate one case file (TOML)."""
    path = Path(path)
    if not path.is_file():
        raise DnsError(f"case file {path} not found")
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise DnsError(f"{path}: not valid TOML: {exc}") from None
    case = validate_case(raw, str(path), path.parent)
    case["source"] = str(path.resolve())
    return case


def _set_sweep_value(node: dict, key: str, value, case_name: str) -> list[str]:
    """Put one sweep value into the raw case ``node``; return its name parts. A table value
    (``"mesh" = [{h_sphere = 0.22, h_bulk = 0.44}, ...]``) is merged into the table the key names,
    so that values which belong together (ns with phi, h_bulk with h_sphere) vary together."""
    parts = key.split(".")
    for part in parts[:-1]:
        if part not in node or not isinstance(node[part], dict):
            raise DnsError(f"{case_name}: sweep key {key!r} names no table of the case")
        node = node[part]
    if not isinstance(value, dict):
        node[parts[-1]] = value
        return [f"{parts[-1]}={value}"]
    target = node.setdefault(parts[-1], {})
    if not isinstance(target, dict):
        raise DnsError(f"{case_name}: sweep.{key} holds tables, but {key} is not a table of the case")
    return [name for inner in sorted(value) for name in _set_sweep_value(target, inner, value[inner], case_name)]


def expand_sweep(case: dict) -> list[dict]:
    """The cases of a ``[sweep]``: one per combination of the listed values, named
    ``<name>__key=value...``; a case without ``[sweep]`` is returned alone. A value that is a
    table is merged into the table its key names (see :func:`_set_sweep_value`)."""
    sweep = case.get("sweep") or {}
    if not sweep:
        return [case]
    keys = sorted(sweep)
    for key in keys:
        if not isinstance(sweep[key], list) or not sweep[key]:
            raise DnsError(f"{case['case']['name']}: sweep.{key} must be a non-empty list")
    cases = []
    for values in itertools.product(*(sweep[k] for k in keys)):
        raw = {t: copy.deepcopy(v) for t, v in case.items() if t in SCHEMA and t != "sweep"}
        suffix = []
        for key, value in zip(keys, values):
            suffix += _set_sweep_value(raw, key, copy.deepcopy(value), case["case"]["name"])
        raw["case"]["name"] = case["case"]["name"] + "__" + "_".join(suffix)
        expanded = validate_case(raw, f"{case.get('source', '<case>')} [{', '.join(suffix)}]", Path("/"))
        expanded["source"] = case.get("source", "")
        cases.append(expanded)
    return cases


def default_wi_path(Wi: float) -> list[float]:
    """0.25, 0.5, 1, 2, 4, ... below Wi, then Wi."""
    path = [w for w in (0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0) if w < Wi - 1e-12]
    return path + [float(Wi)]


def wi_path(case: dict) -> list[float]:
    """The Wi an Oldroyd-B case's continuation converges at, in order: ``[oldroyd_b] wi_path``
    below fluid.Wi (or :func:`default_wi_path`), then fluid.Wi."""
    Wi = float(case["fluid"]["Wi"])
    given = [float(w) for w in (case.get("oldroyd_b") or {}).get("wi_path", [])]
    return sorted({w for w in given if 0 < w < Wi} | {Wi}) if given else default_wi_path(Wi)


def build_configuration(spec: dict):
    """The meshes.spheres configuration of a case's [mesh.configuration] table (geometry only,
    numpy: no gmsh)."""
    from meshes import spheres

    spec = dict(spec)
    kind = spec.pop("kind")
    constructors = {"random_periodic": spheres.random_periodic, "duct": spheres.duct, "tube": spheres.tube}
    try:
        if kind in spheres.LATTICE_ALIASES:
            return spheres.lattice(spheres.LATTICE_ALIASES[kind], **spec)
        if kind not in constructors:
            raise DnsError(f"mesh.configuration.kind must be one of "
                           f"{sorted(set(spheres.LATTICE_ALIASES) | set(constructors))}, got {kind!r}")
        return constructors[kind](**spec)
    except TypeError as err:
        raise DnsError(f"mesh.configuration for kind {kind!r}: {err}") from None
