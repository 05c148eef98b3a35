"""When a settling run stops its inflow and when it ends (the seed's h under steady flow, then h0
after the flow ceases and the bed collapses).

- **Flow stop** at a given time, or when the steady criterion is met. From the next step on every
  inflow face carries zero flow rate and nothing is injected; the outflow face stays open.
- **Steady criterion**: the flowing bed height h at x = ``station`` (eps_bar of Eq. 20 over the
  window ``bed_window`` crossing ``level`` = 1 - phi_i), averaged over the output records of the
  last ``window`` seconds, differs from its average over the ``window`` before by at most
  ``tolerance``, with a bed there (0 < h) at every one of those records; ``window`` is rounded
  to whole output intervals. Averages, not single values: the suspension above the bed sits at
  the level itself, so single records spike upwards wherever it is a little denser (on a 10 cm
  piece of channel_el0, at its station, h sat at 0.70-0.75 mm with spikes to 1.9 mm in a third of
  the records, every 2 s over 200 s; the averages of 10 records moved by at most 0.23 mm). It is
  evaluated while the inflow runs; only ``flow_stop = "steady"`` makes it stop the flow.
- **Rest criterion**: a particle speed is below ``rest_speed`` (a fraction of U_Stokes) at every
  output record of the last ``rest_window`` seconds, counted from ``rest_after`` and never from
  before the flow stop. The run ends when it is met; the end time stays the cap. The speed is
  ``rest_measure = "max_speed"``, the largest |v| (DEM beds, which come to rest), or
  ``"mean_settling"``, the magnitude of the mean velocity along gravity, v . g / |g| averaged over
  the particles: zero once the particles' mean height stops changing. The second is for MPPIC parcels and
  collision-free particles: their beds have no yield stress and their speeds keep a floor of the
  order of U_Stokes long after the bed has settled (the isotropy model's fluctuations; a deposit
  next to an open outlet, held at one pressure over its height, draining out as a slow gravity
  current). Measured on channel_stop_short-like scenes, 40-100 s after the flow stop: the
  largest speed 0.6-2.6 U_Stokes and not falling, the mean settling velocity falling through
  10% to 0.4% of U_Stokes. ``"mean_displacement"`` is the mean displacement along gravity over
  the last output interval, per second, of the particles present at both records: the mean
  settling of the particles' motion rather than of their velocities. In an MPPIC bed they differ:
  the implicit packing moves positions beyond what carries a parcel's weight without changing its
  velocity, so the velocities keep a settling that the parcels do not make (channel_el0, 60-120 s
  after its flow stop: mean v_z -8 um/s, mean dz/dt -0.4 um/s, the bottom layer's +2.5 um/s
  against its v_z of -7 um/s).

Everything the criteria remember (the flow stop time, the times each was met, their history at
the output cadence and the bed profile h(x) at the flow stop) lives in ``SettlingState.stop``, so
it goes into the checkpoint and a resumed run decides exactly as the straight one.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dpm.diagnostics import bed_height_profile


def new_stop_record() -> dict:
    """The stop record of a run that has not stopped anything yet (times in s, nan: not yet)."""
    return {"flow_stop_time": float("nan"), "steady_time": float("nan"), "rest_time": float("nan"),
            "times": [], "h_station": [], "max_speed": [], "mean_settling": [], "mean_displacement": [],
            "h_at_stop": []}


@dataclass
class StopCriteria:
    """The flow stop and the steady and rest criteria of one scene (module docstring).

    Parameters
    ----------
    grid : Grid
    dt : float, s
        Fluid step: a flow stop time T takes effect after the step that ends nearest T.
    every : int
        Output cadence (steps) at which the criteria are evaluated.
    flow_stop : float, "steady" or None
        Stop time (s), the steady criterion, or never.
    steady : bool
        Whether the steady criterion is evaluated (the scene has an inflow).
    station, tolerance, window : float
        x of h (m), the largest change of its window average (m), the window (s).
    level, bed_window : float
        eps_bar level of h (1 - phi_i) and the Eq. 20 window (m).
    rest_speed : float or None
        Bound of the rest criterion's speed (m/s); None: no rest criterion.
    rest_window, rest_after : float, s
    rest_measure : {"max_speed", "mean_settling", "mean_displacement"}
        Which speed the rest criterion bounds (module docstring).
    gravity : (3,) m/s^2
    """

    grid: object
    dt: float
    every: int
    flow_stop: object = None
    steady: bool = False
    station: float = 0.0
    tolerance: float = 0.0
    window: float = 0.0
    level: float = 1.0
    bed_window: float = 0.0
    rest_speed: float | None = None
    rest_window: float = 0.0
    rest_after: float = 0.0
    rest_measure: str = "max_speed"
    gravity: tuple = (0.0, 0.0, -9.81)

    def after_step(self, state) -> bool:
        """Update ``state.stop`` after a step; True when the run is at rest and should end."""
        record, t = state.stop, state.time
        flowing = not np.isfinite(record["flow_stop_time"])
        if flowing and isinstance(self.flow_stop, float) and t >= self.flow_stop - 0.5 * self.dt:
            self._stop_flow(state)
            flowing = False
        if state.step % self.every:
            return False
        record["times"].append(t)
        measures = rest_measures(state.particles.v, self.gravity)
        measures["mean_displacement"] = (self._displacement_rate(state) if self.rest_measure == "mean_displacement"
                                         else float("nan"))
        for key, value in measures.items():
            # a record from before a measure existed: its earlier entries are unknown
            record.setdefault(key, [float("nan")] * (len(record["times"]) - 1)).append(value)
        if self.steady:
            record["h_station"].append(self.station_height(state.fluid.porosity))
            if flowing and np.isnan(record["steady_time"]) and self._steady_now(record):
                record["steady_time"] = t
                if self.flow_stop == "steady":
                    self._stop_flow(state)
                    flowing = False
        if self.rest_speed is None or (self.flow_stop is not None and flowing):
            return False
        since = max(self.rest_after, record["times"][0])
        if np.isfinite(record["flow_stop_time"]):
            since = max(since, record["flow_stop_time"])
        recent = _window(record["times"], since, self.rest_window, t)
        speeds = np.abs(record[self.rest_measure])      # nan (unknown) is never below the bound
        if recent is not None and np.all(speeds[recent] < self.rest_speed):
            record["rest_time"] = t
            return True
        return False

    def _displacement_rate(self, state) -> float:
        """Mean displacement along gravity (m/s) since the last record of the particles present at
        both; nan at the first record (or the first after resuming from a checkpoint without them).
        Remembers this record's positions in ``state.rest_positions``."""
        p = state.particles
        down = np.asarray(self.gravity, float) / np.linalg.norm(self.gravity)
        along = p.x @ down
        previous, state.rest_positions = state.rest_positions, {"time": state.time, "ids": p.ids.copy(),
                                                                "along": along}
        if previous is None or not state.time > previous["time"]:
            return float("nan")
        _, before, now = np.intersect1d(previous["ids"], p.ids, assume_unique=True, return_indices=True)
        if not len(now):
            return 0.0
        return float(np.mean(along[now] - previous["along"][before]) / (state.time - previous["time"]))

    def station_height(self, porosity) -> float:
        """h at the steady station (m above the bottom)."""
        return float(bed_height_profile(self.grid, porosity, self.level, self.bed_window, [self.station])[1][0])

    def _steady_now(self, record) -> bool:
        n = max(1, int(round(self.window / (self.every * self.dt))))
        h = np.asarray(record["h_station"][-2 * n:])
        if len(h) < 2 * n or not np.all(np.isfinite(h) & (h > 0)):
            return False
        return bool(abs(h[n:].mean() - h[:n].mean()) <= self.tolerance)

    def _stop_flow(self, state) -> None:
        state.stop["flow_stop_time"] = state.time
        state.stop["h_at_stop"] = bed_height_profile(self.grid, state.fluid.porosity, self.level,
                                                     self.bed_window)[1].tolist()


def rest_measures(v, gravity) -> dict:
    """``max_speed``, the largest |v|, and ``mean_settling``, the mean of v . g / |g|, of particle
    velocities ``v`` (n, 3), m/s (both 0 without particles)."""
    if not len(v):
        return {"max_speed": 0.0, "mean_settling": 0.0}
    down = np.asarray(gravity, float) / np.linalg.norm(gravity)
    return {"max_speed": float(np.sqrt(np.max(np.sum(v ** 2, axis=1)))), "mean_settling": float(np.mean(v @ down))}


def _window(times, since, window, t):
    """Mask of the records in ``[t - window, t]``, or None when that span starts before ``since``
    (times in s; a slack of 1e-9 t for the round-off of summed steps)."""
    slack = 1e-9 * max(abs(t), window)
    if t - window < since - slack:
        return None
    return np.asarray(times) >= t - window - slack
