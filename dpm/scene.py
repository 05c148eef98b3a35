"""Scene files (TOML): what a settling run is, with every default documented in one place.

:data:`SCHEMA` lists every section and key a scene may use, with its type, default (``REQUIRED``
when it has none) and meaning with units; ``dpm-settle keys`` prints it. A scene with an unknown
section or key, a value of the wrong type or a missing required value is rejected with a
:class:`SceneError` that names ``section.key``, before anything is built or written.

Free-form parts: ``[boundaries]`` maps faces ``x-, x+, y-, y+, z-, z+`` to tables ``{kind, flow_rate,
pressure}`` (see :class:`dpm.fluid.Boundary`); ``[collisions.parameters]`` goes to the collision
model named in ``collisions.model`` (which checks it); ``[[walls]]`` is the list of
:func:`dpm.walls.make_walls`.

Physics conventions: SI units; x along the flow (channel) or the axis (annulus), z up, gravity
``physics.gravity``. The relaxation time is either given (``fluid.relaxation_time``) or follows from
the elasticity number El = Wi / Re = lambda eta_0 / (rho l^2) on the scene's length scale l
(``fluid.elasticity_length``: W for the channel, a for the annulus).
"""
from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REQUIRED = object()
VEC3, INT3, BOOL3 = "float[3]", "int[3]", "bool[3]"
TIME_OR_STEADY = 'float|"steady"'


class SceneError(ValueError):
    """A scene file that cannot be run as written (names section.key and the valid range)."""


