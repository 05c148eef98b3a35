"""The seed's inflow/outflow duct (periodic lateral faces, uniform inflow U, free outlet), at CI
size: 24 spheres at phi = 0.2 in a short section (L = 8a, total length 24a; the seed's L = 40a,
ns = 122 is the benchmark's job). With periodic lateral faces the spheres are the only solid
surfaces, so the axial momentum balance is sum_i F_t,i = int_inlet p dA."""
import pytest

pytest.importorskip("dolfinx")

from fem_dns.case import validate_case  # noqa: E402
from fem_dns.runner import run_case  # noqa: E402


@pytest.mark.verification
@pytest.mark.long
def test_duct_momentum_balance_and_record(tmp_path):
    raw = {"case": {"name": "duct"},
           "mesh": {"configuration": {"kind": "duct", "phi": 0.2, "seed": 1, "H": 8.0, "L": 8.0, "TL": 24.0},
                    "h_sphere": 0.4, "h_bulk": 0.8, "out_dir": str(tmp_path / "meshes"), "phi": 0.2},
           "drive": {"U": 1.0}, "output": {"dir": str(tmp_path / "out")}}
    record = run_case(validate_case(raw, "duct", tmp_path), progress=lambda *a, **k: None)
    result = record["result"]
    assert record["mesh"]["kind"] == "duct" and record["mesh"]["n_spheres"] == 24
    assert result["U"] == 1.0 and result["G"] == 0.0
    # the consistent forces meet the balance to solver tolerance (measured 3e-7); the direct
    # traction quadrature's defect is O(h^2): 3.6% at h_sphere = 0.3a on the simple cubic cell
    # (benchmarks/dns_stokes.md), 3.0% measured here at 0.4a. Over RSA seeds 1-8
    # (benchmarks/seed_spread_dns.md): traction 3.00-3.88% (mean + 4 std dev 4.7%), consistent
    # 3.5e-8 to 5.9e-7, so both bounds hold for any placement
    assert result["force_balance_rel_diff_consistent"] < 1e-5
    assert result["force_balance_rel_diff"] < 0.05
    # <F> uses the section's phi (seed: ns (4/3) pi a^3 / (L H^2))
    assert result["F"] == pytest.approx((1 - record["mesh"]["phi"]) * result["K"], rel=1e-12)
    assert record["mesh"]["phi"] == pytest.approx(24 * 4 / 3 * 3.141592653589793 / (8 * 64), rel=1e-9)
