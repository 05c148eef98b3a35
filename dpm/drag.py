"""Drag on each particle: the closure's <F>(phi, Wi) and the Weissenberg number per particle.

DESIGN.md section 5: ``F_d,i = 3 pi eta_0 d eps (U_f - v_i) <F>(phi_local, Wi_i)`` with eps and
U_f interpolated to the particle. ``<F>`` comes from a drag model registered here by name:

``closure``
    The JSON file that ``drag-closure export`` writes (:func:`closure.export.load_closure`); the
    scene names the law it expects and the file must hold that law (any registered law).
``richardson_zaki``
    ``<F> = (1 - phi)^(1 - n)``, n = 4.65. In a zero-volume-flux suspension the force balance on a
    particle, with this module's drag and the pressure-gradient force of :mod:`dpm.fluid`, gives
    a settling velocity ``U_s (1 - phi) / <F>``; this law is the one for which that velocity is
    Richardson & Zaki's ``U_s (1 - phi)^n``. The fixed-bed laws of the closure (Carman, van der Hoef,
    the seed's Eq. 15) describe arrays held in place and hinder settling far more (van der Hoef
    gives 0.37 U_s at phi = 0.1 against R-Z's 0.61), which is why hindered-settling checks use this law.
``stokes``
    ``<F> = 1``: an isolated sphere (and, with ``oldroyd_b_single_sphere``, F0(Wi) of seed Eq. 14
    through the closure package).

Wi_i = lambda * scale / a, the velocity scale chosen by the scene: ``slip`` (|U_f - v_i|, the
default of DESIGN.md) or ``shear`` (a * gamma_dot, the local shear rate at the particle).

phi and Wi outside the law's physical range (phi >= 0.637 in a dense bed, phi <= 0 where no
particle is deposited) are clipped before evaluation and counted with the closure's own
out-of-range count; :meth:`DragModel.report` says how many.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: phi is clipped into [PHI_FLOOR, PHI_CEILING] before a law sees it (both ends counted)
PHI_FLOOR, PHI_CEILING = 1e-9, 0.63
WI_SCALES = ("slip", "shear")


class DragInputError(ValueError):
    """A drag model that cannot be set up as asked (names the parameter and the valid range)."""


class DragModel:
    """<F>(phi, Wi) with the count of evaluations outside the law's range.

    Parameters
    ----------
    name : str
        The registered model's name.
    function : callable
        ``function(phi, Wi) -> <F>`` on arrays.
    law : str
        The law actually evaluated (for the closure, the file's).
    counter : callable, optional
        Returns the law's own out-of-range count.
    """

    def __init__(self, name, function, law, counter=None, source=None):
        self.name, self.law, self.source = name, law, source
        self._function = function
        self._counter = counter or (lambda: 0)
        self.clipped = 0
        self.evaluations = 0

    def evaluate(self, phi, Wi) -> np.ndarray:
        """<F> at the particles' local phi and Wi (dimensionless)."""
        phi = np.asarray(phi, float)
        clipped = np.clip(phi, PHI_FLOOR, PHI_CEILING)
        self.clipped += int(np.count_nonzero(clipped != phi))
        self.evaluations += phi.size
        return np.asarray(self._function(clipped, np.asarray(Wi, float)), float)

    @property
    def out_of_range_count(self) -> int:
        """Evaluations outside the law's range: clipped here plus those the closure counted."""
        return self.clipped + int(self._counter())

    def report(self) -> dict:
        return {"model": self.name, "law": self.law, "source": self.source, "evaluations": self.evaluations,
                "out_of_range": self.out_of_range_count, "phi_clipped": self.clipped}


DRAG_MODELS = {}


def register(name):
    """Decorator: register a drag-model factory ``factory(**parameters) -> DragModel`` under ``name``."""
    def wrap(factory):
        DRAG_MODELS[name] = factory
        return factory
    return wrap


def make_drag_model(name: str, **parameters) -> DragModel:
    """The drag model ``name`` with its scene parameters."""
    if name not in DRAG_MODELS:
        raise DragInputError(f"drag.model must be one of {sorted(DRAG_MODELS)}, got {name!r}")
    try:
        return DRAG_MODELS[name](**parameters)
    except TypeError as exc:
        raise DragInputError(f"drag model {name!r}: {exc}") from None


@register("closure")
def _closure_model(file, law, policy=None, base_dir=None):
    """The exported closure file; ``law`` is the law the scene expects it to hold."""
    from closure.export import load_closure
    from closure.validation import ClosureError

    if not file:
        raise DragInputError("drag.file is missing: drag.model = 'closure' (the default) needs the closure JSON "
                             "written by `drag-closure export` (or `dpm-settle run --closure FILE`)")
    if not law:
        raise DragInputError("drag.law is missing: name the law the closure file must hold (e.g. 'seed_eq15')")
    path = Path(file)
    if base_dir is not None and not path.is_absolute():
        path = Path(base_dir) / path
    try:
        closure = load_closure(path, policy=policy)
    except ClosureError as exc:
        raise DragInputError(f"drag.file: {exc}") from None
    if closure.law != law:
        raise DragInputError(f"drag.law: the scene expects law {law!r} but {path} holds {closure.law!r}")
    return DragModel("closure", closure.evaluate, closure.law, lambda: closure.out_of_range_count, str(path))


@register("richardson_zaki")
def _richardson_zaki_model(n=4.65):
    """<F> = (1 - phi)^(1 - n): hindered settling U = U_s (1 - phi)^n (module docstring)."""
    if not 1.0 <= n <= 10.0:
        raise DragInputError(f"drag.n (Richardson-Zaki exponent) must be in [1, 10], got {n}")
    return DragModel("richardson_zaki", lambda phi, Wi: (1.0 - phi) ** (1.0 - n), f"richardson_zaki(n={n})")


@register("stokes")
def _stokes_model():
    """<F> = 1: Stokes drag on an isolated sphere."""
    return DragModel("stokes", lambda phi, Wi: np.ones_like(phi), "stokes")


def weissenberg(relaxation_time: float, radius, slip=None, shear_rate=None, scale: str = "slip"):
    """Wi_i = lambda U_i / a per particle (dimensionless).

    Parameters
    ----------
    relaxation_time : float, s
    radius : (n,) m
    slip : (n, 3) m/s
        U_f - v at the particles (``scale = "slip"``: U_i = |slip|).
    shear_rate : (n,) 1/s
        Local gamma_dot at the particles (``scale = "shear"``: U_i = a gamma_dot, Wi = lambda gamma_dot).
    """
    if scale == "slip":
        return relaxation_time * np.sqrt(np.einsum("ij,ij->i", slip, slip)) / radius
    if scale == "shear":
        return relaxation_time * np.asarray(shear_rate, float)
    raise DragInputError(f"drag.weissenberg_scale must be one of {WI_SCALES}, got {scale!r}")
