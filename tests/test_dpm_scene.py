"""Scenes, the dpm-settle CLI, injection/removal counts, checkpoint and resume, bad input."""
import json
import shutil

import numpy as np
import pytest

from dpm.cli import main, read_records
from dpm.scene import SceneError, check_scene, list_scenes, load_scene, scene_directory

SCENES = scene_directory()


@pytest.mark.unit
def test_every_shipped_scene_is_valid_and_listed(capsys):
    names = {name for name, _, _ in list_scenes()}
    for needed in ("channel_el0", "channel_el30", "annulus_el0", "annulus_el0p1", "annulus_el5", "settling_box",
                   "channel_section", "channel_inflow_short", "channel_stop_short", "annulus_small"):
        assert needed in names
    assert main(["list"]) == 0
    assert "annulus_el5" in capsys.readouterr().out
    assert main(["keys"]) == 0
    assert "kg/m^3" in capsys.readouterr().out          # units are documented with the keys
    el30 = load_scene(SCENES / "channel_el30.toml")
    # El = Wi/Re = 30 on the channel width: lambda = El rho W^2 / eta_0 = 0.366 s, Wi = lambda U / W = 2.05
    from dpm.scene import relaxation_time
    assert relaxation_time(el30["fluid"]) == pytest.approx(30 * 1220 * 1e-6 / 0.1)


def scene_copy(tmp_path, name, edit=None):
    """A shipped scene copied next to its closure file, optionally edited (text replacement)."""
    text = (SCENES / f"{name}.toml").read_text()
    for old, new in (edit or {}).items():
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    shutil.copy(SCENES / "seed_eq15_closure.json", tmp_path)
    return path


@pytest.mark.unit
def test_injection_and_outlet_removal_are_counted(tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(scene_copy(tmp_path, "channel_inflow_short")), "--out", str(out), "--quiet"]) == 0
    result = json.loads((out / "result.json").read_text())
    counts = result["particle_counts"]
    assert counts["injected"] > 0 and counts["removed"] > 0     # suspension in, and out through the outlet
    assert counts["balance"] == 0                               # none created or lost anywhere else
    # the injected volume is phi_i Q t to within one parcel
    d, weight, phi, Q, t = 73e-6, 20.0, 0.05, 100e-6 / 3600, 3.0
    assert counts["injected"] * weight * np.pi / 6 * d ** 3 == pytest.approx(phi * Q * t, abs=weight * np.pi / 6 * d ** 3)
    assert result["wall_time_s"] > 0 and result["version"] and result["scene"]["injection"]["seed"] == 3


@pytest.mark.unit
@pytest.mark.parametrize("method", ["direct", "fieldsplit", "lsc"])
def test_resume_from_checkpoint_gives_the_same_answer(tmp_path, method):
    # fieldsplit and lsc reuse their preconditioner for 5 steps and warm-start: the split falls on step 10
    scene = scene_copy(tmp_path, "settling_box", {"[time]": f'[solver]\nmethod = "{method}"\n'
                                                            f'preconditioner_reuse = 5\n\n[time]'})
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["run", str(scene), "--out", str(straight), "--quiet", "--end", "0.03"]) == 0
    assert main(["run", str(scene), "--out", str(split), "--quiet", "--end", "0.02"]) == 0
    assert main(["run", str(scene), "--out", str(split), "--quiet", "--end", "0.03", "--resume"]) == 0
    with np.load(straight / "fields.npz") as a, np.load(split / "fields.npz") as b:
        for key in ("porosity", "velocity_u", "velocity_w"):
            assert a[key].tobytes() == b[key].tobytes()
    with np.load(straight / "checkpoint.npz") as a, np.load(split / "checkpoint.npz") as b:
        assert a["p_x"].tobytes() == b["p_x"].tobytes() and int(a["step"]) == int(b["step"]) == 15
    # the whole history, also of the resumed run (records.jsonl is read back up to the checkpoint)
    records = [json.loads((d / "result.json").read_text())["records"] for d in (straight, split)]
    assert [r["step"] for r in records[1]] == [5, 10, 15] and records[1] == records[0]
    assert read_records(split / "records.jsonl") == records[0]



