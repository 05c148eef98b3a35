"""Random periodic arrays at phi = 0.2: <F> (seed Eq. 6) against van der Hoef et al. (2005, Eq. 12)
and the seed's Table 1; the standard error (Eq. 7) and the closure table of a sweep.

Two sizes, and what one configuration can show (per-seed figures: benchmarks/seed_spread_dns.md,
from benchmarks/bench_seed_spread_dns.py, the tests' own set-ups):

- ns = 8 (box 5.5a, h_sphere 0.25a), three configurations: exercises the sweep, the Eq. 7 error
  and the table at CI cost. Over RSA seeds 1-10, <F> = 4.768 +- 0.349 (std dev; 4.37-5.47): the box
  is too small, 13.7% above van der Hoef (4.194), 2.8 standard deviations of a three-seed mean. The
  check this test made before (the three-seed mean within 3 of its own standard errors of van der
  Hoef and of the seed's Table 1) held for 55 of the 120 triples of those ten seeds; the seeds it
  was written with are one that did.
- ns = 48 (box 10a, h_sphere 0.3a), one configuration (seed 1, <F> = 4.141): over seeds 1-8,
  <F> = 4.418 +- 0.288 (std dev, 6.5%; 4.141-4.962, seed 7 at +18.3%), +5.3% over van der Hoef on
  average (+6.6% for the 122-sphere boxes of benchmarks/dns_random_arrays_notes.md). Seeds 1, 4 and
  5 (4.141, 4.230, 4.262, the ones the former 5% bound rested on) are the low end. One
  configuration can therefore only check van der Hoef to the configuration scatter: the bound is
  the measured mean excess plus four standard deviations (~31%); the fit itself is checked to a
  few per cent by the benchmark's nc = 5 table of 122-sphere boxes, not here.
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
#: <F> over RSA seeds: (mean, std dev, seeds) of the ns = 8 and ns = 48 set-ups below
#: (benchmarks/seed_spread_dns.md)
SPREAD_NS8 = (4.768, 0.349, range(1, 11))
SPREAD_NS48 = (4.418, 0.288, range(1, 9))


van_der_hoef = get_law("van_der_hoef")  # DESIGN.md section 4, Eq. 12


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
def test_random_array_drag_within_scatter_of_van_der_hoef(sweep):
    """The three-configuration mean of the 5.5a box lies above van der Hoef's fit (the small box's
    excess, 2.8 standard deviations of such a mean on average) and within four standard deviations
    of a three-seed mean of the ten-seed spread: both hold for all 120 triples of seeds 1-10. Not
    compared with Table 1: the seed's 122-sphere duct is not this box."""
    records, tmp = sweep
    F = np.array([r["result"]["F"] for r in records])
    err = standard_error(F)
    assert len(F) == len(SEEDS) and err > 0
    mean, sd, _ = SPREAD_NS8
    assert F.mean() > van_der_hoef(PHI), F
    assert abs(F.mean() - mean) < 4 * sd / np.sqrt(len(F)), (F, mean, sd)


@pytest.mark.verification
def test_random_array_records_and_closure_table(sweep):
    records, tmp = sweep
    for r in records:
        res = r["result"]
        assert r["mesh"]["n_spheres"] == NS
        # U imposed by linearity. Traction force balance, O(h^2) at h_sphere = 0.25a: 1.19-1.82% over
        # seeds 1-10 (mean 1.54%, std dev 0.18%): bound mean + 4 std dev. Consistent forces: 1.1e-4
        # to 1.5e-4 (solver tolerance)
        assert res["U"] == pytest.approx(1.0, rel=1e-12)
        assert res["force_balance_rel_diff"] < 0.0154 + 4 * 0.0018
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
@pytest.mark.long
def test_random_array_of_48_spheres_matches_van_der_hoef(tmp_path, reference_dir):
    raw = {"case": {"name": "random48"},
           "mesh": {"configuration": {"kind": "random_periodic", "phi": PHI, "ns": 48, "seed": 1},
                    "h_sphere": 0.3, "h_bulk": 0.6, "out_dir": str(tmp_path / "meshes"), "phi": PHI},
           "drive": {"U": 1.0}, "output": {"dir": str(tmp_path / "out")}}
    (record,) = run_cases([validate_case(raw, "random48", tmp_path)], progress=lambda *a, **k: None)
    F = record["result"]["F"]
    vdh = van_der_hoef(PHI)
    mean, sd, _ = SPREAD_NS48
    # one configuration: within the measured mean excess plus four configuration std devs (31%)
    assert abs(F - vdh) < abs(mean - vdh) + 4 * sd, F      # measured 4.141 (-1.3%)
    # and alongside the seed's Table 1 (duct, ns = 122, walls excluded: 4.402 +- 3.5%) within three
    # combined errors (ours: the configuration std dev). Not the walls-included row (4.481 +- 1.1%):
    # that duct's 8a lateral period raises <F> by ~5% (benchmarks/dns_random_arrays_notes.md)
    with open(reference_dir / "seed_table1_newtonian.csv") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))
                if abs(float(r["phi"]) - PHI) < 1e-9 and r["wall_region"] == "excluded"]
    assert len(rows) == 1
    for r in rows:
        F_seed = float(r["F"])
        assert abs(F - F_seed) < 3 * np.hypot(F_seed * float(r["rel_std_err"]), sd), (F, F_seed)
