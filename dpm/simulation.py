"""The Euler-Lagrange time loop: problem (what), solver (how), simulation (when: cadences, output).

- :class:`SettlingProblem`: the fluid problem, gravity, the drag model and its Wi scale, the
  collision model, injection and outlets. Knows nothing about time stepping.
- :class:`SettlingSolver`: advances a :class:`SettlingState` by one fluid step, fluid and particles
  coupled implicitly through :mod:`dpm.coupling`. Writes nothing.
- :class:`Simulation`: runs the solver to an end time; diagnostics and writers are attached with
  their own cadence (every so many steps); checkpoints (``.npz``, written atomically) let a run
  resume with bit-identical results; progress goes to a callback.

One step from t to t + dt (positions x at t):

1. stencils of the particles at x; porosity eps(x) on every lattice (Eq. 16 uses the change of eps
   since the last step);
2. drag coefficients from <F>(phi, Wi) with U_f and v of time t;
3. the fluid solve with the implicit drag terms (and the pressure-gradient force on the particles);
4. the particles move over dt in the new fluid velocity and pressure gradient (exactly integrated
   drag, collisions and walls by the collision model);
5. the difference between the drag the particles actually felt (collisions and sub-steps change it)
   and the drag the fluid was given is passed to the fluid in the next step, so the exchange
   balances to round-off over the run; components the collision model holds are coupled at rest
   instead and their difference is counted, not passed (:mod:`dpm.coupling`, "Held parcels");
6. outlet removal and inlet injection, both counted (no injection once the flow has stopped,
   :mod:`dpm.stopping`);
7. every ``sort_every`` steps the parcels are re-sorted by cell (DESIGN.md section 5: neighbours in
   space become neighbours in memory, which speeds every grid pass 2-3x). Deterministic (a stable
   counting sort at fixed steps) and counted; it changes only the order of round-off.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dpm.collisions import CollisionModel, ParticleForcing
from dpm.coupling import ParticleGrid, drag_coefficient, implicit_coupling, particle_force_on_fluid
from dpm.drag import DragModel, weissenberg
from dpm.fluid import FluidProblem, FluidSolver, FluidState
from dpm.particles import FLAG_LEFT_DOMAIN, Particles, held_components
from dpm.stopping import StopCriteria, new_stop_record


class SimulationInputError(ValueError):
    """A simulation set-up that cannot run (names the parameter and the valid range)."""


@dataclass
class SettlingProblem:
    """What is simulated.

    Parameters
    ----------
    fluid : FluidProblem
    gravity : (3,) m/s^2
    drag : DragModel
    collisions : CollisionModel
        From :func:`dpm.collisions.make_collision_model` (``"none"``, ``"mppic"``, ``"dem_hertz"``).
    weissenberg_scale : {"slip", "shear"}
        Velocity scale of Wi per particle (:func:`dpm.drag.weissenberg`).
    injector : dpm.injection.Injector or None
    eps_min : float
        Floor of the porosity seen by the fluid and the drag.
    two_way : bool
        Whether the particles act on the fluid (False: one-way coupling, the fluid ignores them).
    """

    fluid: FluidProblem
    gravity: tuple
    drag: DragModel
    collisions: CollisionModel = field(default_factory=CollisionModel)
    weissenberg_scale: str = "slip"
    injector: object = None
    eps_min: float = 0.3
    two_way: bool = True

    def __post_init__(self):
        if not 0.0 < self.eps_min < 1.0:
            raise SimulationInputError(f"coupling.eps_min must be in (0, 1), got {self.eps_min}")


#: the counters of a run, kept in its checkpoints (initial_volume is added at the start)
COUNTERS = {"initial": 0, "injected": 0, "removed": 0, "eps_floored": 0, "sorts": 0,
            "fluid_fallbacks": 0}    # steps whose lsc solve failed and were solved directly


@dataclass
class SettlingState:
    """Everything that evolves: fluid, particles, the deferred drag balance, the counters, and the
    record of the flow stop and the steady and rest criteria (:func:`dpm.stopping.new_stop_record`)."""

    fluid: FluidState
    particles: Particles
    step: int = 0
    deferred_force: list = None
    counters: dict = field(default_factory=lambda: dict(COUNTERS))
    exchanged_momentum: np.ndarray = field(default_factory=lambda: np.zeros(3))  # drag to the fluid, kg m/s
    drag_impulse: np.ndarray = field(default_factory=lambda: np.zeros(3))        # drag on the particles, kg m/s
    stop: dict = field(default_factory=new_stop_record)
    # drag the held components felt beyond what the fluid was given (dpm.coupling), kg m/s
    unbalanced_impulse: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # the particles at the last record, for the rest criterion's mean displacement (dpm.stopping)
    rest_positions: dict = None

    @property
    def time(self) -> float:
        return self.fluid.time

    @property
    def flow_stopped(self) -> bool:
        return bool(np.isfinite(self.stop["flow_stop_time"]))


class SettlingSolver:
    """Advances a :class:`SettlingState` by one coupled step (see the module docstring).

    Parameters
    ----------
    problem : SettlingProblem
    fluid_solver : FluidSolver, optional
    sort_every : int
        Steps between re-sorts of the parcels by cell (>= 1; 10-50 pays, DESIGN.md section 5).
    """

    def __init__(self, problem: SettlingProblem, fluid_solver: FluidSolver | None = None, sort_every: int = 20):
        if not (isinstance(sort_every, (int, np.integer)) and sort_every >= 1):
            raise SimulationInputError(f"solver.sort_every must be an integer >= 1 steps, got {sort_every!r}")
        self.problem = problem
        self.fluid_solver = fluid_solver or FluidSolver(problem.fluid)
        self.sort_every = int(sort_every)
        self._inflow_stopped = False

    def initial_state(self, particles: Particles) -> SettlingState:
        """Quiescent fluid whose porosity is that of ``particles``."""
        p = self.problem
        fluid = FluidState.at_rest(p.fluid)
        if p.two_way and particles.n:
            eps_c, eps_f, _ = ParticleGrid(p.fluid, particles.x).porosity(particles.parcel_volume, p.eps_min)
            fluid.porosity, fluid.porosity_faces = eps_c, eps_f
        zero = [np.zeros(l.size) for l in p.fluid.face_lattices]
        state = SettlingState(fluid, particles, deferred_force=zero)
        state.counters["initial"] = particles.n
        state.counters["initial_volume"] = float(particles.parcel_volume.sum())
        return state

    def step(self, state: SettlingState, dt: float) -> dict:
        """One step of ``dt`` (s), in place; returns the step's report."""
        p, fp = self.problem, self.problem.fluid
        if state.flow_stopped and not self._inflow_stopped:     # follows the state, also on a resume
            self.fluid_solver.stop_inflow()
            self._inflow_stopped = True
        parts = state.particles
        pg = ParticleGrid(fp, parts.x)
        mass, volume = parts.parcel_mass, parts.parcel_volume
        eps_c, eps_f, floored = pg.porosity(volume, p.eps_min)
        state.counters["eps_floored"] += floored
        eps_p = pg.cells.interpolate(eps_c)
        uf_old = pg.at_particles(state.fluid.velocity)
        wi = weissenberg(fp.fluid.relaxation_time, parts.radius, slip=uf_old - parts.v, scale=p.weissenberg_scale,
                         shear_rate=None if p.weissenberg_scale == "slip" else self._shear_rate(state, pg))
        F = p.drag.evaluate(1.0 - eps_p, wi)
        inv_tau = drag_coefficient(fp.fluid.zero_shear_viscosity, parts.d, eps_p, F, parts.weight) / mass
        buoyant = np.outer(1.0 - fp.fluid.density / parts.rho, p.gravity)
        solver = self.fluid_solver
        fallbacks = solver.fallbacks
        if p.two_way:
            model = p.collisions
            # the last step's forcing only for a model that predicts from it (its gradient costs 3 interpolations)
            last = (ParticleForcing(uf_old, inv_tau,
                                    buoyant - pg.at_particles(self._gradient(state.fluid)) / parts.rho[:, None])
                    if model.holds_parcels or model.packing_accelerates else None)
            held = self._held(state, last, dt) if model.holds_parcels else None
            packing = model.packing_acceleration(parts, fp.grid, last, dt) if model.packing_accelerates else None
            felt, shift = (0.0, None) if packing is None else packing
            coupling = implicit_coupling(pg, mass, volume, inv_tau, parts.v, buoyant + felt, dt, held, shift)
            fluid, report = solver.step(state.fluid, dt, eps_c, eps_f, coupling, state.deferred_force)
        else:
            coupling = None
            fluid, report = solver.step(state.fluid, dt)
        state.counters["fluid_fallbacks"] += solver.fallbacks - fallbacks
        gradient = self._gradient(fluid)
        forcing = ParticleForcing(pg.at_particles(fluid.velocity), inv_tau,
                                  buoyant - pg.at_particles(gradient) / parts.rho[:, None])
        drag = p.collisions.advance(parts, fp.grid, forcing, dt)
        state.drag_impulse = state.drag_impulse + drag.sum(axis=0) * dt
        if p.two_way:
            fixed = solver.fixed_nodes
            given = particle_force_on_fluid(coupling, fluid.velocity, gradient, fixed)
            if held is not None:     # held components: the drag they were given, theirs is not deferred
                exchanged = np.where(held, (mass * inv_tau)[:, None] * forcing.uf, drag)
                state.unbalanced_impulse = state.unbalanced_impulse + (drag - exchanged).sum(axis=0) * dt
                drag = exchanged
            felt = [np.where(fixed[c], 0.0, st.deposit(-drag[:, c])) for c, st in enumerate(pg.faces)]
            state.deferred_force = [f - g for f, g in zip(felt, given)]
            state.exchanged_momentum = state.exchanged_momentum + np.array([g.sum() for g in given]) * dt
        state.fluid = fluid
        state.step += 1
        removed = self._remove_outflow(parts)
        injected = p.injector.inject(parts, dt) if p.injector is not None and not state.flow_stopped else 0
        state.counters["removed"] += removed
        state.counters["injected"] += injected
        if state.step % self.sort_every == 0:
            parts.sort_by_cell(fp.grid)
            state.counters["sorts"] += 1
        return {"step": state.step, "time": fluid.time, "residual": report.residual,
                "iterations": report.iterations, "method": report.method, "volume_imbalance": report.volume_imbalance,
                "max_divergence": report.max_divergence, "removed": removed, "injected": injected,
                "particles": parts.n}

    def _held(self, state, forcing, dt):
        """(n, 3) bool: the components coupled as held at rest (:mod:`dpm.coupling`), those the
        collision model expects to hold under the last step's fluid (``forcing``) or held in its
        last step; None if none."""
        parts = state.particles
        predicted = self.problem.collisions.predict_held(parts, self.problem.fluid.grid, forcing, dt)
        held = predicted | held_components(parts.flags)
        return held if held.any() else None

    def _gradient(self, fluid):
        return [self.fluid_solver.pressure_gradient(fluid, c) for c in range(3)]

    def _shear_rate(self, state, pg):
        from dpm.fluid_polymer import shear_rate
        return pg.cells.interpolate(shear_rate(self.problem.fluid, state.fluid))

    def _remove_outflow(self, parts: Particles) -> int:
        """Remove parcels that left through an outflow face (the collision model's walls keep them
        in everywhere else)."""
        if not parts.n:
            return 0
        outside = (parts.flags & FLAG_LEFT_DOMAIN) != 0
        parts.flags[outside] &= ~FLAG_LEFT_DOMAIN
        grid = self.problem.fluid.grid
        lower, upper = np.asarray(grid.origin), grid.upper
        gone = np.zeros(parts.n, bool)
        for axis in range(3):
            for side in range(2):
                if self.problem.fluid.boundary(axis, side).kind == "outflow":
                    gone |= parts.x[:, axis] < lower[axis] if side == 0 else parts.x[:, axis] > upper[axis]
        return parts.remove(gone)


