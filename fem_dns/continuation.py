"""Steady states of the Oldroyd-B problem: direct Newton, pseudo-time fallback, continuation in Wi.

How it is solved, not what (the forms are in ``viscoelastic_forms``, the problems in
``viscoelastic_channel`` / ``viscoelastic_tube``):

1. at each Wi try the steady equations (inv_dt = 0) by Newton from the last converged state;
2. if that fails, march in pseudo-time by backward Euler on Psi from dt = 0.1 (units a/U),
   doubling dt after each accepted step and dividing it by 4 after a rejected one (a rejected
   step is retried from the last accepted state, never kept); stop when the monitored quantity
   <F> changes by less than ``f_rtol`` relative over one relaxation time (Wi), then polish by a
   steady Newton solve;
3. if a target Wi cannot be reached, bisect the Wi step; below ``min_wi_step`` stop and say where
   and why (``ContinuationStopped``).

After each converged Wi the state is checkpointed (atomically); a run that is killed resumes from
its last converged Wi.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import json
import os
from pathlib import Path
import time

import numpy as np
from mpi4py import MPI

from fem_dns.errors import DnsError
from fem_dns.linear_solvers import ViscoelasticLinearSettings
from fem_dns.viscoelastic_newton import MonolithicNewton, NewtonSettings
from vesuspend.provenance import atomic_write_json


class ContinuationStopped(DnsError):
    """A requested Wi has no converged path from the last converged one.

    Attributes: ``last_converged_wi``, ``failed_wi``, ``reason`` and ``records`` (the converged
    states before the stop).
    """

    def __init__(self, last_converged_wi, failed_wi, reason, records):
        self.last_converged_wi = last_converged_wi
        self.failed_wi = failed_wi
        self.reason = reason
        self.records = records
        super().__init__(f"continuation in Wi stopped: converged up to Wi = {last_converged_wi:g}, "
                         f"no converged path to Wi = {failed_wi:g} ({reason})")


@dataclass
class SteadyStateSettings:
    """Pseudo-time and continuation controls (times in units of a/U)."""

    dt_initial: float = 0.1
    dt_min: float = 1e-4
    max_pseudo_steps: int = 300
    f_rtol: float = 1e-5
    min_wi_step: float = 0.02
    newton: NewtonSettings = field(default_factory=NewtonSettings)
    pseudo_newton: NewtonSettings = field(default_factory=lambda: NewtonSettings(max_iterations=8))
    linear: ViscoelasticLinearSettings = field(default_factory=ViscoelasticLinearSettings)


@dataclass
class ViscoelasticSystem:
    """The discrete problem handed to the solver.

    state, state_old : mixed Functions (current and last accepted pseudo-time state)
    params : ``viscoelastic_forms.Parameters`` (beta, Wi, inv_dt Constants)
    F, J : UFL residual and Jacobian; bcs : Dirichlet conditions
    monitor : callable() -> float, the quantity <F> (or K) the stopping rule watches
    spectrum : callable() -> dict, the eigenvalue range of c (``conformation_spectrum``)
    set_wi : optional callable(Wi) for Wi-dependent boundary data (an inflow Psi)
    mpc : optional dolfinx_mpc constraint (periodic box)
    constraint : optional ``viscoelastic_newton.ScalarConstraint`` (the driving G of a periodic
        box at prescribed U): its value is part of the state, restored and checkpointed with it
    """

    state: object
    state_old: object
    params: object
    F: object
    J: object
    bcs: list
    monitor: object
    spectrum: object
    set_wi: object = None
    mpc: object = None
    constraint: object = None

    def snapshot(self):
        """A copy of everything Newton changes: the state values and the constraint's scalar."""
        return (self.state.x.array.copy(),
                None if self.constraint is None else self.constraint.get())

    def restore(self, snapshot) -> None:
        values, g = snapshot
        self.state.x.array[:] = values
        if g is not None:
            self.constraint.set(g)


