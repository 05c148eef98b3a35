"""benchmarks/scenes_results.py: the results page reads tiny runs with VTK output, and what it
reports is what dpm measured on the same states."""
import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from dpm.cli import main as dpm_settle
from dpm.diagnostics import section_porosity
from dpm.grid import Grid

from test_dpm_scene import scene_copy

SCRIPT = Path(__file__).resolve().parent.parent / "benchmarks" / "scenes_results.py"
spec = importlib.util.spec_from_file_location("scenes_results", SCRIPT)
scenes_results = sys.modules["scenes_results"] = importlib.util.module_from_spec(spec)   # dataclasses look it up
spec.loader.exec_module(scenes_results)


@pytest.fixture(scope="module")
def channel_run(tmp_path_factory):
    """channel_stop_short with VTK: inflow stops at 20 s, the run ends once the bed is at rest."""
    pytest.importorskip("pyvista")                  # the script reads VTK with it (the viz extra)
    tmp = tmp_path_factory.mktemp("channel")
    scene = scene_copy(tmp, "channel_stop_short", {"figures = false": "figures = false\nvtk = true"})
    assert dpm_settle(["run", str(scene), "--out", str(tmp / "run"), "--quiet"]) == 0
    return tmp / "run"


@pytest.mark.unit
def test_channel_page_and_figures_are_written(channel_run, tmp_path):
    assert scenes_results.main([str(channel_run), "--out", str(tmp_path)]) == 0
    for name in ("scenes_channel_porosity_yz", "scenes_channel_eps_bar", "scenes_channel_h_along_x"):
        png = tmp_path / f"{name}.png"
        assert png.stat().st_size < 300e3
    page = (tmp_path / "scenes.md").read_text()
    assert "channel_stop_short" in page and "| 0 | 4.5 | **not run** |" in page   # no fake seed-scene numbers


