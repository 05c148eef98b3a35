"""Export a drag closure for other codes: a CSV grid of <F>(phi, Wi) and a JSON file dpm/ evaluates.

JSON (``format`` "vesuspend-drag-closure", ``version`` 1)::

    {"format": "vesuspend-drag-closure", "version": 1, "law": <name in closure.laws.LAWS>,
     "coefficients": {...}, "beta": 0.5, "normalisation": "...",
     "validity": {"phi": [lo, hi], "Wi": [lo, hi]}, "out_of_range": "error", "provenance": {...}}

:func:`load_closure` turns it back into a :class:`DragClosure`, whose ``evaluate`` is vectorised
(no Python loop over particles) and applies the out-of-range policy, counting the points it met.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from vesuspend.provenance import atomic_write_json, atomic_write_text, provenance

from .laws import get_law
from .validation import (PHI_RANDOM_CLOSE_PACKING, ClosureError, ClosureInputError, apply_validity, check_beta,
                         check_policy, physical_arguments)

FORMAT = "vesuspend-drag-closure"
VERSION = 1
NORMALISATION = ("<F> = (1 - phi) <F_t,i> / (6 pi eta_0 a U): mean x-force per sphere over the Stokes drag, "
                 "U the superficial velocity (volumetric flux / total cross-section), a the sphere radius, "
                 "eta_0 = eta_s + eta_p; Wi = lambda U / a; beta = eta_s / eta_0 (DESIGN.md section 2)")


class ClosureFileError(ClosureError):
    """A closure JSON file that is not a readable vesuspend drag closure."""


def _check_validity(validity: dict) -> dict:
    """``{"phi": (lo, hi), "Wi": (lo, hi)}`` as float tuples, inside the physical range."""
    try:
        (phi_lo, phi_hi), (wi_lo, wi_hi) = (tuple(map(float, validity[k])) for k in ("phi", "Wi"))
    except (KeyError, TypeError, ValueError):
        raise ClosureInputError(f'validity must be {{"phi": [lo, hi], "Wi": [lo, hi]}}; got {validity!r}') from None
    if not (0.0 <= phi_lo <= phi_hi <= PHI_RANDOM_CLOSE_PACKING):
        raise ClosureInputError(f"validity phi range must satisfy 0 <= lo <= hi <= 0.637; got [{phi_lo}, {phi_hi}]")
    if not (0.0 <= wi_lo <= wi_hi < np.inf):
        raise ClosureInputError(f"validity Wi range must satisfy 0 <= lo <= hi < inf; got [{wi_lo}, {wi_hi}]")
    return {"phi": (phi_lo, phi_hi), "Wi": (wi_lo, wi_hi)}


class DragClosure:
    """A drag law with fixed coefficients, its validity range and an out-of-range policy.

    Parameters
    ----------
    law : str
        Name in :data:`closure.laws.LAWS`.
    coefficients : dict, optional
        Overrides of the law's default coefficients.
    beta : float
        Viscosity ratio eta_s / eta_0 in (0, 1]; a viscoelastic law only holds at its own beta.
    validity : dict, optional
        ``{"phi": (lo, hi), "Wi": (lo, hi)}``; default: the law's.
    policy : {"error", "clamp", "extrapolate"}
        What :meth:`evaluate` does with points outside ``validity``.

    Attributes
    ----------
    out_of_range_count : int
        Points met outside ``validity`` (clamped or extrapolated) since creation.
    evaluation_count : int
        Points evaluated since creation.
    """

    def __init__(self, law: str, coefficients: dict | None = None, beta: float = 0.5,
                 validity: dict | None = None, policy: str = "error"):
        spec = get_law(law)
        self.law = law
        self.coefficients = spec.resolve_coefficients(coefficients)
        self.beta = check_beta(beta)
        if spec.viscoelastic and self.beta != spec.beta:
            raise ClosureInputError(f"law {law!r} holds for beta = eta_s/eta_0 = {spec.beta} only; got beta = {beta}")
        self.validity = _check_validity(spec.validity if validity is None else validity)
        self.policy = check_policy(policy)
        self.out_of_range_count = 0
        self.evaluation_count = 0
        self._function = spec.function

    def evaluate(self, phi, Wi=0.0) -> np.ndarray:
        """<F>(phi, Wi), vectorised, with the physical checks and the out-of-range policy.

        Parameters
        ----------
        phi : array_like
            Solid volume fraction, 0 < phi < 0.637.
        Wi : array_like
            Weissenberg number lambda U / a, >= 0; broadcast against ``phi``.

        Returns
        -------
        numpy.ndarray
            Dimensionless mean drag (DESIGN.md section 2), the broadcast shape of (phi, Wi).

        Raises
        ------
        ClosureInputError
            phi, Wi outside the physical range or NaN.
        OutOfValidityError
            Points outside ``validity`` under the ``error`` policy (nothing is counted then).
        """
        phi, Wi = physical_arguments(phi, Wi)
        phi, Wi, n_outside = apply_validity(phi, Wi, self.validity, self.policy, self.law)
        self.out_of_range_count += n_outside
        self.evaluation_count += phi.size
        return self._function(phi, Wi, **self.coefficients)

    def report(self) -> str:
        """One line: how many evaluations fell outside the validity range, and what was done."""
        return (f"{self.law}: {self.out_of_range_count} of {self.evaluation_count} evaluation(s) outside "
                f"phi in [{self.validity['phi'][0]}, {self.validity['phi'][1]}], "
                f"Wi in [{self.validity['Wi'][0]}, {self.validity['Wi'][1]}] (policy: {self.policy})")

    def as_json(self, provenance_record: dict) -> dict:
        """The JSON document of the module docstring."""
        spec = get_law(self.law)
        return {"format": FORMAT, "version": VERSION, "law": self.law, "equation": spec.equation,
                "reference": spec.reference, "coefficients": self.coefficients, "beta": self.beta,
                "normalisation": NORMALISATION,
                "validity": {k: list(v) for k, v in self.validity.items()},
                "out_of_range": self.policy, "provenance": provenance_record}


def load_closure(path: str | Path, policy: str | None = None) -> DragClosure:
    """Read a closure JSON file written by :func:`export`.

    Parameters
    ----------
    path : path
        The JSON file.
    policy : {"error", "clamp", "extrapolate"}, optional
        Overrides the file's ``out_of_range`` policy.

    Raises
    ------
    ClosureFileError
        Unreadable file, wrong ``format`` or ``version``, missing field, unknown law.
    """
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except OSError as exc:
        raise ClosureFileError(f"cannot read closure file {path}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise ClosureFileError(f"closure file {path} is not JSON: {exc}") from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise ClosureFileError(f"closure file {path}: format must be {FORMAT!r}; got {found!r}")
    if document.get("version") != VERSION:
        raise ClosureFileError(f"closure file {path}: version {document.get('version')!r} is not supported "
                               f"(this code reads version {VERSION})")
    missing = [key for key in ("law", "coefficients", "beta", "validity", "out_of_range") if key not in document]
    if missing:
        raise ClosureFileError(f"closure file {path}: missing field(s) {', '.join(missing)}")
    if not isinstance(document["coefficients"], dict) or not isinstance(document["validity"], dict):
        raise ClosureFileError(f"closure file {path}: 'coefficients' and 'validity' must be JSON objects")
    try:
        return DragClosure(document["law"], document["coefficients"], document["beta"], document["validity"],
                           document["out_of_range"] if policy is None else policy)
    except ClosureInputError as exc:
        raise ClosureFileError(f"closure file {path}: {exc}") from None


def _grid(values, name: str) -> np.ndarray:
    grid = np.asarray(values, dtype=float)
    if grid.ndim != 1 or grid.size == 0 or not np.all(np.isfinite(grid)):
        raise ClosureInputError(f"{name} grid must be a non-empty 1-D list of finite numbers; got {values!r}")
    return grid


def export(law: str, coefficients: dict | None, phi_grid, Wi_grid, csv_path, json_path, *, beta: float = 0.5,
           policy: str = "error", validity: dict | None = None, extra_provenance: dict | None = None) -> dict:
    """Write the closure's <F> on the (phi, Wi) grid as CSV, and the closure itself as JSON.

    Parameters
    ----------
    law, coefficients, beta, validity
        As for :class:`DragClosure`.
    phi_grid, Wi_grid : array_like
        1-D grids of solid volume fraction and Weissenberg number (dimensionless).
    csv_path, json_path : path
        Outputs. The CSV has '#' header lines (law, coefficients at full precision, beta,
        normalisation, validity, out-of-range count, provenance as JSON) then columns
        ``phi,Wi,F``, one row per grid point, phi outer, Wi inner, 17 significant digits.
    policy : {"error", "clamp", "extrapolate"}
        For grid points outside the validity range; also stored in the JSON as its default.
    extra_provenance : dict, optional
        Added to the provenance record (e.g. what the coefficients were fitted to).

    Returns
    -------
    dict
        ``{"points": n, "out_of_range": n_outside, "csv": path, "json": path}``.

    Nothing is written when any argument is invalid.
    """
    start = time.perf_counter()
    closure = DragClosure(law, coefficients, beta, validity, policy)
    phi_mesh, wi_mesh = np.meshgrid(_grid(phi_grid, "phi"), _grid(Wi_grid, "Wi"), indexing="ij")
    drag = closure.evaluate(phi_mesh.ravel(), wi_mesh.ravel())
    record = provenance(law=law, coefficients=closure.coefficients, beta=closure.beta, policy=policy,
                        phi_grid=phi_mesh[:, 0].tolist(), Wi_grid=wi_mesh[0].tolist(),
                        out_of_range_points=closure.out_of_range_count, **(extra_provenance or {}),
                        wall_time_s=time.perf_counter() - start)
    document = closure.as_json(record)
    header = [f"vesuspend drag closure export (format {FORMAT} {VERSION}); JSON twin: {Path(json_path).name}",
              f"law: {law} ({document['equation']}); reference: {document['reference']}",
              f"coefficients: {json.dumps(closure.coefficients)}",
              f"beta: {closure.beta!r}",
              f"normalisation: {NORMALISATION}",
              f"validity: phi in {list(closure.validity['phi'])}, Wi in {list(closure.validity['Wi'])}",
              f"out_of_range: {closure.out_of_range_count} of {drag.size} grid points outside validity, "
              f"policy {policy}",
              f"provenance: {json.dumps(record, default=str)}"]
    body = "\n".join(f"{p!r},{w!r},{f!r}" for p, w, f in zip(phi_mesh.ravel().tolist(), wi_mesh.ravel().tolist(),
                                                            drag.tolist()))
    atomic_write_text(csv_path, "".join(f"# {line}\n" for line in header) + "phi,Wi,F\n" + body + "\n")
    atomic_write_json(json_path, document)
    return {"points": int(drag.size), "out_of_range": closure.out_of_range_count,
            "csv": str(csv_path), "json": str(json_path)}


def read_export_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (phi, Wi, F) columns of a CSV written by :func:`export`."""
    lines = [line for line in Path(path).read_text().splitlines() if line and not line.startswith("#")]
    if not lines or lines[0].split(",") != ["phi", "Wi", "F"]:
        raise ClosureFileError(f"{path}: not a closure export CSV (expected the columns phi,Wi,F)")
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    return data[:, 0], data[:, 1], data[:, 2]
