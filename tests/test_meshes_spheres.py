"""Sphere configurations (meshes.spheres): geometry only, no gmsh."""
import csv
import itertools
import math

import numpy as np
import pytest

from meshes import spheres as S

pytestmark = pytest.mark.unit


def _all_copies(config):
    """Every sphere with every periodic translation in {-L, 0, L}^k (independent of the module)."""
    L = config.box_lengths
    choices = [(-1, 0, 1) if ax in config.periodic else (0,) for ax in "xyz"]
    shifts = np.array(list(itertools.product(*choices))) * L
    return [(i, c + s, s) for i, c in enumerate(config.centres) for s in shifts]


def _brute_force_min_gap(config):
    copies = _all_copies(config)
    gaps = [np.linalg.norm(config.centres[i] - cj) - config.radii[i] - config.radii[j]
            for i in range(config.ns) for j, cj, s in copies if i != j or np.any(s)]
    return min(gaps)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_periodic_no_overlap_images_included(seed):
    config = S.random_periodic(0.2, 24, seed=seed, gap=0.05)
    assert config.ns == 24
    assert _brute_force_min_gap(config) >= 0.05 - 1e-12
    assert config.gap_measured() == pytest.approx(_brute_force_min_gap(config), abs=1e-12)
    # the box holds phi exactly
    assert config.V_spheres / config.V_box == pytest.approx(0.2, rel=1e-12)


def test_random_periodic_is_reproducible_and_seed_dependent():
    a = S.random_periodic(0.1, 10, seed=5)
    b = S.random_periodic(0.1, 10, seed=5)
    c = S.random_periodic(0.1, 10, seed=6)
    np.testing.assert_array_equal(a.centres, b.centres)
    assert not np.allclose(a.centres, c.centres)
    assert a.to_record()["seed"] == 5


@pytest.mark.parametrize("seed", [0, 7, 5007])
def test_images_close_the_periodic_geometry(seed):
    """Every periodic translate of a present copy that cuts the box is itself present, and a copy
    is present only if it cuts the box: so the geometry in the box is truly periodic.

    Seed 5007 (found by benchmarks/bench_seed_audit.py) has a sphere crossing three faces whose
    edge and corner images miss the box (it lies 0.67a and 0.92a from two faces, 1.14a from their
    edge): a sphere crossing k faces has between k and 2^k - 1 images, not always 2^k - 1."""
    config = S.random_periodic(0.2, 24, seed=seed)
    lo, hi = config.box_min, config.box_max
    images = config.images()
    n_crossing = 0
    for (i, c, s) in _all_copies(config):
        nearest = np.clip(c, lo, hi)
        cuts = np.linalg.norm(nearest - c) < config.radii[i]
        listed = not np.any(s) or any(np.allclose(s, t) for t in images[i])
        assert cuts == listed, (i, s)
    for i, c in enumerate(config.centres):
        crossed = int(np.sum((c - 1 < lo) | (c + 1 > hi)))
        n_crossing += crossed > 0
        # a sphere crossing k faces has its k face images, and its edge and corner images (up to
        # 2^k - 1 in all) only where it reaches the edge or corner (checked exactly above)
        assert crossed <= len(images[i]) <= 2 ** crossed - 1
    assert n_crossing > 0


def test_ns_chosen_as_in_seed_table1(reference_dir):
    """8a x 8a x 40a sphere section: ns closest to phi reproduces the seed's Table 1."""
    with open(reference_dir / "seed_table1_newtonian.csv") as fh:
        rows = list(csv.DictReader(line for line in fh if not line.startswith("#")))
    for row in rows:
        assert S.ns_for_phi(float(row["phi"]), 40 * 8 * 8) == int(row["ns"])


def test_box_sized_for_phi():
    side = S.cubic_box_side(0.2, 100)
    assert 100 * 4 / 3 * math.pi / side ** 3 == pytest.approx(0.2)


@pytest.mark.parametrize("kind, n, neighbour", [("sc", 1, 1.0), ("bcc", 2, math.sqrt(3) / 2),
                                                ("fcc", 4, 1 / math.sqrt(2))])
def test_lattice_solid_fraction_and_spacing(kind, n, neighbour):
    config = S.lattice(kind, 0.3)
    assert config.ns == n
    assert config.V_spheres / config.V_box == pytest.approx(0.3, rel=1e-12)
    side = config.box_lengths[0]
    assert config.gap_measured() == pytest.approx(neighbour * side - 2.0, rel=1e-12)


