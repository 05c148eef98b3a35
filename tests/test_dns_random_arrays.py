"""Random periodic arrays at phi = 0.2: <F> (seed Eq. 6) against van der Hoef et al. (2005, Eq. 12)
and the seed's Table 1; the standard error (Eq. 7) and the closure table of a sweep.

Two sizes. ns = 8 (box 5.5a), three configurations, exercises the sweep, the Eq. 7 error and the
table at CI cost; its scatter is large (<F> = 4.60, 4.37, 5.47), so its check is statistical.
ns = 48 (box 10a), one configuration (seed 1, <F> = 4.141), is the physics check: the 24-sphere
box (8a) is too small, <F> 13% above van der Hoef (4.74 +- 0.10 over 6 configurations), while
48 spheres give 4.21 +- 0.04 (nc 3) and 122 spheres 4.47 +- 0.07 (nc 5;
benchmarks/dns_random_arrays.md).
Larger-box configurations scatter by 1.5-4%, so this one must lie within 5% of the fit; the
24-sphere configurations (4.38-5.05) mostly would not, nor would a drag error of that size.
"""
import csv

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from closure.laws import get_law  # noqa: E402
from fem_dns.case import validate_case  # noqa: E402
from fem_dns.records import standard_error  # noqa: E402
from fem_dns.runner import run_cases  # noqa: E402

PHI, NS, SEEDS = 0.2, 8, [1, 2, 3]


van_der_hoef = get_law("van_der_hoef")  # DESIGN.md section 4, Eq. 12


def seed_table1(reference_dir, phi):
    with open(reference_dir / "seed_table1_newtonian.csv") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))
                if abs(float(r["phi"]) - phi) < 1e-9]
    return [float(r["F"]) for r in rows]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("random")
    raw = {"case": {"name": "random"},
           "mesh": {"configuration": {"kind": "random_periodic", "phi": PHI, "ns": NS, "seed": 1},
                    "h_sphere": 0.25, "h_bulk": 0.5, "out_dir": str(tmp / "meshes"), "phi": PHI},
           "drive": {"U": 1.0},
           "output": {"dir": str(tmp / "out"), "table_csv": str(tmp / "table.csv"), "histogram_png": True},
           "sweep": {"mesh.configuration.seed": SEEDS}}
    records = run_cases([validate_case(raw, "random", tmp)], progress=lambda *a, **k: None)
    return records, tmp


@pytest.mark.verification
def test_random_array_drag_within_scatter_of_van_der_hoef(sweep, reference_dir):
    records, tmp = sweep
    F = np.array([r["result"]["F"] for r in records])
    err = standard_error(F)
    assert len(F) == len(SEEDS) and err > 0
    assert abs(F.mean() - van_der_hoef(PHI)) < 3 * err, (F, err)
    # and alongside the seed's Table 1 (duct, ns = 122): 4.402 / 4.481
    for F_seed in seed_table1(reference_dir, PHI):
        assert abs(F.mean() - F_seed) < 3 * err, (F.mean(), F_seed, err)


@pytest.mark.verification
def test_random_array_records_and_closure_table(sweep):
    records, tmp = sweep
    for r in records:
        res = r["result"]
        assert r["mesh"]["n_spheres"] == NS
        # U imposed by linearity; traction force balance measured 1.2-1.5% at h_sphere = 0.25a
        assert res["U"] == pytest.approx(1.0, rel=1e-12)
        assert res["force_balance_rel_diff"] < 0.02
        assert res["force_balance_rel_diff_consistent"] < 1e-3
        assert len(res["F_per_sphere"]) == NS
        assert np.mean(res["F_per_sphere"]) == pytest.approx(res["F"], rel=1e-12)
    with open(tmp / "table.csv") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    assert len(rows) == 1
    row = rows[0]
    F = [r["result"]["F"] for r in records]
    assert int(row["nc"]) == len(SEEDS)
    assert float(row["F"]) == pytest.approx(np.mean(F), rel=1e-5)
    assert float(row["std_err"]) == pytest.approx(standard_error(F), rel=1e-5)
    assert (tmp / "out" / f"{records[0]['case']['case']['name']}_forces.png").is_file()


@pytest.mark.verification
def test_random_array_of_48_spheres_matches_van_der_hoef(tmp_path, reference_dir):
    raw = {"case": {"name": "random48"},
           "mesh": {"configuration": {"kind": "random_periodic", "phi": PHI, "ns": 48, "seed": 1},
                    "h_sphere": 0.3, "h_bulk": 0.6, "out_dir": str(tmp_path / "meshes"), "phi": PHI},
           "drive": {"U": 1.0}, "output": {"dir": str(tmp_path / "out")}}
    (record,) = run_cases([validate_case(raw, "random48", tmp_path)], progress=lambda *a, **k: None)
    F = record["result"]["F"]
    assert abs(F / van_der_hoef(PHI) - 1) < 0.05, F      # measured 4.141 (-1.3%)
    # and alongside the seed's Table 1 (duct, ns = 122, walls excluded: 4.402 +- 3.5%) within three
    # combined errors (ours: the 1.5% configuration scatter). Not the walls-included row (4.481 +-
    # 1.1%): that duct's 8a lateral period raises <F> by ~5% (benchmarks/dns_random_arrays_notes.md)
    with open(reference_dir / "seed_table1_newtonian.csv") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))
                if abs(float(r["phi"]) - PHI) < 1e-9 and r["wall_region"] == "excluded"]
    assert len(rows) == 1
    for r in rows:
        F_seed = float(r["F"])
        assert abs(F - F_seed) < 3 * np.hypot(F_seed * float(r["rel_std_err"]), 0.015 * F), (F, F_seed)