#: section -> key -> (type, default, meaning with units)
SCHEMA = {
    "scene": {
        "name": (str, REQUIRED, "short name of the scene"),
        "description": (str, "", "what the scene reproduces"),
    },
    "domain": {
        "lower": (VEC3, REQUIRED, "lower corner of the box, m"),
        "upper": (VEC3, REQUIRED, "upper corner of the box, m"),
        "cells": (INT3, REQUIRED, "grid cells per direction (nx, ny, nz)"),
        "periodic": (BOOL3, [False, False, False], "periodic directions"),
    },
    "fluid": {
        "density": (float, REQUIRED, "rho_f, kg/m^3"),
        "viscosity": (float, REQUIRED, "zero-shear viscosity eta_0 = eta_s + eta_p, Pa s"),
        "beta": (float, 1.0, "eta_s / eta_0 (0.5 in the seed's Oldroyd-B fluids; 1 = Newtonian)"),
        "elasticity_number": (float, 0.0, "El = Wi/Re = lambda eta_0 / (rho_f l^2); sets lambda unless "
                                          "relaxation_time is given"),
        "elasticity_length": (float, 0.0, "l of El, m (channel: width W; annulus: particle radius a)"),
        "relaxation_time": (float, -1.0, "lambda, s (negative: from elasticity_number)"),
        "inertia": (bool, False, "keep the convective term div(eps U U) (off where Re << 1)"),
        "polymer": (bool, False, "solve the Oldroyd-B polymer stress on the grid (needs lambda > 0, beta < 1)"),
        "stabilisation": (float, 1.0, "K >= 1 of the polymer force's both-sides diffusion: eta_s + K eta_p implicit, "
                                      "-K eta_p lap u explicit; the steady state does not depend on it, a larger K "
                                      "holds higher Wi and longer steps and slows elastic transients (dpm.fluid_polymer)"),
    },
    "physics": {
        "gravity": (VEC3, [0.0, 0.0, -9.81], "gravitational acceleration, m/s^2"),
        "mean_pressure_gradient": (VEC3, [0.0, 0.0, 0.0], "G of a periodic box, Pa/m (flow in +x needs G_x < 0)"),
        "balance_weight": (bool, False, "add to G the suspension's excess weight per volume (zero net force "
                                        "on a periodic box: hindered settling)"),
        "two_way": (bool, True, "particles act on the fluid (false: one-way coupling)"),
        "eps_min": (float, 0.3, "floor of the porosity seen by fluid and drag (floored nodes are counted)"),
    },
    "particles": {
        "diameter": (float, REQUIRED, "d, m"),
        "density": (float, REQUIRED, "rho_p, kg/m^3"),
        "placement": (str, "none", "initial particles: none | random | lattice (evenly spread, no overlaps)"),
        "count": (int, 0, "number of initial parcels"),
        "region": (str, "box", "where they are placed: box (region_lower..region_upper) | annulus"),
        "region_lower": (VEC3, None, "lower corner of the placement box, m (default: the domain's)"),
        "region_upper": (VEC3, None, "upper corner of the placement box, m (default: the domain's)"),
        "parcel_weight": (float, 1.0, "physical particles per parcel (MPPIC); 1 for DEM"),
        "seed": (int, 0, "random seed of the placement"),
    },
    "drag": {
        "model": (str, "closure", "closure | richardson_zaki | stokes (dpm.drag)"),
        "file": (str, "", "closure JSON from `drag-closure export` (relative to the scene file)"),
        "law": (str, "", "law the closure file must hold (e.g. seed_eq15)"),
        "policy": (str, "", "override of the file's out-of-range policy: error | clamp | extrapolate"),
        "n": (float, 4.65, "Richardson-Zaki exponent (model richardson_zaki)"),
        "weissenberg_scale": (str, "slip", "velocity scale of Wi per particle: slip (|U_f - v|) | shear (a gamma_dot)"),
    },
    "collisions": {
        "model": (str, "none", "none | mppic | dem_hertz (dpm.collisions)"),
        "parameters": (dict, {}, "the model's parameters (see its documentation; model none: wall_restitution)"),
    },
    "annulus": {
        "inner_radius": (float, REQUIRED, "R_i, m"),
        "outer_radius": (float, REQUIRED, "R_o, m"),
        "centre": (VEC3, [0.0, 0.0, 0.0], "a point on the axis, m"),
        "axis": (int, 0, "axis direction (0 = x)"),
    },
    "injection": {
        "face": (str, "x-", "inflow face the suspension enters through"),
        "volume_fraction": (float, REQUIRED, "phi_i of the injected suspension"),
        "parcel_weight": (float, 1.0, "physical particles per injected parcel"),
        "seed": (int, 0, "random seed of the injection positions"),
    },
    "time": {
        "dt": (float, REQUIRED, "fluid time step, s"),
        "end": (float, REQUIRED, "end time, s"),
    },
    "solver": {
        "method": (str, "auto", "fluid linear solver: auto | direct | fieldsplit | lsc"),
        "rtol": (float, 1e-8, "relative residual of the fluid solve"),
        "preconditioner_reuse": (int, 10, "steps a fieldsplit or lsc preconditioner is reused (output.checkpoint_every "
                                          "must be a multiple of it for a bit-identical resume)"),
        "sort_every": (int, 20, "steps between re-sorts of the parcels by cell, >= 1 (10-50 pays, DESIGN.md "
                                "section 5)"),
    },
    "output": {
        "every": (int, 10, "steps between diagnostics records"),
        "checkpoint_every": (int, 100, "steps between checkpoints"),
        "figures": (bool, True, "write eps_f(x, z) and h(x) figures at the end"),
        "bed_window": (float, 0.0, "length of the eps_bar window of Eq. 20, m (0: the box height)"),
        "vtk": (bool, False, "write particles (.vtp) and grid fields (.vtr) for ParaView at every output step, "
                             "with .pvd time series (dpm.vtk)"),
        "vtk_every": (int, 0, "steps between VTK frames, a multiple of output.every (0: every output step); the "
                              "step the inflow stops and the last step are written too, so that a long run keeps "
                              "the states its bed heights are read from without a frame every record"),
    },
    "stop": {
        "flow_stop": (TIME_OR_STEADY, None, "when the inflow stops: a time, s, or \"steady\" (when the steady "
                                            "criterion is met); unset: never. Afterwards every inflow face carries "
                                            "zero flow and nothing is injected; the outflow stays open"),
        "steady_station": (float, None, "x of the steady criterion's h, m (default: 0.67 of the box length from "
                                        "x-, the seed's x = 0.67 m); at least output.bed_window / 2 from the ends"),
        "steady_tolerance": (float, None, "steady criterion: largest change of h at the station, averaged over "
                                          "steady_window, from one window to the next, m (default: half a cell "
                                          "height)"),
        "steady_window": (float, None, "steady criterion: the averaging window of h, s, in whole output intervals "
                                       "(default: 20 of them, 20 output.every time.dt)"),
        "rest_speed_fraction": (float, None, "rest criterion: the particle speed of rest_measure below this "
                                             "fraction of U_Stokes = (rho_p - rho_f) |g| d^2 / (18 eta_0), in "
                                             "(0, 1); the run ends when it is met (time.end stays the cap); "
                                             "unset: no criterion"),
        "rest_measure": (str, "max_speed", "the speed the rest criterion bounds: max_speed (largest |v|; DEM) | "
                                           "mean_settling (mean velocity along gravity; collision-free "
                                           "beds, whose parcel speeds keep a floor ~U_Stokes, dpm.stopping) | "
                                           "mean_displacement (mean displacement along gravity over the output "
                                           "interval, per s; MPPIC beds, whose packing moves positions, not "
                                           "velocities)"),
        "rest_window": (float, 0.0, "time over which the rest criterion must hold at every output record, s "
                                    "(0: one record)"),
        "rest_after": (float, 0.0, "earliest time the rest criterion is checked, s (never before the flow stop)"),
    },
}
FREE_SECTIONS = ("boundaries", "walls")
OPTIONAL_SECTIONS = ("annulus", "injection", "boundaries", "walls", "particles", "stop")