class Simulation:
    """Runs a solver with attached diagnostics and writers, checkpoints and progress.

    Parameters
    ----------
    solver : SettlingSolver
    state : SettlingState
    dt : float, s
    handlers : list of (every, callable)
        ``callable(state, report)`` is called every ``every`` steps (and after the last step).
    checkpoint : (every, path) or None
        Write a checkpoint every ``every`` steps (atomically).
    progress : callable or None
        ``progress(step, n_steps, state, report)`` after every step.
    stop : StopCriteria or None
        The flow stop and the steady and rest criteria; the run ends early once at rest.
    """

    def __init__(self, solver: SettlingSolver, state: SettlingState, dt: float, handlers=(), checkpoint=None,
                 progress=None, stop: StopCriteria | None = None):
        if not dt > 0:
            raise SimulationInputError(f"time.dt must be > 0 s, got {dt}")
        self.solver, self.state, self.dt = solver, state, dt
        self.handlers = list(handlers)
        self.checkpoint = checkpoint
        self.progress = progress
        self.stop = stop
        self.wall_time = 0.0

    def run(self, t_end: float) -> SettlingState:
        """Advance to ``t_end`` (s) in steps of dt (the last step ends exactly at the nearest
        multiple of dt), or until the rest criterion of ``stop`` is met."""
        n_steps = int(round(t_end / self.dt))
        start = time.perf_counter()
        report = {}
        while self.state.step < n_steps:
            report = self.solver.step(self.state, self.dt)
            at_rest = self.stop is not None and self.stop.after_step(self.state)
            last = at_rest or self.state.step == n_steps
            for every, handler in self.handlers:
                if self.state.step % every == 0 or last:
                    handler(self.state, report)
            if self.checkpoint is not None and (self.state.step % self.checkpoint[0] == 0 or last):
                save_checkpoint(self.checkpoint[1], self.state, self.solver.problem)
            if self.progress is not None:
                self.progress(self.state.step, n_steps, self.state, report)
            if at_rest:
                break
        self.wall_time += time.perf_counter() - start
        return self.state