class SteadyStateSolver:
    """Advances a ``ViscoelasticSystem`` to steady states; prints progress; keeps histories."""

    def __init__(self, system: ViscoelasticSystem, settings: SteadyStateSettings | None = None,
                 log=print):
        self.system = system
        self.settings = settings or SteadyStateSettings()
        self.newton = MonolithicNewton(system.F, system.J, system.state, system.bcs,
                                       self.settings.newton, mpc=system.mpc,
                                       constraint=system.constraint, linear=self.settings.linear)
        self.log = log

    def _state_is_sane(self) -> bool:
        return bool(np.all(np.isfinite(self.system.state.x.array))) and self.system.spectrum()["finite"]

    def _steady_newton(self, history):
        self.system.params.inv_dt.value = 0.0
        self.newton.settings = self.settings.newton
        report = self.newton.solve()
        ok = report.converged and self._state_is_sane()
        history.append({"kind": "steady_newton", "converged": ok, "iterations": report.iterations,
                        "residuals": report.residuals, "reason": report.reason})
        return ok

    def _pseudo_time(self, Wi, history):
        """Backward Euler on Psi to the <F> stopping rule; False when dt falls below dt_min."""
        s = self.settings
        self.system.state_old.x.array[:] = self.system.state.x.array
        accepted = self.system.snapshot()
        dt, t = s.dt_initial, 0.0
        F_prev = self.system.monitor()
        # fewer iterations per step: a pseudo-time step that needs more is too long
        self.newton.settings = s.pseudo_newton
        for step in range(s.max_pseudo_steps):
            self.system.params.inv_dt.value = 1.0 / dt
            report = self.newton.solve()
            if not (report.converged and self._state_is_sane()):
                # rejected: retry from the last accepted state with dt / 4
                self.system.restore(accepted)
                history.append({"kind": "pseudo_step_rejected", "t": t, "dt": dt,
                                "reason": report.reason or "non-finite state"})
                dt /= 4
                if dt < s.dt_min:
                    return False, f"pseudo-time step fell below dt_min = {s.dt_min:g} at t = {t:.4g}"
                continue
            t += dt
            F_now = self.system.monitor()
            change = abs(F_now - F_prev) / max(abs(F_now), 1e-300) * (Wi / dt)
            history.append({"kind": "pseudo_step", "t": t, "dt": dt, "F": F_now,
                            "iterations": report.iterations, "residual": report.residuals[-1],
                            "relative_change_per_relaxation_time": change})
            self.system.state_old.x.array[:] = self.system.state.x.array
            accepted = self.system.snapshot()
            F_prev = F_now
            if step % 10 == 0:
                self.log(f"    pseudo-time t = {t:.4g}, dt = {dt:.3g}, <F> = {F_now:.6f}, "
                         f"change/relaxation time = {change:.2e}")
            if change < s.f_rtol:
                return True, ""
            dt *= 2
        return False, f"no steady state after {s.max_pseudo_steps} pseudo-time steps (t = {t:.4g})"

    def solve_at(self, Wi: float) -> dict:
        """Steady state at one Wi from the current state; raises nothing, returns a record with
        ``converged`` and the histories."""
        t0 = time.perf_counter()
        solves_before = self.newton.linear_solves
        log_before = len(self.newton.linear_log)
        self.system.params.Wi.value = float(Wi)
        if self.system.set_wi is not None:
            self.system.set_wi(Wi)
        history = []
        start = self.system.snapshot()
        ok = self._steady_newton(history)
        method, reason = "steady_newton", ""
        if not ok:
            self.system.restore(start)
            ok, reason = self._pseudo_time(Wi, history)
            method = "pseudo_time"
            # a failed polish leaves the last accepted pseudo-time state (Newton restores it)
            if ok and self._steady_newton(history):
                method = "pseudo_time+steady_newton"
        if not ok:
            self.system.restore(start)
        self.system.params.inv_dt.value = 0.0
        record = {"Wi": float(Wi), "converged": bool(ok), "method": method, "reason": reason,
                  "history": history, "wall_time_s": time.perf_counter() - t0,
                  "newton_iterations": sum(h.get("iterations", 0) for h in history),
                  "pseudo_steps": sum(h["kind"] == "pseudo_step" for h in history),
                  "linear_solves": self.newton.linear_solves - solves_before,
                  "ksp_iterations": [r["iterations"] for r in self.newton.linear_log[log_before:]],
                  "ksp_reasons": sorted({r["converged_reason_name"]
                                         for r in self.newton.linear_log[log_before:]})}
        if ok:
            record["F"] = float(self.system.monitor())
            if self.system.constraint is not None:
                record["constraint_value"] = self.system.constraint.get()
                record["constraint_residual"] = self.newton.constraint_residual()
            record["conformation"] = self.system.spectrum()
            self.system.state_old.x.array[:] = self.system.state.x.array
        return record


