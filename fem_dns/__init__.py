"""Resolved-particle DNS with dolfinx 0.5: Stokes and Oldroyd-B (log-conformation, DEVSS) flow
through sphere arrays, per-sphere forces and the dimensionless drag of DESIGN.md section 2."""
import logging as _logging

__version__ = "0.1.0"

#: The console handler of the root logger. FFCx compiles each new form through cffi, whose
#: distutils build lowers the root logger to INFO and logs every gcc command line; a handler held
#: at WARNING keeps those off the console (``fem-dns --verbose`` lowers it). Installed before FFCx
#: is imported, so that FFCx's own ``logging.basicConfig()`` finds a handler and adds none.
console = _logging.StreamHandler()
console.setFormatter(_logging.Formatter(_logging.BASIC_FORMAT))
console.setLevel(_logging.WARNING)
if not _logging.getLogger().handlers:
    _logging.getLogger().addHandler(console)
