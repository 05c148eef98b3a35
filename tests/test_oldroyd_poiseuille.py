"""Steady Oldroyd-B Poiseuille flow against the exact solution, and the solver's failure handling.

Exact state (fem_dns/viscoelastic_channel.py): u = 3/2 (1 - y^2), tau_xy = (1 - beta) gamma_dot,
N1 = 2 eta_p lambda gamma_dot^2. The meshes are refined by 2; the observed order of the L2 error
of tau_xy and N1 must be that of the P1 conformation (about 2), at Wi = 1 and at Wi = 4.
"""
import math

import numpy as np
import pytest

from fem_dns.continuation import (ContinuationStopped, SteadyStateSettings, SteadyStateSolver,
                                  continuation)
from fem_dns.viscoelastic_channel import PoiseuilleChannel
from fem_dns.viscoelastic_newton import NewtonSettings

WI_PATH = [0.5, 1.0, 2.0, 3.0, 4.0]


def quiet(*args, **kwargs):
    pass


@pytest.fixture(scope="module")
def refinement_study():
    """Errors at Wi = 1 and 4 on ny = 8, 16, 32, each reached by continuation from Psi = 0."""
    errors = {}
    for ny in (8, 16, 32):
        channel = PoiseuilleChannel(ny, beta=0.5, Wi=WI_PATH[0])
        solver = SteadyStateSolver(channel.system, log=quiet)
        errors[ny] = {}

        def keep(record, channel=channel, ny=ny):
            errors[ny][record["Wi"]] = channel.errors() | {
                "c_max": record["conformation"]["c_max_eigenvalue"],
                "spd": record["conformation"]["spd"]}

        continuation(solver, WI_PATH, on_converged=keep)
    return errors


@pytest.mark.verification
@pytest.mark.parametrize("Wi", [1.0, 4.0])
def test_poiseuille_converges_at_second_order(refinement_study, Wi):
    e = {ny: refinement_study[ny][Wi] for ny in (8, 16, 32)}
    for field in ("tau_xy", "N1"):
        order = math.log2(e[16][field] / e[32][field])
        assert order > 1.8, f"{field} at Wi = {Wi}: observed order {order:.2f}, errors {e}"
        assert e[32][field] < 0.01
    # P2 velocity carries only the coupling error
    assert e[32]["u"] < 1e-3 and e[32]["u"] < e[16]["u"]


@pytest.mark.verification
def test_poiseuille_conformation_is_spd_and_reports_its_largest_eigenvalue(refinement_study):
    # exact c at the wall, Wi gamma_w = 3 Wi: largest eigenvalue of [[1 + 2 s^2, s], [s, 1]]
    for Wi in WI_PATH:
        s = 3 * Wi
        exact = 1 + s ** 2 + math.sqrt(s ** 4 + s ** 2)
        result = refinement_study[32][Wi]
        assert result["spd"]
        assert result["c_max"] == pytest.approx(exact, rel=0.01)


@pytest.mark.verification
def test_bad_time_step_is_rejected_and_retried():
    """The steady solve is limited to one Newton iteration (so it fails) and a pseudo-time step to
    five; the march starts with an absurd dt = 1e4, i.e. a steady solve again, which must be
    rejected and retried with smaller steps, and still reach the exact steady state."""
    channel = PoiseuilleChannel(8, beta=0.5, Wi=1.0)
    settings = SteadyStateSettings(dt_initial=1e4, newton=NewtonSettings(max_iterations=1),
                                   pseudo_newton=NewtonSettings(max_iterations=5))
    record = SteadyStateSolver(channel.system, settings, log=quiet).solve_at(1.0)
    history = record["history"]
    assert history[0]["kind"] == "steady_newton" and not history[0]["converged"]
    rejected = [h for h in history if h["kind"] == "pseudo_step_rejected"]
    assert rejected and rejected[0]["dt"] == 1e4
    first_accepted = next(h for h in history if h["kind"] == "pseudo_step")
    assert first_accepted["dt"] < 1e4
    assert record["converged"] and record["method"].startswith("pseudo_time")
    assert np.all(np.isfinite(channel.state.x.array))
    assert channel.errors()["N1"] < 0.05  # the ny = 8 accuracy of the refinement study