@pytest.mark.unit
@pytest.mark.parametrize("model, parameters, state", [
    ("dem_hertz", "impact_velocity = 0.05\n", ("spring", "wall_spring", "x_built")),
    ("dem_hertz", "impact_velocity = 0.05\nmultirate = true\n", ("spring", "wall_spring", "multirate_stats")),
    # sleep: the first spheres on the floor fall asleep before the split (sleep_steps 2)
    ("dem_hertz", "impact_velocity = 0.05\nmultirate = true\nsleep = true\nsleep_steps = 2\nsleep_speed = 2e-3\n",
     ("sleep_asleep", "spring", "wall_spring", "sleep_quiet", "sleep_rest", "sleep_wall", "sleep_pair_keys",
      "sleep_pair_springs", "multirate_stats")),
    ("mppic", "", ("step",)),
    # the implicit packing's acceleration is made afresh each step before the fluid solve
    ("mppic", 'packing = "implicit"\n', ("step",))])
def test_collision_model_resumes_bit_identically(tmp_path, model, parameters, state):
    # 200 spheres packed at ~1.1 d fall onto the floor: with DEM, sliding contacts with tangential
    # springs (and the Verlet list they live in) exist when the run is split at step 10 (multi-rate:
    # the sub-steps are decided afresh from the state each step); with MPPIC the step count seeds
    # the isotropy model's random numbers
    scene = scene_copy(tmp_path, "settling_box", {
        "upper = [4.0e-3, 4.0e-3, 4.0e-3]": "upper = [2.0e-3, 2.0e-3, 4.0e-3]",
        "cells = [3, 3, 3]": "cells = [2, 2, 4]", "periodic = [true, true, true]": "periodic = [true, true, false]",
        "balance_weight = true": "balance_weight = false",
        'placement = "random"': 'placement = "lattice"\nregion_upper = [2.0e-3, 2.0e-3, 0.8e-3]',
        "count = 1528": "count = 200",
        "[time]": f'[collisions]\nmodel = "{model}"\n'
                  + (f"[collisions.parameters]\n{parameters}" if parameters else "") + "\n[time]"})
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["run", str(scene), "--out", str(straight), "--quiet", "--end", "0.03"]) == 0
    assert main(["run", str(scene), "--out", str(split), "--quiet", "--end", "0.02"]) == 0
    with np.load(split / "checkpoint.npz") as z:
        assert np.abs(z[f"collisions_{state[0]}"]).max() > 0     # the split falls inside contacts / isotropy
    assert main(["run", str(scene), "--out", str(split), "--quiet", "--end", "0.03", "--resume"]) == 0
    with np.load(straight / "checkpoint.npz") as a, np.load(split / "checkpoint.npz") as b:
        assert int(a["step"]) == int(b["step"]) == 15
        for key in ("p_x", "p_v", "p_omega", "fluid_u2") + tuple(f"collisions_{name}" for name in state):
            assert a[key].tobytes() == b[key].tobytes(), key