@dataclass
class Scene:
    """A checked scene: ``values[section][key]`` with every default filled in."""

    values: dict
    path: Path | None = None

    def __getitem__(self, section):
        return self.values[section]

    def has(self, section) -> bool:
        return section in self.values

    @property
    def name(self) -> str:
        return self.values["scene"]["name"]


def load_scene(path) -> Scene:
    """Read and check a scene file."""
    path = Path(path)
    try:
        document = tomllib.loads(path.read_text())
    except OSError as exc:
        raise SceneError(f"cannot read scene file {path}: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"scene file {path} is not valid TOML: {exc}") from None
    return check_scene(document, path)


def check_scene(document: dict, path=None) -> Scene:
    """Fill defaults and check every key's presence and type (module docstring)."""
    values = {}
    for section in document:
        if section not in SCHEMA and section not in FREE_SECTIONS:
            raise SceneError(f"unknown section [{section}]; sections are {sorted(list(SCHEMA) + list(FREE_SECTIONS))}")
    for section, keys in SCHEMA.items():
        given = document.get(section)
        if given is None:
            if section in OPTIONAL_SECTIONS:
                continue
            given = {}
        if not isinstance(given, dict):
            raise SceneError(f"[{section}] must be a table")
        for key in given:
            if key not in keys:
                raise SceneError(f"unknown key {section}.{key}; [{section}] takes {sorted(keys)}")
        values[section] = {key: _checked(section, key, spec, given.get(key, spec[1]))
                           for key, spec in keys.items()}
    values["boundaries"] = _checked_boundaries(document.get("boundaries", {}))
    walls = document.get("walls", [])
    if not isinstance(walls, list) or not all(isinstance(w, dict) for w in walls):
        raise SceneError("walls must be an array of tables ([[walls]])")
    values["walls"] = walls
    return Scene(values, path)


def _checked(section, key, spec, value):
    kind, default, _ = spec
    name = f"{section}.{key}"
    if value is REQUIRED:
        raise SceneError(f"missing value {name} ({spec[2]})")
    if value is None:
        return None
    if kind == TIME_OR_STEADY:
        if value == "steady":
            return value
        kind = float
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{name} must be a number ({spec[2]}), got {value!r}")
        return float(value)
    if kind in (int, bool, str, dict):
        ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
        if not ok:
            raise SceneError(f"{name} must be of type {kind.__name__} ({spec[2]}), got {value!r}")
        return value
    element = {VEC3: float, INT3: int, BOOL3: bool}[kind]
    if not isinstance(value, list) or len(value) != 3:
        raise SceneError(f"{name} must be a list of 3 values ({spec[2]}), got {value!r}")
    return [_checked(section, f"{key}[{i}]", (element, default, spec[2]), v) for i, v in enumerate(value)]


BOUNDARY_KEYS = {"kind": (str, REQUIRED, "wall | inflow | outflow | periodic"),
                 "flow_rate": (float, 0.0, "suspension flow rate through an inflow face, m^3/s"),
                 "pressure": (float, 0.0, "dynamic pressure at an outflow face, Pa")}


def _checked_boundaries(table):
    from dpm.fluid import FACES

    if not isinstance(table, dict):
        raise SceneError("[boundaries] must be a table of faces")
    out = {}
    for face, spec in table.items():
        if face not in FACES:
            raise SceneError(f"unknown face boundaries.{face}; faces are {FACES}")
        if not isinstance(spec, dict):
            raise SceneError(f"boundaries.{face} must be a table {{kind = ...}}")
        for key in spec:
            if key not in BOUNDARY_KEYS:
                raise SceneError(f"unknown key boundaries.{face}.{key}; takes {sorted(BOUNDARY_KEYS)}")
        out[face] = {k: _checked(f"boundaries.{face}", k, s, spec.get(k, s[1])) for k, s in BOUNDARY_KEYS.items()}
    return out


def describe_schema() -> str:
    """Every section and key with its type, default and meaning (for ``dpm-settle keys``)."""
    lines = []
    for section, keys in SCHEMA.items():
        lines.append(f"[{section}]" + ("  (optional)" if section in OPTIONAL_SECTIONS else ""))
        for key, (kind, default, doc) in keys.items():
            shown = "required" if default is REQUIRED else f"default {default!r}"
            lines.append(f"  {key:24s} {getattr(kind, '__name__', kind):9s} {shown:22s} {doc}")
    from dpm.collisions import available, parameter_docs
    for model in available():
        lines.append(f"[collisions.parameters]  (collisions.model = \"{model}\")")
        for key, default, kind, doc in parameter_docs(model):
            lines.append(f"  {key:24s} {kind:22s} default {default!r:14s} {doc}")
    lines.append("[boundaries]  (optional) face = {kind, flow_rate (m^3/s), pressure (Pa)}; faces x-, x+, y-, y+, z-, z+")
    lines.append("[[walls]]     (optional) {type = plane | cylinder, ...} (dpm.walls)")
    return "\n".join(lines)


def scene_directory() -> Path:
    """The shipped scenes."""
    return Path(__file__).resolve().parent / "scenes"


def list_scenes():
    """(name, description, path) of every shipped scene."""
    out = []
    for path in sorted(scene_directory().glob("*.toml")):
        scene = load_scene(path)
        out.append((scene.name, scene["scene"]["description"], path))
    return out


def relaxation_time(fluid: dict) -> float:
    """lambda (s): given, or from El = lambda eta_0 / (rho_f l^2)."""
    if fluid["relaxation_time"] >= 0:
        return fluid["relaxation_time"]
    if fluid["elasticity_number"] < 0:
        raise SceneError(f"fluid.elasticity_number must be >= 0, got {fluid['elasticity_number']}")
    if fluid["elasticity_number"] > 0 and not fluid["elasticity_length"] > 0:
        raise SceneError("fluid.elasticity_length must be > 0 m when fluid.elasticity_number > 0")
    return fluid["elasticity_number"] * fluid["density"] * fluid["elasticity_length"] ** 2 / fluid["viscosity"]


def annulus_solid(spec: dict):
    """``solid(x, y, z)``: signed distance (m) to the walls of the annulus R_i <= r <= R_o around the
    scene's axis, positive inside the annulus (the fluid), negative in the walls."""
    axis, centre = spec["axis"], np.asarray(spec["centre"], float)
    ri, ro = spec["inner_radius"], spec["outer_radius"]
    if not 0 < ri < ro:
        raise SceneError(f"annulus radii must satisfy 0 < inner_radius < outer_radius, got {ri}, {ro}")
    if axis not in (0, 1, 2):
        raise SceneError(f"annulus.axis must be 0, 1 or 2, got {axis}")
    across = [a for a in range(3) if a != axis]

    def solid(*coords):
        r = np.hypot(coords[across[0]] - centre[across[0]], coords[across[1]] - centre[across[1]])
        return np.minimum(r - ri, ro - r)
    return solid


# ---- building the run ----------------------------------------------------------------------------
@dataclass
class Run:
    """What a scene builds: the solver, the initial state and the run settings."""

    scene: Scene
    solver: object
    state: object
    dt: float
    end: float
    stop: object = None             # dpm.stopping.StopCriteria, or None without a [stop] section


def build(scene: Scene) -> Run:
    """The solver and initial state a checked scene describes; raises a ValueError subclass (with
    the parameter's name) for anything that cannot run, before any output exists."""
    from dpm.collisions import make_collision_model
    from dpm.drag import make_drag_model
    from dpm.fluid import Boundary, FluidProblem, FluidProperties, FluidSolver
    from dpm.grid import Grid
    from dpm.injection import Injector
    from dpm.simulation import SettlingProblem, SettlingSolver
    from dpm.walls import Cylinder, Walls, make_walls

    dom, fl, ph = scene["domain"], scene["fluid"], scene["physics"]
    grid = Grid.from_box(dom["lower"], dom["upper"], dom["cells"], dom["periodic"])
    lam = relaxation_time(fl)
    if not 0 < fl["beta"] <= 1:
        raise SceneError(f"fluid.beta must be in (0, 1], got {fl['beta']}")
    fluid = FluidProperties(fl["density"], fl["beta"] * fl["viscosity"], (1 - fl["beta"]) * fl["viscosity"], lam,
                            inertia=fl["inertia"], polymer=fl["polymer"], stabilisation=fl["stabilisation"])
    boundaries = {face: Boundary(b["kind"], flow_rate=b["flow_rate"], pressure=b["pressure"])
                  for face, b in scene["boundaries"].items()}
    injection = scene.values.get("injection")
    if injection is not None:
        face = injection["face"]
        if face not in boundaries or boundaries[face].kind != "inflow":
            raise SceneError(f"injection.face {face!r} must be an inflow face in [boundaries]")
        boundaries[face] = Boundary("inflow", flow_rate=boundaries[face].flow_rate,
                                    volume_fraction=injection["volume_fraction"])
    solid, walls = None, box_walls(grid, boundaries) + make_walls(scene["walls"])
    if scene.has("annulus"):
        an = scene["annulus"]
        solid = annulus_solid(an)
        axis = tuple(np.eye(3)[an["axis"]])
        walls = walls + Walls([Cylinder(tuple(an["centre"]), axis, an["inner_radius"], inside=False),
                               Cylinder(tuple(an["centre"]), axis, an["outer_radius"], inside=True)])
    check_memory(scene, grid)
    particles = initial_particles(scene, grid)
    gradient = np.asarray(ph["mean_pressure_gradient"], float)
    if ph["balance_weight"]:
        box = float(np.prod(grid.upper - np.asarray(grid.origin)))
        excess = (particles.parcel_mass - fl["density"] * particles.parcel_volume).sum()
        gradient = gradient + excess / box * np.asarray(ph["gravity"])
    problem = FluidProblem(grid, fluid, boundaries, tuple(gradient), solid)
    dr = scene["drag"]
    drag_parameters = {"closure": dict(file=dr["file"], law=dr["law"], policy=dr["policy"] or None,
                                       base_dir=scene.path.parent if scene.path else None),
                       "richardson_zaki": dict(n=dr["n"]), "stokes": {}}.get(dr["model"], {})
    drag = make_drag_model(dr["model"], **drag_parameters)
    collisions = make_collision_model(scene["collisions"]["model"], walls, **scene["collisions"]["parameters"])
    injector = None
    if injection is not None:
        pa = scene["particles"] if scene.has("particles") else None
        if pa is None:
            raise SceneError("[injection] needs [particles] (diameter, density)")
        injector = Injector(grid, injection["face"], boundaries[injection["face"]].flow_rate,
                            injection["volume_fraction"], pa["diameter"], pa["density"],
                            injection["parcel_weight"], injection["seed"])
    settling = SettlingProblem(problem, tuple(ph["gravity"]), drag, collisions, dr["weissenberg_scale"], injector,
                               ph["eps_min"], ph["two_way"])
    t = scene["time"]
    if not t["dt"] > 0 or not t["end"] > 0:
        raise SceneError(f"time.dt and time.end must be > 0 s, got {t['dt']}, {t['end']}")
    collisions.prepare(particles, grid, t["dt"])
    sv = scene["solver"]
    out = scene["output"]
    for key in ("every", "checkpoint_every"):
        if out[key] < 1:
            raise SceneError(f"output.{key} must be >= 1 step, got {out[key]}")
    if out["vtk_every"] < 0 or out["vtk_every"] % out["every"]:
        raise SceneError(f"output.vtk_every ({out['vtk_every']}) must be 0 or a positive multiple of output.every "
                         f"({out['every']}): frames are written at diagnostics records")
    if sv["preconditioner_reuse"] < 1 or out["checkpoint_every"] % sv["preconditioner_reuse"]:
        raise SceneError(f"output.checkpoint_every ({out['checkpoint_every']}) must be a multiple of "
                         f"solver.preconditioner_reuse ({sv['preconditioner_reuse']}, >= 1)")
    solver = SettlingSolver(settling, FluidSolver(problem, method=sv["method"], rtol=sv["rtol"],
                                                  preconditioner_reuse=sv["preconditioner_reuse"]),
                            sort_every=sv["sort_every"])
    stop = stop_criteria(scene, grid, boundaries, particles)
    return Run(scene, solver, solver.initial_state(particles), t["dt"], t["end"], stop)


def bed_window(scene: Scene, grid) -> float:
    """The Eq. 20 window (m): output.bed_window, or the box height where that is 0."""
    return scene["output"]["bed_window"] or float(grid.upper[2] - grid.origin[2])


def flowing_level(scene: Scene, grid, initial_volume: float) -> float:
    """eps_bar level of the flowing bed height h: 1 - phi_i, with phi_i injected or that of the
    initial particles (volume ``initial_volume``, m^3) spread over the box."""
    injection = scene.values.get("injection")
    box = float(np.prod(grid.upper - np.asarray(grid.origin)))
    return 1.0 - (injection["volume_fraction"] if injection else initial_volume / box)


def stokes_velocity(scene: Scene) -> float:
    """U_Stokes = (rho_p - rho_f) |g| d^2 / (18 eta_0) of the scene's particles, m/s."""
    pa, fl = scene["particles"], scene["fluid"]
    g = float(np.linalg.norm(scene["physics"]["gravity"]))
    return (pa["density"] - fl["density"]) * g * pa["diameter"] ** 2 / (18 * fl["viscosity"])


def stop_criteria(scene: Scene, grid, boundaries, particles):
    """The :class:`dpm.stopping.StopCriteria` of ``[stop]`` (None without it), every key checked
    against what it could ever meet."""
    from dpm.stopping import StopCriteria

    if not scene.has("stop"):
        return None
    st, t, out = scene["stop"], scene["time"], scene["output"]
    end, dt, every = t["end"], t["dt"], out["every"]
    inflow = [f for f, b in boundaries.items() if b.kind == "inflow" and b.flow_rate > 0]
    flow_stop = st["flow_stop"]
    if flow_stop is not None and not inflow:
        raise SceneError(f"stop.flow_stop = {flow_stop!r} needs an inflow face with flow_rate > 0 in [boundaries]: "
                         f"this scene has no inflow to stop")
    if isinstance(flow_stop, float) and not 0 < flow_stop < end:
        raise SceneError(f"stop.flow_stop = {flow_stop} s must lie in (0, time.end = {end}) s: the flow would "
                         f"never stop before the run ends")
    steady_keys = [k for k in ("steady_station", "steady_tolerance", "steady_window") if st[k] is not None]
    if steady_keys and not inflow:
        raise SceneError(f"stop.{steady_keys[0]}: a steady criterion needs an inflow face with flow_rate > 0 in "
                         f"[boundaries]; this scene has no inflow")
    window = bed_window(scene, grid)
    lower, upper = float(grid.origin[0]), float(grid.upper[0])
    station = lower + 0.67 * (upper - lower) if st["steady_station"] is None else st["steady_station"]
    tolerance = 0.5 * grid.spacing[2] if st["steady_tolerance"] is None else st["steady_tolerance"]
    steady_window = 20 * every * dt if st["steady_window"] is None else st["steady_window"]
    if inflow:
        if not lower + window / 2 <= station <= upper - window / 2:
            raise SceneError(f"stop.steady_station = {station} m must lie in [{lower + window / 2}, "
                             f"{upper - window / 2}] m: inside the box, at least output.bed_window / 2 = "
                             f"{window / 2} m from its ends")
        if not tolerance > 0:
            raise SceneError(f"stop.steady_tolerance must be > 0 m, got {tolerance}")
        if not every * dt <= steady_window < end / 2:
            raise SceneError(f"stop.steady_window = {steady_window} s must lie in [{every * dt}, {end / 2}) s: at "
                             f"least one output interval (output.every time.dt), and two windows before time.end")
    rest_speed, fraction = None, st["rest_speed_fraction"]
    if fraction is not None:
        if not 0 < fraction < 1:
            raise SceneError(f"stop.rest_speed_fraction = {fraction} can never be met as a rest criterion: it must "
                             f"lie in (0, 1) (of U_Stokes)")
        if inflow and flow_stop is None:
            raise SceneError(f"stop.rest_speed_fraction: the inflow through {inflow[0]} never stops (stop.flow_stop "
                             f"unset), so the bed never comes to rest; set stop.flow_stop")
        if not scene.has("particles"):
            raise SceneError("stop.rest_speed_fraction needs [particles] (diameter, density) for U_Stokes")
        u_stokes = stokes_velocity(scene)
        if not u_stokes > 0:
            raise SceneError(f"stop.rest_speed_fraction: the particles do not settle (U_Stokes = {u_stokes} m/s); "
                             f"particles.density must exceed fluid.density")
        rest_speed = fraction * u_stokes
        if st["rest_measure"] not in ("max_speed", "mean_settling", "mean_displacement"):
            raise SceneError(f"stop.rest_measure must be max_speed, mean_settling or mean_displacement, "
                             f"got {st['rest_measure']!r}")
        for key in ("rest_window", "rest_after"):
            if st[key] < 0:
                raise SceneError(f"stop.{key} must be >= 0 s, got {st[key]}")
        earliest = max(st["rest_after"], flow_stop if isinstance(flow_stop, float) else 0.0) + st["rest_window"]
        if not earliest < end:
            raise SceneError(f"stop.rest_after / rest_window: the rest criterion could first be met at {earliest} s, "
                             f"not before time.end = {end} s")
    level = flowing_level(scene, grid, float(particles.parcel_volume.sum()))
    return StopCriteria(grid, dt, every, flow_stop, bool(inflow), station, tolerance, steady_window, level, window,
                        rest_speed, st["rest_window"], st["rest_after"], st["rest_measure"],
                        tuple(scene["physics"]["gravity"]))


#: Resident bytes per parcel and per grid cell, upper bounds from the peak RSS of scenes run
#: here (NOTES.md, dpm): MPPIC 440 B a parcel (1.5M parcels), DEM 620 B a sphere in a dilute
#: annulus (more in a packed bed, whose neighbour list holds ~3 pairs a sphere); the fluid 5.4 kB
#: a cell on the channel's 80k cells and 17 kB on 640k (the preconditioner's fill grows).
BYTES_PER_PARCEL = {"dem_hertz": 2000, "mppic": 1000, "none": 600}
BYTES_PER_CELL = 20000


def memory_estimate(scene: Scene, grid) -> dict:
    """Peak memory a scene needs, bytes: the initial parcels plus all that the injection could add
    by ``time.end``, or by ``stop.flow_stop`` when that is a time (none leaving), on ``grid``.
    Returns {"parcels", "cells", "bytes"}."""
    parcels = scene["particles"]["count"] if scene.has("particles") else 0
    injection = scene.values.get("injection")
    if injection is not None and scene.has("particles"):
        pa = scene["particles"]
        flow = scene["boundaries"][injection["face"]]["flow_rate"]
        parcel_volume = np.pi / 6 * pa["diameter"] ** 3 * injection["parcel_weight"]
        stop = scene["stop"]["flow_stop"] if scene.has("stop") else None
        duration = min(stop, scene["time"]["end"]) if isinstance(stop, float) else scene["time"]["end"]
        if parcel_volume > 0:
            parcels += int(np.ceil(injection["volume_fraction"] * abs(flow) * duration / parcel_volume))
    per_parcel = BYTES_PER_PARCEL.get(scene["collisions"]["model"], max(BYTES_PER_PARCEL.values()))
    cells = int(np.prod(grid.shape))
    return {"parcels": parcels, "cells": cells, "bytes": parcels * per_parcel + cells * BYTES_PER_CELL}


def available_memory() -> int:
    """Memory this process may still use, bytes (MemAvailable of /proc/meminfo; physical memory
    where that cannot be read)."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def check_memory(scene: Scene, grid) -> None:
    """Refuse a scene whose :func:`memory_estimate` exceeds :func:`available_memory`."""
    need, have = memory_estimate(scene, grid), available_memory()
    if need["bytes"] > have:
        raise SceneError(f"the scene needs about {need['bytes'] / 2**30:.1f} GiB ({need['parcels']:.3g} parcels "
                         f"with particles.count and the injection to time.end, {need['cells']:.3g} cells of "
                         f"domain.cells) but {have / 2**30:.1f} GiB are available: lower particles.count, raise "
                         f"particles.parcel_weight or coarsen domain.cells")


def box_walls(grid, boundaries):
    """Contact planes on the box faces that are walls (not on periodic, inflow or outflow faces),
    normals pointing into the box."""
    from dpm.fluid import FACES
    from dpm.walls import Plane, Walls

    planes = []
    for axis in range(3):
        for side, corner in ((0, np.asarray(grid.origin)), (1, grid.upper)):
            kind = boundaries.get(FACES[2 * axis + side])
            if not grid.periodic[axis] and (kind is None or kind.kind == "wall"):
                normal = np.eye(3)[axis] * (1.0 if side == 0 else -1.0)
                planes.append(Plane(tuple(corner), tuple(normal)))
    return Walls(planes)


def initial_particles(scene: Scene, grid):
    """The parcels of ``[particles]`` (none if the scene has no such section)."""
    from dpm.particles import Particles

    if not scene.has("particles"):
        return Particles(np.zeros((0, 3)), 1.0, 1.0)
    pa = scene["particles"]
    for key in ("diameter", "density", "parcel_weight"):
        if not pa[key] > 0:
            raise SceneError(f"particles.{key} must be > 0, got {pa[key]}")
    lower = np.asarray(pa["region_lower"] or grid.origin, float)
    upper = np.asarray(pa["region_upper"] or grid.upper, float)
    if np.any(upper <= lower) or np.any(lower < np.asarray(grid.origin)) or np.any(upper > grid.upper):
        raise SceneError(f"particles.region_lower/upper {lower.tolist()}..{upper.tolist()} must be a box inside "
                         f"the domain {list(grid.origin)}..{grid.upper.tolist()}")
    if pa["region"] not in ("box", "annulus"):
        raise SceneError(f"particles.region must be box or annulus, got {pa['region']!r}")
    if pa["region"] == "annulus" and not scene.has("annulus"):
        raise SceneError("particles.region = annulus needs an [annulus] section")
    r = 0.5 * pa["diameter"]
    solid = annulus_solid(scene["annulus"]) if pa["region"] == "annulus" else None

    def inside(x):  # centre at least one radius from the region's boundary
        ok = np.all((x >= lower + r) & (x <= upper - r), axis=1)
        if solid is not None:
            ok &= solid(*x.T) >= r
        return ok

    rng = np.random.default_rng(pa["seed"])
    n = pa["count"]
    if pa["placement"] == "none" or n == 0:
        x = np.zeros((0, 3))
    elif pa["placement"] == "random":
        chunks, found = [], 0
        while found < n:
            trial = lower + rng.random((2 * n, 3)) * (upper - lower)
            trial = trial[inside(trial)]
            chunks.append(trial)
            found += len(trial)
        x = np.concatenate(chunks)[:n]
    elif pa["placement"] == "lattice":
        x = _lattice(lower, upper, n, pa["diameter"], inside, rng)
    else:
        raise SceneError(f"particles.placement must be none, random or lattice, got {pa['placement']!r}")
    return Particles(x, pa["diameter"], pa["density"], weight=pa["parcel_weight"])


def _lattice(lower, upper, n, d, inside, rng):
    """n points evenly spread (a cubic lattice, jittered without overlap) over the region."""
    volume_fraction_inside = inside(lower + rng.random((20000, 3)) * (upper - lower)).mean()
    spacing = (np.prod(upper - lower) * volume_fraction_inside / n) ** (1 / 3)
    for _ in range(60):
        if spacing <= d * 1.01:
            break
        axes = [np.arange(lo + spacing / 2, hi, spacing) for lo, hi in zip(lower, upper)]
        points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        points = points + (rng.random(points.shape) - 0.5) * 0.5 * (spacing - d)
        points = points[inside(points)]
        if len(points) >= n:
            return points[np.sort(rng.choice(len(points), n, replace=False))]
        spacing *= 0.98
    raise SceneError(f"particles.count = {n} does not fit the region without overlap at d = {d} m")