@pytest.mark.verification
def test_killed_run_resumes_from_last_converged_wi(tmp_path):
    stem = tmp_path / "channel_checkpoint"
    key = {"problem": "channel", "ny": 8, "beta": 0.5}

    class Killed(Exception):
        pass

    def kill_at_two(record):
        if record["Wi"] == 2.0:
            raise Killed  # dies after solving Wi = 2, before writing its checkpoint

    channel = PoiseuilleChannel(8, beta=0.5, Wi=0.5)
    with pytest.raises(Killed):
        continuation(SteadyStateSolver(channel.system, log=quiet), [0.5, 1.0, 2.0], stem, key,
                     on_converged=kill_at_two)

    fresh = PoiseuilleChannel(8, beta=0.5, Wi=0.5)
    messages = []
    records = continuation(SteadyStateSolver(fresh.system, log=messages.append), [0.5, 1.0, 2.0],
                           stem, key)
    assert any("resumed from checkpoint at Wi = 1" in m for m in messages)
    assert [r["Wi"] for r in records] == [0.5, 1.0, 2.0]

    straight = PoiseuilleChannel(8, beta=0.5, Wi=0.5)
    reference = continuation(SteadyStateSolver(straight.system, log=quiet), [0.5, 1.0, 2.0])
    assert records[-1]["F"] == pytest.approx(reference[-1]["F"], rel=1e-8)

    # the checkpoint is at Wi = 2 now: a run to Wi = 1 must not take that state for Wi = 1's
    lower = PoiseuilleChannel(8, beta=0.5, Wi=0.5)
    messages = []
    records = continuation(SteadyStateSolver(lower.system, log=messages.append), [0.5, 1.0], stem, key)
    assert any("beyond the last requested Wi = 1; starting afresh" in m for m in messages)
    assert [r["Wi"] for r in records] == [0.5, 1.0]
    assert records[-1]["F"] == pytest.approx(reference[1]["F"], rel=1e-8)


@pytest.mark.verification
def test_unreachable_wi_says_where_continuation_stopped():
    channel = PoiseuilleChannel(8, beta=0.5, Wi=0.5)
    # a solver crippled on purpose: one Newton iteration, one pseudo-time step
    settings = SteadyStateSettings(max_pseudo_steps=1, min_wi_step=0.5,
                                   newton=NewtonSettings(max_iterations=1),
                                   pseudo_newton=NewtonSettings(max_iterations=1))
    with pytest.raises(ContinuationStopped, match=r"converged up to Wi = 0, no converged path to "
                                                  r"Wi = 0.5") as info:
        continuation(SteadyStateSolver(channel.system, settings, log=quiet), [0.5, 1.0])
    assert info.value.last_converged_wi == 0.0
    assert info.value.records == []
    assert np.all(np.isfinite(channel.state.x.array))


@pytest.mark.verification
def test_diverged_linear_solve_is_a_failed_newton_solve_not_a_crash():
    """A Krylov solve that stops at its iteration limit (here 2 FGMRES iterations, far too few)
    must end the Newton solve as not converged and leave the state as it was, so that steady
    Newton falls back to pseudo-time and each pseudo-time step is rejected in turn: the Wi is
    reported as not reached, with the linear failure as the reason, and nothing is kept."""
    from fem_dns.linear_solvers import ViscoelasticLinearSettings

    channel = PoiseuilleChannel(8, beta=0.5, Wi=1.0)
    start = channel.state.x.array.copy()
    settings = SteadyStateSettings(linear=ViscoelasticLinearSettings(method="fieldsplit", max_it=2))
    record = SteadyStateSolver(channel.system, settings, log=quiet).solve_at(1.0)
    history = record["history"]
    assert not record["converged"] and "F" not in record
    assert history[0]["kind"] == "steady_newton" and "linear solve failed" in history[0]["reason"]
    rejected = [h for h in history if h["kind"] == "pseudo_step_rejected"]
    assert rejected and all("DIVERGED_MAX_IT" in h["reason"] for h in rejected)
    assert "dt_min" in record["reason"]
    assert np.array_equal(channel.state.x.array, start)