@pytest.mark.unit
def test_parcels_are_resorted_by_cell_without_changing_the_physics(tmp_path):
    def run(every, end="0.03"):
        scene = scene_copy(tmp_path, "settling_box", {"[time]": f"[solver]\nsort_every = {every}\n\n[time]"})
        out = tmp_path / f"sort{every}"
        assert main(["run", str(scene), "--out", str(out), "--quiet", "--end", end]) == 0
        with np.load(out / "checkpoint.npz") as z:
            return json.loads((out / "result.json").read_text()), {k: z[k] for k in ("p_x", "p_ids", "fluid_u2")}
    result, sorted_run = run(5)                     # 15 steps: sorted after steps 5, 10 and 15
    assert result["particle_sort"] == {"every_steps": 5, "sorts": 3}
    from dpm.grid import Grid
    box = load_scene(SCENES / "settling_box.toml")["domain"]
    grid = Grid.from_box(box["lower"], box["upper"], box["cells"], box["periodic"])
    cell = np.empty(len(sorted_run["p_x"]), np.int64)
    from dpm import kernels
    kernels.locate(sorted_run["p_x"], *grid.as_arrays(), cell)
    assert np.all(np.diff(cell) >= 0)               # the saved parcels are in cell order
    assert not np.all(np.diff(sorted_run["p_ids"]) > 0)
    _, unsorted = run(1000)
    by_id = np.argsort(sorted_run["p_ids"])
    # the same parcels at the same places: only the order of round-off differs
    np.testing.assert_allclose(sorted_run["p_x"][by_id], unsorted["p_x"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(sorted_run["fluid_u2"], unsorted["fluid_u2"], rtol=0,
                               atol=1e-9 * np.abs(unsorted["fluid_u2"]).max())
    assert main(["run", str(scene_copy(tmp_path, "settling_box", {"[time]": "[solver]\nsort_every = 0\n\n[time]"})),
                 "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    assert not (tmp_path / "bad").exists()

@pytest.mark.unit
def test_annulus_scene_runs_with_dem_and_keeps_particles_out_of_the_walls(tmp_path):
    out = tmp_path / "out"
    path = scene_copy(tmp_path, "annulus_small", {"end = 0.05": "end = 0.02"})
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    with np.load(out / "checkpoint.npz") as z:
        x = z["p_x"]
    r = np.hypot(x[:, 1], x[:, 2])
    assert len(x) == 2000
    assert r.min() > 0.005 and r.max() < 0.01        # between the cylinders
    assert (out / "porosity_xz.png").exists() and (out / "bed_height.png").exists()


BAD_SCENES = {
    "unknown key": ({"viscosity = 0.01": "viscosity = 0.01\nviscosityy = 1.0"}, "fluid.viscosityy"),
    "wrong type": ({"count = 1528": 'count = "many"'}, "particles.count"),
    "missing value": ({"dt = 2.0e-3\n": ""}, "time.dt"),
    "unknown section": ({"[time]": "[times]"}, "times"),
    "bad model": ({'model = "richardson_zaki"': 'model = "ergun"'}, "drag.model"),
    # no [drag] section: the default model is the closure, whose file must be named
    "no closure file": ({'[drag]\nmodel = "richardson_zaki"\n': ""}, "drag.file is missing"),
    # 1e9 parcels of the box need ~1 TB: refused with the estimate, before any array is made
    "more memory than the machine": ({"count = 1528": "count = 1000000000"}, "particles.count"),
    # settling_box records every 5 steps: a VTK frame between records could not be written
    "vtk cadence off the records": ({"[output]": "[output]\nvtk = true\nvtk_every = 7"}, "output.vtk_every (7)"),
    "weak stabilisation": ({"viscosity = 0.01": "viscosity = 0.01\nstabilisation = 0.5"},
                           "fluid.stabilisation must be >= 1"),
    "no records": ({"\nevery = 5\n": "\nevery = 0\n"}, "output.every must be >= 1"),
    "particles inside a wall": ({"[time]": '[[walls]]\ntype = "plane"\npoint = [0.0, 0.0, 2.0e-3]\n'
                                           'normal = [0.0, 0.0, 1.0]\n\n[time]',
                                 'placement = "random"': 'placement = "random"\nregion_lower = [0.0, 0.0, 0.0]'},
                                "inside wall"),
}
_DEM = '[collisions]\nmodel = "dem_hertz"\n[collisions.parameters]\nmultirate = {multirate}\n{key}\n\n[time]'
for _key, _multirate, _expected in (("sleep = 1", "true", "sleep must be true or false, got 1"),
                                    ("sleep = true", "false", "sleep must be false unless multirate = true"),
                                    ("sleep_speed = -1.0", "true", "sleep_speed must be > 0 m/s"),
                                    ("sleep_steps = 0", "true", "sleep_steps must be an integer >= 1"),
                                    ("wake_acceleration = 0.1", "true", "wake_acceleration must be > "
                                                                        "sleep_acceleration")):
    BAD_SCENES[f"dem {_key}"] = ({"[time]": _DEM.format(multirate=_multirate, key=_key)}, _expected)


@pytest.mark.unit
@pytest.mark.parametrize("case", sorted(BAD_SCENES))
def test_bad_scene_exits_2_with_the_parameter_named_and_writes_nothing(tmp_path, capsys, case):
    edit, expected = BAD_SCENES[case]
    path = scene_copy(tmp_path, "settling_box", edit)
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out)]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.unit
def test_dem_step_too_large_and_wrong_closure_are_rejected_before_output(tmp_path, capsys):
    out = tmp_path / "out"
    path = scene_copy(tmp_path, "annulus_small", {"[collisions]\nmodel = \"dem_hertz\"":
                                                  "[collisions]\nmodel = \"dem_hertz\"\nparameters = { dt = 1.0e-2 }"})
    assert main(["run", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "dt" in err and "too large" in err
    path = scene_copy(tmp_path, "annulus_small", {'law = "seed_eq15"': 'law = "van_der_hoef"'})
    assert main(["run", str(path), "--out", str(out)]) == 2
    assert "drag.law" in capsys.readouterr().err
    document = json.loads((tmp_path / "seed_eq15_closure.json").read_text())
    document["version"] = 99
    (tmp_path / "seed_eq15_closure.json").write_text(json.dumps(document))
    path = scene_copy(tmp_path, "settling_box", {'model = "richardson_zaki"':
                                                 'model = "closure"\nfile = "seed_eq15_closure.json"\nlaw = "seed_eq15"'})
    (tmp_path / "seed_eq15_closure.json").write_text(json.dumps(document))
    assert main(["run", str(path), "--out", str(out)]) == 2
    assert "version" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.unit
def test_scene_checks_types_inside_lists_and_boundaries():
    base = {"scene": {"name": "x"}, "domain": {"lower": [0, 0, 0], "upper": [1, 1, 1], "cells": [2, 2, 2]},
            "fluid": {"density": 1.0, "viscosity": 1.0}, "time": {"dt": 0.1, "end": 1.0}}
    assert check_scene(base).name == "x"
    with pytest.raises(SceneError, match=r"domain.cells\[1\]"):
        check_scene({**base, "domain": {**base["domain"], "cells": [2, 2.5, 2]}})
    with pytest.raises(SceneError, match="boundaries.x-.flowrate"):
        check_scene({**base, "boundaries": {"x-": {"kind": "inflow", "flowrate": 1.0}}})
    with pytest.raises(SceneError, match="boundaries.x-.kind"):
        check_scene({**base, "boundaries": {"x-": {"flow_rate": 1.0}}})


@pytest.mark.unit
def test_bed_heights_from_a_known_porosity_field():
    from dpm.diagnostics import bed_height_profile, crossing_height, section_porosity
    from dpm.grid import Grid

    # a bed whose top rises linearly along x: eps = 0.4 below z_b(x) = 1 mm + 0.1 x, 0.95 above
    grid = Grid.from_box((0, 0, 0), (0.05, 1e-3, 5e-3), (50, 2, 50))
    xc, zc = grid.cell_centres(0), grid.cell_centres(2)
    top = 1e-3 + 0.1 * xc
    eps = np.where(zc[None, None, :] < top[:, None, None], 0.4, 0.95) * np.ones(grid.shape)
    z_profile = section_porosity(grid, eps.reshape(-1), 0.025, 5e-3)   # Eq. 20 window [x - H/2, x + H/2]
    assert z_profile[0] == pytest.approx(0.4) and z_profile[-1] == pytest.approx(0.95)
    x, h = bed_height_profile(grid, eps.reshape(-1), 0.95 - 1e-9, 1e-3, stations=xc[10:40:10])
    np.testing.assert_allclose(h, top[10:40:10], atol=grid.spacing[2])   # within one cell of the true top
    assert crossing_height(zc, np.full(zc.size, 0.99), 0.5) == pytest.approx(0.0)   # no bed
    assert np.isnan(crossing_height(zc, np.full(zc.size, 0.3), 0.5))               # all bed


@pytest.mark.unit
def test_memory_estimate_counts_the_injection_to_the_end():
    from dpm.grid import Grid
    from dpm.scene import BYTES_PER_CELL, BYTES_PER_PARCEL, memory_estimate

    scene = load_scene(SCENES / "channel_el0.toml")
    d = scene["domain"]
    need = memory_estimate(scene, Grid.from_box(d["lower"], d["upper"], d["cells"], d["periodic"]))
    # phi_i Q t_end over the volume of a parcel of 10 spheres of 73 um: 6.8e5 parcels over the 1000 s
    # cap (the flow stops once h is steady, at a time not known in advance)
    injected = 0.05 * 100e-6 / 3600 * 1000.0 / (10 * np.pi / 6 * 73e-6 ** 3)
    assert need["parcels"] == pytest.approx(injected, abs=1)
    assert need["cells"] == 2000 * 4 * 10
    assert need["bytes"] == need["parcels"] * BYTES_PER_PARCEL["mppic"] + need["cells"] * BYTES_PER_CELL
    # a flow stop at a time ends the injection there
    scene["stop"]["flow_stop"] = 200.0
    assert memory_estimate(scene, Grid.from_box(d["lower"], d["upper"], d["cells"]))["parcels"] == pytest.approx(
        injected / 5, abs=1)


@pytest.mark.unit
def test_paraview_series_reads_back_with_the_run_state(tmp_path):
    pv = pytest.importorskip("pyvista")
    out = tmp_path / "out"
    path = scene_copy(tmp_path, "settling_box", {"[output]": "[output]\nvtk = true"})
    assert main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    fields = np.load(out / "fields.npz")
    series = pv.get_reader(str(out / "grid.pvd"))
    # every = 5 over 20 steps of 2 ms: t = 0.01 ... 0.04 s
    np.testing.assert_allclose(series.time_values, [0.01, 0.02, 0.03, 0.04], rtol=1e-9)
    grid = pv.read(out / "vtk" / "grid_000020.vtr")
    assert grid.n_cells == 27 and grid.bounds[1] == pytest.approx(4e-3)
    # cell (i, j, k) of the run's porosity is VTK cell i + 3 j + 9 k, at that cell's centre
    eps = fields["porosity"]
    centres = grid.cell_centers().points
    k = int(np.argmin(eps.reshape(-1)))
    i, j, m = np.unravel_index(k, eps.shape)
    vtk_index = i + 3 * j + 9 * m
    assert grid.cell_data["porosity"][vtk_index] == pytest.approx(eps[i, j, m], rel=1e-8)
    # VTK's cell-centre filter returns single precision points
    np.testing.assert_allclose(centres[vtk_index], (np.array([i, j, m]) + 0.5) * 4e-3 / 3, rtol=1e-6)
    particles = pv.read(out / "vtk" / "particles_000020.vtp")
    assert particles.n_points == 1528
    np.testing.assert_allclose(particles.point_data["diameter"], 200e-6)
    # the parcels' volume over the box is the solid fraction the porosity field holds
    solid = (np.pi / 6 * particles.point_data["diameter"] ** 3 * particles.point_data["weight"]).sum() / 4e-3 ** 3
    assert solid == pytest.approx(1 - eps.mean(), rel=1e-9)