_PARTICLE_ARRAYS = ("x", "v", "omega", "d", "rho", "weight", "ids", "flags")


def save_checkpoint(path, state: SettlingState, problem: SettlingProblem) -> None:
    """Everything needed to resume bit-identically, as one ``.npz`` written through a rename."""
    f = state.fluid
    arrays = {f"fluid_u{c}": f.velocity[c] for c in range(3)}
    arrays.update({f"fluid_eps{c}": f.porosity_faces[c] for c in range(3)})
    arrays.update({f"deferred{c}": state.deferred_force[c] for c in range(3)})
    arrays.update({"fluid_p": f.pressure, "fluid_eps": f.porosity, "fluid_time": np.array(f.time),
                   "step": np.array(state.step), "exchanged": state.exchanged_momentum,
                   "drag_impulse": state.drag_impulse,
                   "unbalanced_impulse": state.unbalanced_impulse,
                   "counters": np.array([state.counters[k] for k in sorted(state.counters)]),
                   "counter_names": np.array(sorted(state.counters)),
                   "next_id": np.array(state.particles.next_id), "p_epoch": np.array(state.particles.epoch),
                   "stop": np.array(json.dumps(state.stop))})
    if state.rest_positions is not None:
        arrays.update({f"rest_{k}": np.asarray(v) for k, v in state.rest_positions.items()})
    if f.polymer_stress is not None:
        arrays["fluid_tau"] = f.polymer_stress
    if f.predicted_porosity is not None:
        arrays["fluid_eps_predicted"] = f.predicted_porosity
    arrays.update({f"p_{name}": getattr(state.particles, name) for name in _PARTICLE_ARRAYS})
    arrays.update({f"collisions_{name}": a for name, a in problem.collisions.state_arrays().items()})
    if problem.injector is not None:
        arrays["injector"] = problem.injector.state_array()
    atomic_savez(path, **arrays)


