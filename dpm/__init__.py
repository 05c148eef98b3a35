"""Euler-Lagrange (DPM) settling on a Cartesian grid with Numba kernels, drag from the exported
closure. Never imports dolfinx."""
from pathlib import Path as _Path

from dpm._numba_cache import drop_stale_kernels as _drop_stale_kernels

__version__ = "0.1.0"

_drop_stale_kernels(_Path(__file__).resolve().parent)   # before any kernel module is imported