def continuation(solver: SteadyStateSolver, targets, checkpoint: str | os.PathLike | None = None,
                 checkpoint_key: dict | None = None, on_converged=None) -> list[dict]:
    """Steady states at each Wi in ``targets`` (increasing), each started from the previous one.

    checkpoint : path stem; after each converged Wi, ``<stem>.npy`` (the state) and
        ``<stem>.json`` (Wi, key, records) are written atomically. If they exist with the same
        ``checkpoint_key`` the run resumes after the last converged Wi.
    on_converged : callable(record) run after each converged Wi (diagnostics, output).

    Raises ``ContinuationStopped`` if a target cannot be reached by bisecting the Wi step down to
    ``min_wi_step``.
    """
    targets = [float(w) for w in targets]
    if any(b <= a for a, b in zip(targets, targets[1:])):
        raise DnsError(f"Wi targets must increase strictly, got {targets}")
    records: list[dict] = []
    last_wi = None
    if checkpoint is not None:
        restored = _restore(solver, checkpoint, checkpoint_key, targets[-1])
        if restored is not None:
            records, last_wi = restored
            solver.log(f"  resumed from checkpoint at Wi = {last_wi:g}")
    for target in targets:
        if last_wi is not None and target <= last_wi + 1e-12:
            continue
        wi = target
        while True:
            solver.log(f"  Wi = {wi:g}")
            record = solver.solve_at(wi)
            if record["converged"]:
                solver.log(f"  Wi = {wi:g} converged ({record['method']}), <F> = {record['F']:.6f}, "
                           f"max eig c = {record['conformation']['c_max_eigenvalue']:.4g}, "
                           f"{record['wall_time_s']:.1f} s")
                records.append(record)
                last_wi = wi
                if on_converged is not None:
                    on_converged(record)
                if checkpoint is not None:
                    _save(solver, checkpoint, checkpoint_key, records, last_wi)
                if wi == target:
                    break
                wi = target
                continue
            base = last_wi if last_wi is not None else 0.0
            if wi - base <= solver.settings.min_wi_step + 1e-12:
                last_reason = record["reason"] or record["history"][-1].get("reason", "")
                raise ContinuationStopped(base, wi, f"Wi step below {solver.settings.min_wi_step:g}; "
                                          f"last failure: {last_reason}", records)
            wi = 0.5 * (base + wi)
    return records


def _paths(stem):
    stem = Path(stem)  # the stem may hold dots (checkpoint_beta0.59): append, never replace
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