def atomic_savez(path, **arrays) -> None:
    """``np.savez`` through a temporary file and a rename: never a half-written file."""
    atomic_file(path, lambda tmp: np.savez(tmp, **arrays))


def atomic_file(path, write) -> None:
    """Call ``write(tmp)`` on a temporary file next to ``path`` (same suffix), then rename it to
    ``path``; on any failure the temporary file is removed and ``path`` is untouched."""
    import os
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path, problem: SettlingProblem) -> SettlingState:
    """The state saved by :func:`save_checkpoint` (the problem must be the one it was saved with)."""
    with np.load(path) as z:
        if "p_epoch" not in z.files:
            raise SimulationInputError(f"checkpoint {path} predates the saved collision-model state and cannot "
                                       f"resume bit-identically; run again without --resume")
        fluid = FluidState([z[f"fluid_u{c}"] for c in range(3)], z["fluid_p"],
                           [z[f"fluid_eps{c}"] for c in range(3)], z["fluid_eps"],
                           z["fluid_tau"] if "fluid_tau" in z else None, float(z["fluid_time"]),
                           z["fluid_eps_predicted"] if "fluid_eps_predicted" in z else None)
        parts = Particles(z["p_x"], z["p_d"], z["p_rho"], v=z["p_v"], omega=z["p_omega"], weight=z["p_weight"])
        parts.ids, parts.flags = z["p_ids"].copy(), z["p_flags"].copy()
        parts.next_id, parts.epoch = int(z["next_id"]), int(z["p_epoch"])
        # a checkpoint from before a counter existed: it starts from 0 at the resume
        counters = {**COUNTERS, **{str(k): (float(v) if k == "initial_volume" else int(v))
                                   for k, v in zip(z["counter_names"], z["counters"])}}
        # a checkpoint from before the flow stop existed holds no stop record: nothing stopped yet,
        # and the criteria's history starts again at the resume
        stop = json.loads(str(z["stop"])) if "stop" in z.files else new_stop_record()
        state = SettlingState(fluid, parts, int(z["step"]), [z[f"deferred{c}"] for c in range(3)], counters,
                              z["exchanged"].copy(), z["drag_impulse"].copy(), stop,
                              z["unbalanced_impulse"].copy() if "unbalanced_impulse" in z.files else np.zeros(3),
                              {"time": float(z["rest_time"]), "ids": z["rest_ids"].copy(), "along": z["rest_along"].copy()}
                              if "rest_ids" in z.files else None)
        problem.collisions.restore({k[len("collisions_"):]: z[k] for k in z.files if k.startswith("collisions_")})
        if problem.injector is not None:
            problem.injector.restore(z["injector"])
    return state