def test_simple_cubic_near_touching_at_c_0216():
    config = S.lattice("sc", 0.216)
    assert 1 / config.box_lengths[0] == pytest.approx(0.372, abs=5e-4)  # a/L quoted in the brief
    np.testing.assert_allclose(config.centres[0], config.box_lengths / 2)
    assert config.images() == [[]]


def test_duct_section_and_wall_exclusion():
    config = S.duct(0.2, seed=2, exclude_wall=True)
    assert config.ns == 122 and config.periodic == ("y", "z")
    x0, x1 = config.section
    assert (x0, x1) == (80.0, 120.0)
    assert np.all(config.centres[:, 0] - 1 >= x0) and np.all(config.centres[:, 0] + 1 <= x1)
    assert np.all(config.centres[:, 1:] >= 1.0) and np.all(config.centres[:, 1:] <= 7.0)
    assert _brute_force_min_gap(config) >= config.gap_min - 1e-12
    assert all(t[0] == 0 for images in config.images() for t in images)


def test_duct_without_exclusion_uses_wall_region():
    config = S.duct(0.2, seed=2)
    near_wall = np.any((config.centres[:, 1:] < 1) | (config.centres[:, 1:] > 7), axis=1)
    # Appendix A: 28/64 of the section lies within a of a lateral face
    assert near_wall.mean() == pytest.approx(0.4375, abs=0.15)
    assert any(config.images())


def test_tube_geometry():
    config = S.tube(0.5, 20)
    assert config.tube_radius == 2.0 and config.tube_length == 20
    np.testing.assert_allclose(config.centres[0], [10, 0, 0])
    assert config.V_box == pytest.approx(math.pi * 4 * 20)


def test_csv_roundtrip(tmp_path):
    src = S.random_periodic(0.1, 8, seed=4)
    path = tmp_path / "s.csv"
    path.write_text("x,y,z,r\n" + "".join(f"{x},{y},{z},1.0\n" for x, y, z in src.centres))
    config = S.read_csv(path, src.box_min, src.box_max)
    np.testing.assert_allclose(config.centres, src.centres)
    assert config.kind == "user" and config.phi_nominal == pytest.approx(src.phi_nominal)


# ---------------------------------------------------------------------------- bad input

def test_phi_beyond_rsa_names_the_cause():
    with pytest.raises(S.ConfigurationError, match="fewer spheres"):
        S.random_periodic(0.35, 50, seed=0)


def test_gap_that_cannot_be_met():
    with pytest.raises(S.ConfigurationError, match="gap"):
        S.random_periodic(0.2, 24, seed=0, gap=0.5)
    with pytest.raises(S.ConfigurationError, match="gap"):
        S.random_periodic(0.1, 10, seed=0, gap=-0.1)
    with pytest.raises(S.ConfigurationError, match="touch"):
        S.lattice("sc", 0.5)


@pytest.mark.parametrize("rows, box_max, match", [
    ("2,2,2,1\n3.5,2,2,1\n", 8, "overlap"),
    ("0.5,4,4,1\n6.8,4,4,1\n", 8, "overlap"),  # overlap through the periodic x face only
    ("2,2,2,3\n", 4, "larger than the box"),
    ("1.01,4,4,1\n", 8, "nearly touches the box face x_min"),
])
def test_bad_user_spheres_name_the_cause(tmp_path, rows, box_max, match):
    path = tmp_path / "s.csv"
    path.write_text("x,y,z,r\n" + rows)
    with pytest.raises(S.ConfigurationError, match=match):
        S.read_csv(path, [0, 0, 0], [box_max] * 3)


def test_csv_without_the_columns(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("x,y\n1,2\n")
    with pytest.raises(S.ConfigurationError, match="x, y, z, r"):
        S.read_csv(path, [0, 0, 0], [4, 4, 4])


@pytest.mark.parametrize("call, match", [
    (lambda: S.lattice("sc", -0.1), "phi"),
    (lambda: S.lattice("hcp", 0.1), "sc, bcc, fcc"),
    (lambda: S.tube(1.2, 20), "a_over_R"),
    (lambda: S.tube(0.5, 1.0), "length"),
    (lambda: S.random_periodic(0.2, seed=0), "exactly one of ns"),
    (lambda: S.duct(0.2, seed=0, TL=10), "TL >= L"),
])
def test_parameter_ranges_are_named(call, match):
    with pytest.raises(S.ConfigurationError, match=match):
        call()