def _dof_table(W):
    """Every local dof of the mixed space W (ghosts included), named independently of the mesh
    partition: (local index, sub-space, component, dof coordinate), and whether this rank owns it.
    The partition of a parallel run is not reproducible here, so a checkpoint is written in these
    names and read back by matching them."""
    index, sub, comp, xyz, owned = [], [], [], [], []
    for i in range(W.num_sub_spaces):
        V, parent = W.sub(i).collapse()
        bs, n_owned = V.dofmap.index_map_bs, V.dofmap.index_map.size_local
        node = np.arange(len(parent)) // bs
        index.append(np.asarray(parent))
        sub.append(np.full(len(parent), i))
        comp.append(np.arange(len(parent)) % bs)
        xyz.append(V.tabulate_dof_coordinates()[node])
        owned.append(node < n_owned)
    return tuple(np.concatenate(a) for a in (index, sub, comp, xyz, owned))


def _save(solver, stem, key, records, last_wi):
    state = solver.system.state
    comm = state.function_space.mesh.comm
    npz, meta = _paths(stem)
    index, sub, comp, xyz, owned = _dof_table(state.function_space)
    parts = comm.gather((sub[owned], comp[owned], xyz[owned], state.x.array[index[owned]]), root=0)
    if comm.rank == 0:
        npz.parent.mkdir(parents=True, exist_ok=True)
        tmp = npz.with_name(f".{npz.name}.tmp.npz")
        np.savez(tmp, **{name: np.concatenate([part[k] for part in parts])
                         for k, name in enumerate(("sub", "comp", "xyz", "value"))})
        os.replace(tmp, npz)
        constraint = solver.system.constraint
        atomic_write_json(meta, {"last_converged_wi": last_wi, "key": key or {},
                                 "n_values": int(sum(len(part[3]) for part in parts)),
                                 "constraint_value": None if constraint is None else constraint.get(),
                                 "records": [_slim(r) for r in records]})
    comm.Barrier()


def _slim(record):
    return {k: v for k, v in record.items() if k != "history"} | {
        "history_length": len(record.get("history", []))}


def _read_state(npz, W, values_out) -> bool:
    """Fill ``values_out`` (the local dof values of W) from a checkpoint by matching every dof's
    sub-space, component and coordinate; False if any dof of this rank has no match."""
    from scipy.spatial import cKDTree

    with np.load(npz) as archive:  # each access to an NpzFile reads the array again: read them once
        saved = {name: archive[name] for name in archive.files}
    index, sub, comp, xyz, _ = _dof_table(W)
    scale = max(1.0, float(np.abs(xyz).max(initial=0.0)))
    for s_c in {(int(a), int(b)) for a, b in zip(sub, comp)}:
        mine = (sub == s_c[0]) & (comp == s_c[1])
        theirs = (saved["sub"] == s_c[0]) & (saved["comp"] == s_c[1])
        if not theirs.any():
            return False
        distance, nearest = cKDTree(saved["xyz"][theirs]).query(xyz[mine])
        if distance.max(initial=0.0) > 1e-10 * scale:
            return False
        values_out[index[mine]] = saved["value"][theirs][nearest]
    return True


def _restore(solver, stem, key, last_target):
    state = solver.system.state
    comm = state.function_space.mesh.comm
    npz, meta = _paths(stem)
    if not (npz.exists() and meta.exists()):
        return None
    info = json.loads(meta.read_text())
    if info["last_converged_wi"] > last_target + 1e-12:
        # resuming would return that Wi's state as the last target's
        solver.log(f"  checkpoint {meta} is at Wi = {info['last_converged_wi']:g}, beyond the last "
                   f"requested Wi = {last_target:g}; starting afresh")
        return None
    values = state.x.array.copy()
    fits = info.get("key", {}) == (key or {}) and _read_state(npz, state.function_space, values)
    if not comm.allreduce(fits, op=MPI.LAND):
        solver.log(f"  checkpoint {meta} belongs to another run; starting afresh")
        return None
    solver.system.restore((values, info.get("constraint_value")))
    solver.system.state_old.x.array[:] = values
    solver.system.params.Wi.value = info["last_converged_wi"]
    return info["records"], float(info["last_converged_wi"])
