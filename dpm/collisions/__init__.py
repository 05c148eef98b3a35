"""Collision models, chosen by name from a scene: ``"none"``, ``"mppic"``, ``"dem_hertz"``.

Every model but ``"none"`` lives in its own module ``dpm/collisions/<name>.py`` defining ``MODEL``,
a subclass of :class:`CollisionModel`. Importing this package loads none of them:
:func:`make_collision_model` imports only the module a scene names, so adding a model touches one
file and a scene without collisions compiles and runs no collision kernel.

The contract with the simulation loop, once per fluid step::

    model = make_collision_model(name, walls, **params)     # params from the scene file
    model.prepare(particles, grid, dt)                       # before any output: rejects bad input
    drag = model.advance(particles, grid, forcing, dt)       # moves the particles over dt

``forcing`` is a :class:`ParticleForcing`, the fluid's pull on each parcel frozen over the step;
``drag`` (n, 3) is the drag force on each parcel averaged over the step (N): minus it, deposited
with :func:`dpm.kernels.deposit_mac`, is the particles' momentum source for the fluid (S_p, Eq. 19
up to the factor 1/(rho_f V_cell)), conservative to round-off.
"""
from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass

import numpy as np

from dpm import kernels
from dpm.walls import Walls, reflect


class CollisionModelError(ValueError):
    """An unknown model, a bad model parameter or a state a model cannot advance."""


@dataclass
class ParticleForcing:
    """What the fluid does to each parcel during one step (frozen over the step).

    Attributes
    ----------
    uf : (n, 3) float64, m/s
        Fluid velocity interpolated to the parcel.
    inv_tau : (n,) float64, 1/s
        Inverse drag response time; drag force = parcel mass * inv_tau * (uf - v). 0: no drag.
    accel : (n, 3) float64, m/s^2
        Every other acceleration: gravity with buoyancy, the pressure-gradient force.
    """

    uf: np.ndarray
    inv_tau: np.ndarray
    accel: np.ndarray

    @classmethod
    def still(cls, n, gravity=(0.0, 0.0, 0.0)):
        """No fluid motion and no drag: parcels fall ballistically under ``gravity`` (m/s^2)."""
        return cls(np.zeros((n, 3)), np.zeros(n), np.tile(np.asarray(gravity, np.float64), (n, 1)))


class CollisionModel:
    """``"none"``: parcels do not see each other; they only bounce off the walls.

    Parameters
    ----------
    walls : Walls, optional
        Walls the parcels bounce off (in addition to the grid's non-periodic box faces, which
        the simulation passes in as ``Walls.box(grid)``).
    wall_restitution : float
        Ratio of normal rebound to impact speed at walls, in [0, 1].
    """

    name = "none"

    def __init__(self, walls: Walls | None = None, wall_restitution: float = 0.0):
        if not 0.0 <= wall_restitution <= 1.0:
            raise CollisionModelError(f"{self.name}: wall_restitution must be in [0, 1], got {wall_restitution}")
        self.walls = walls if walls is not None else Walls()
        self.wall_restitution = float(wall_restitution)

    def prepare(self, particles, grid, dt: float) -> None:
        """Check the particles and step before a run; raises a ValueError subclass if unusable."""
        if not dt > 0:
            raise CollisionModelError(f"{self.name}: time step must be > 0 s, got {dt}")
        self.walls.check_particles(particles, max_overlap=0.5)

    def advance(self, particles, grid, forcing: ParticleForcing, dt: float) -> np.ndarray:
        """Move the parcels over ``dt`` (s); returns the mean drag force on each (n, 3), N."""
        drag = np.empty((particles.n, 3))
        kernels.push(particles.x, particles.v, forcing.uf, forcing.inv_tau, forcing.accel,
                     particles.parcel_mass, dt, True, drag)
        self.finish_step(particles, grid)
        return drag

    #: whether the model holds parcels at rest (then it defines :meth:`predict_held`)
    holds_parcels = False

    def predict_held(self, particles, grid, forcing: ParticleForcing, dt: float):
        """(n, 3) bool: the velocity components the model expects to hold at rest this step under
        ``forcing`` (the last step's fluid; :mod:`dpm.coupling`, "Held parcels"). Only models with
        ``holds_parcels``; ``"none"`` holds nothing."""
        raise NotImplementedError(f"{self.name} holds no parcels")

    #: whether the model adds an acceleration of its own to the push (then :meth:`packing_acceleration`
    #: gives it)
    packing_accelerates = False

    def packing_acceleration(self, particles, grid, forcing: ParticleForcing, dt: float):
        """Two (n, 3) arrays, m/s^2: the acceleration the model will add to every parcel this step
        under ``forcing`` (the last step's fluid), split into the part the fluid feels through the
        drag and the part that only moves the parcels (MPPIC's implicit packing), for the fluid
        coupling to take them into the drag and the volume flux; None: none (only models with
        ``packing_accelerates`` have one)."""
        return None

    def state_arrays(self) -> dict:
        """The model's own evolving state (contact springs, step counters) as named arrays, for a
        checkpoint; :meth:`restore` takes them back. Nothing for ``"none"``."""
        return {}

    def restore(self, arrays: dict) -> None:
        """Take back what :meth:`state_arrays` gave (after :meth:`prepare`)."""

    def finish_step(self, particles, grid) -> None:
        """Wall bounces and periodic wrapping after the parcels have moved."""
        if len(self.walls):
            reflect(self.walls.packed, particles.x, particles.v, particles.radius, self.wall_restitution)
        particles.wrap_periodic(grid)


def available() -> list[str]:
    """Names a scene may give as its collision model."""
    return ["none"] + sorted(m.name for m in pkgutil.iter_modules(__path__))


def parameter_docs(name: str) -> list[tuple[str, object, str, str]]:
    """(key, default, type and unit, meaning) of each ``[collisions.parameters]`` key of the model
    ``name``, from its class's signature and the numpy-style Parameters section of its docstring
    (for ``dpm-settle keys``; ``walls`` is the scene's, not a parameter)."""
    import inspect
    cls = CollisionModel if name == "none" else importlib.import_module(f"{__name__}.{name}").MODEL
    lines = inspect.getdoc(cls).splitlines()
    start = lines.index("Parameters") + 2
    docs, entry = {}, None
    for line in lines[start:]:
        if line and not line.startswith(" "):
            if " : " not in line:
                break
            keys, kind = line.split(" : ", 1)
            entry = [kind, ""]
            docs.update((key, entry) for key in keys.split(", "))     # "a, b : float" documents both
        elif entry is not None:
            entry[1] = (entry[1] + " " + line.strip()).strip()
    out = []
    for key, parameter in inspect.signature(cls).parameters.items():
        if key != "walls":
            kind, meaning = docs.get(key, ("", ""))
            out.append((key, parameter.default, kind, meaning))
    return out


def make_collision_model(name: str, walls: Walls | None = None, **params) -> CollisionModel:
    """The collision model registered as ``name``, built with the scene's ``params``."""
    if name == "none":
        cls = CollisionModel
    elif name in available():
        cls = importlib.import_module(f"{__name__}.{name}").MODEL
    else:
        raise CollisionModelError(f"collision model must be one of {available()}, got {name!r}")
    try:
        return cls(walls=walls, **params)
    except TypeError as exc:   # an unknown or missing parameter name
        raise CollisionModelError(f"collision model {name!r}: {exc}") from None