@pytest.mark.unit
def test_channel_bed_heights_read_from_vtk_are_dpm_s(channel_run):
    # h(x) from the VTK state at the flow stop and h0(x) from the last one are result.json's bed
    # record (computed by dpm on the solver's arrays): the frames, their cell order and the levels
    # are read right. 1e-7 m leaves room for the files' 9 significant digits (a cell is 125 um).
    result = json.loads((channel_run / "result.json").read_text())
    run = scenes_results.Run.load(channel_run)
    summary = scenes_results.channel_summary(run)
    assert summary["h_time"] == pytest.approx(result["stop"]["flow_stop_time_s"])
    assert summary["h0_time"] == pytest.approx(result["final_time_s"])
    bed = result["bed"]
    assert np.max(bed["h_m"]) > 1e-4 and np.max(bed["h0_m"]) > 1e-4        # a bed to measure
    np.testing.assert_allclose(summary["x"], bed["x_m"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(summary["h_x"], bed["h_m"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(summary["h0_x"], bed["h0_m"], rtol=0, atol=1e-7)
    # eps_bar(z) at the station of the final state, against dpm.diagnostics on fields.npz
    with np.load(channel_run / "fields.npz") as f:
        porosity = f["porosity"]
    d = run.scene["domain"]
    grid = Grid.from_box(d["lower"], d["upper"], d["cells"])
    expected = section_porosity(grid, porosity.reshape(-1), scenes_results.station(run), scenes_results.window(run))
    _, eps_bar = scenes_results.eps_bar(run, summary["states"]["rest"])
    np.testing.assert_allclose(eps_bar, expected, rtol=0, atol=1e-8)
    assert eps_bar[0] < summary["level"]                                   # a bed at the station


@pytest.mark.unit
def test_a_sparse_vtk_cadence_keeps_the_states_the_bed_heights_are_read_from(channel_run, tmp_path):
    # output.vtk_every = 14 steps (7 s, every 7th record): frames at its multiples, at the flow stop
    # (20 s, not one of them) and at the end; the page's h(x) and h0(x) are then exactly those of
    # the run with a frame at every record (the same deterministic run)
    scene = scene_copy(tmp_path, "channel_stop_short", {"figures = false": "figures = false\nvtk = true\nvtk_every = 14"})
    assert dpm_settle(["run", str(scene), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    sparse, dense = (scenes_results.Run.load(p) for p in (tmp_path / "run", channel_run))
    end = sparse.result["final_time_s"]
    assert end > 28 and end == dense.result["final_time_s"]
    expected = sorted({7.0 * k for k in range(1, int(end // 7) + 1)} | {20.0, end})
    np.testing.assert_allclose([t for t, _ in sparse.grids], expected, rtol=1e-9)
    assert len(sparse.particles) == len(expected)
    a, b = scenes_results.channel_summary(sparse), scenes_results.channel_summary(dense)
    assert (a["h_time"], a["h0_time"]) == (b["h_time"], b["h0_time"]) == (20.0, end)
    for key in ("h_x", "h0_x"):
        np.testing.assert_array_equal(a[key], b[key])


@pytest.mark.unit
def test_annulus_bed_read_from_vtk_is_dpm_s(tmp_path):
    # before t/tc = 1.2 the page reads the last state: its bed (dpm.diagnostics.annulus_bed on the
    # .vtp's parcels) is result.json's, computed on the solver's arrays at the end
    pytest.importorskip("pyvista")
    scene = scene_copy(tmp_path, "annulus_small", {"end = 0.05": "end = 0.02",
                                                    "checkpoint_every = 20": "checkpoint_every = 20\nvtk = true"})
    run_dir = tmp_path / "run"
    assert dpm_settle(["run", str(scene), "--out", str(run_dir), "--quiet"]) == 0
    assert scenes_results.main([str(run_dir), "--out", str(tmp_path / "page")]) == 0
    assert (tmp_path / "page" / "scenes_annulus_annulus_small.png").stat().st_size < 300e3
    result = json.loads((run_dir / "result.json").read_text())
    summary = scenes_results.annulus_summary(scenes_results.Run.load(run_dir))
    assert summary["time"] == pytest.approx(result["final_time_s"])
    assert summary["bed"]["height_m"] == pytest.approx(result["annulus_bed"]["height_m"], abs=1e-9)
    assert summary["bed"]["packing"] == pytest.approx(result["annulus_bed"]["packing"], rel=1e-6)
    assert len(summary["particles"]["x"]) == result["particle_counts"]["present"]


@pytest.mark.unit
def test_a_run_without_result_or_scene_is_refused(tmp_path, capsys):
    (tmp_path / "run").mkdir()
    assert scenes_results.main([str(tmp_path / "run"), "--out", str(tmp_path / "page")]) == 2
    assert "--scene" in capsys.readouterr().err and not (tmp_path / "page").exists()


@pytest.mark.unit
def test_a_run_without_vtk_is_reported_from_its_result(tmp_path):
    scene = scene_copy(tmp_path, "channel_stop_short")
    assert dpm_settle(["run", str(scene), "--out", str(tmp_path / "run"), "--quiet"]) == 0
    assert scenes_results.main([str(tmp_path / "run"), "--out", str(tmp_path / "page")]) == 0
    run = scenes_results.Run.load(tmp_path / "run")
    summary = scenes_results.channel_summary(run)
    bed = run.result["bed"]
    assert summary["states"] == {"flow": None, "rest": None}
    assert summary["h0"] == pytest.approx(np.interp(scenes_results.station(run), bed["x_m"], bed["h0_m"]))
    assert f"| {scenes_results._mm(summary['h0'])} |" in (tmp_path / "page" / "scenes.md").read_text()


def _channel(phi, h, h0, slope=1.0):
    """A finished 1 m seed-channel run at El = 0 with a bed h, h0 (m) at 0.67 m, rising along x by ``slope``."""
    scene = {"scene": {"name": f"phi{phi}"}, "domain": {"lower": [0, 0, 0], "upper": [1.0, 1e-3, 5e-3]},
             "injection": {"volume_fraction": phi}, "fluid": {"elasticity_number": 0.0}}
    run = scenes_results.Run(Path("."), scene, {"stop": {"flow_stop_time_s": 300.0}}, [], [])
    x = np.linspace(0, 1, 11)
    profile = 1 + slope * (x - 0.67)
    return run, {"h": h, "h0": h0, "x": x, "h_x": h * profile, "h0_x": h0 * profile}


@pytest.mark.unit
def test_the_seed_s_channel_trends_are_checked_point_by_point():
    runs, summaries = zip(_channel(0.025, 1.0e-3, 0.6e-3), _channel(0.05, 1.5e-3, 0.9e-3))
    verdicts = [v for _, _, v in scenes_results.channel_trends(runs, summaries)]
    assert len(verdicts) == 2 + 2 * 2 + 2 and all(v.startswith("holds") for v in verdicts)
    # h falling with phi_i, h0 above h, h0 falling along x: each of those rows says so
    runs, summaries = zip(_channel(0.025, 1.5e-3, 1.6e-3), _channel(0.05, 1.0e-3, 0.6e-3, slope=-0.5))
    rows = {t: v for t, _, v in scenes_results.channel_trends(runs, summaries)}
    assert rows["h rises with phi_i at x = 0.67 L (El = 0)"].startswith("does not hold")
    assert rows["h0 < h, phi0.025"].startswith("does not hold") and rows["h0 < h, phi0.05"].startswith("holds")
    assert rows["h0 rises along x (El = 0), phi0.05"].startswith("does not hold")
    assert rows["h0 rises along x (El = 0), phi0.025"].startswith("holds")


@pytest.mark.unit
def test_the_annulus_elasticity_trend_needs_the_seed_s_annulus_at_1p2_tc():
    def annulus(el, height_mm, t_over_tc=1.2, count=125000):
        scene = {"scene": {"name": f"el{el}"}, "fluid": {"elasticity_number": el}, "particles": {"count": count},
                 "annulus": {"inner_radius": 0.025, "outer_radius": 0.05}}
        return scenes_results.Run(Path("."), scene, {}, [], []), {"bed": {"height_m": height_mm * 1e-3},
                                                                  "t_over_tc": t_over_tc}

    def verdict(*pairs):
        runs, summaries = zip(*pairs)
        return scenes_results.annulus_trend(runs, summaries)[2]
    assert verdict(annulus(0.0, 4.4), annulus(5.0, 3.6)).startswith("holds")
    assert verdict(annulus(0.1, 3.4), annulus(5.0, 3.6)).startswith("does not hold")
    assert verdict(annulus(0.0, 4.4), annulus(5.0, 3.6, t_over_tc=0.5)).startswith("not checked")
    assert verdict(annulus(0.0, 4.4, count=2000), annulus(5.0, 3.6, count=2000)).startswith("not checked")
