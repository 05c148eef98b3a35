"""Helpers that every stage of vesuspend uses (meshes -> fem_dns -> closure -> dpm): provenance
records, atomic writes, and the published reference data shipped in ``vesuspend/data``.

It imports nothing heavier than the standard library, so ``dpm/`` and ``closure/`` may use it
without depending on gmsh, dolfinx or the meshing package."""
from pathlib import Path as _Path

DATA = _Path(__file__).resolve().parent / "data"
"""Published reference tables (CSV, each citing its source in its header lines)."""
