"""Bad input to the Oldroyd-B solver: a clear message naming the parameter and its valid range."""
import pytest

from fem_dns import oldroyd_b
from fem_dns.case import default_wi_path
from fem_dns.continuation import continuation
from fem_dns.errors import DnsError

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("beta", [0.0, 1.0, 1.2, -0.1, float("nan")])
def test_beta_outside_open_unit_interval_is_refused(beta):
    with pytest.raises(oldroyd_b.OldroydBInputError, match=r"beta .* must be in \(0, 1\)"):
        oldroyd_b.validate_fluid(beta, 1.0)


@pytest.mark.parametrize("Wi", [-1e-9, -2.0, float("nan"), float("inf")])
def test_negative_or_non_finite_wi_is_refused(Wi):
    with pytest.raises(oldroyd_b.OldroydBInputError, match=r"Wi .* must be >= 0"):
        oldroyd_b.validate_fluid(0.5, Wi)


def test_solve_checks_the_fluid_before_touching_the_problem():
    with pytest.raises(DnsError, match="Wi"):
        oldroyd_b.solve(None, {"fluid": {"beta": 0.5, "Wi": -1.0}})
    with pytest.raises(DnsError, match="beta"):
        oldroyd_b.solve(None, {"fluid": {"beta": 1.0, "Wi": 1.0}})
    with pytest.raises(DnsError, match="newtonian"):
        oldroyd_b.solve(None, {"fluid": {"beta": 0.5, "Wi": 0.0}})


@pytest.mark.parametrize("options, match", [({"wi_steps": [1]}, "unknown"),
                                            ({"linear_solver": "lu"}, "linear_solver"),
                                            ({"max_pseudo_steps": 0}, "max_pseudo_steps"),
                                            ({"newton_max_iterations": 0}, "newton_max_iterations"),
                                            ({"krylov_max_iterations": 0}, "krylov_max_iterations must be >= 1"),
                                            ({"krylov_restart": 0}, "krylov_restart must be >= 1"),
                                            ({"dt_initial": -0.1}, "dt_initial"),
                                            ({"dt_initial": "1e-2"}, "dt_initial must be a number"),
                                            ({"wi_path": 0.5}, "wi_path must be a list")])
def test_bad_options_are_named(options, match):
    with pytest.raises(oldroyd_b.OldroydBInputError, match=match):
        oldroyd_b.validate_options(options)


def test_default_path_climbs_to_the_requested_wi():
    assert default_wi_path(4.0) == [0.25, 0.5, 1.0, 2.0, 3.0, 4.0]
    assert default_wi_path(0.1) == [0.1]


def test_wi_targets_must_increase():
    with pytest.raises(DnsError, match="increase"):
        continuation(None, [1.0, 0.5])
