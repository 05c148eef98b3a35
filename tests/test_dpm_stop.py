"""Flow stop, the steady and rest criteria (dpm.stopping), and the annulus bed height."""
import json
from types import SimpleNamespace

import numpy as np
import pytest

from dpm.cli import main
from dpm.scene import scene_directory

from test_dpm_scene import scene_copy

SCENES = scene_directory()


@pytest.mark.unit
def test_inflow_stops_and_the_run_ends_once_the_bed_is_at_rest(tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(scene_copy(tmp_path, "channel_stop_short")), "--out", str(out), "--quiet"]) == 0
    result = json.loads((out / "result.json").read_text())
    stop, dt = result["stop"], 0.5
    assert stop["flow_stop_time_s"] == pytest.approx(20.0, abs=dt / 2)
    # no parcel injected after the stop: the count at every later record is the final one, which is
    # phi_i Q t_stop over the parcel volume to within one parcel
    injected = [(r["time"], r["injected"]) for r in result["records"]]
    final = result["particle_counts"]["injected"]
    assert all(n == final for t, n in injected if t > stop["flow_stop_time_s"])
    parcel = 10 * np.pi / 6 * 73e-6 ** 3
    assert final * parcel == pytest.approx(0.2 * 2.0e-10 * 20.0, abs=parcel)
    assert result["particle_counts"]["balance"] == 0
    # zero flux through the inflow face afterwards: every normal velocity node on x- is held at 0
    with np.load(out / "checkpoint.npz") as z:
        u = z["fluid_u0"].reshape(11, 2, 8)
    assert np.all(u[0] == 0.0)
    # ended by the rest criterion, before the cap, with the mean settling velocity below 10% of
    # U_Stokes = (rho_p - rho_f) g d^2 / (18 eta_0) over the last rest_window of records
    rest = stop["rest"]
    u_stokes = (2540.0 - 1220.0) * 9.81 * 73e-6 ** 2 / (18 * 0.1)
    assert rest["u_stokes_m_s"] == pytest.approx(u_stokes) and rest["threshold_m_s"] == pytest.approx(0.1 * u_stokes)
    assert stop["ended_by"] == "rest criterion" and rest["met"]
    assert rest["met_time_s"] == pytest.approx(result["final_time_s"]) and result["final_time_s"] < 100.0
    history = stop["history"]
    times, settling = np.array(history["time_s"]), np.array(history["mean_settling_m_s"])
    last = times >= rest["met_time_s"] - rest["window_s"] - 1e-9
    assert np.all(settling[last] < rest["threshold_m_s"]) and stop["final_mean_settling_m_s"] < rest["threshold_m_s"]
    assert settling[times < rest["met_time_s"] - rest["window_s"]].max() > rest["threshold_m_s"]  # not at rest before
    # the bed collapses: wherever a bed stood at the flow stop, the settled bed h0 (eps_bar 0.5)
    # lies below the flowing bed's top h (eps_bar 1 - phi_i); and there is a settled bed
    h, h0 = np.array(result["bed"]["h_m"]), np.array(result["bed"]["h0_m"])
    assert result["bed"]["h_time_s"] == stop["flow_stop_time_s"]
    assert result["bed"]["h0_time_s"] == result["final_time_s"]
    bed = h > 0
    assert bed.sum() >= 3 and np.all(h0[bed] <= h[bed]) and h0.max() > 0


@pytest.mark.unit
@pytest.mark.parametrize("measure", ["mean_settling", "mean_displacement"])
def test_resume_across_the_flow_stop_is_bit_identical(tmp_path, measure):
    # split before the stop (t = 20 s) and again after it: the second resume starts from a state
    # whose inflow is already stopped, which the fresh solver must take over from the checkpoint
    # (with the mean displacement, also the last record's positions it is measured from)
    scene = str(scene_copy(tmp_path, "channel_stop_short",
                           {'rest_measure = "mean_settling"': f'rest_measure = "{measure}"'}))
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["run", scene, "--out", str(straight), "--quiet", "--end", "30"]) == 0
    assert main(["run", scene, "--out", str(split), "--quiet", "--end", "16"]) == 0
    assert main(["run", scene, "--out", str(split), "--quiet", "--end", "24", "--resume"]) == 0
    with np.load(split / "checkpoint.npz") as z:
        assert json.loads(str(z["stop"]))["flow_stop_time"] == 20.0
    assert main(["run", scene, "--out", str(split), "--quiet", "--end", "30", "--resume"]) == 0
    with np.load(straight / "checkpoint.npz") as a, np.load(split / "checkpoint.npz") as b:
        assert int(a["step"]) == int(b["step"]) == 60
        for key in ("p_x", "p_v", "p_ids", "fluid_u0", "fluid_u2", "fluid_p", "injector", "stop"):
            assert a[key].tobytes() == b[key].tobytes(), key


@pytest.mark.unit
def test_the_mean_displacement_is_the_particles_motion_not_their_velocity():
    # parcels whose velocities settle at 1 mm/s while their positions rise by 2 um/s (what the MPPIC
    # packing does to a bed), one leaving and one arriving between the records: the measure is the
    # mean displacement along gravity, per s, of the parcels present at both records: -2 um/s
    from dpm.grid import Grid
    from dpm.stopping import StopCriteria, new_stop_record

    grid = Grid.from_box((0, 0, 0), (0.1, 1e-3, 1e-3), (20, 2, 10))
    stop = StopCriteria(grid, 0.5, 1, rest_speed=1e-6, rest_measure="mean_displacement")
    rng = np.random.default_rng(7)
    x = rng.uniform(0, 1e-3, (50, 3))
    v = np.tile([0.0, 0.0, -1e-3], (50, 1))

    def state(t, ids, x):
        return SimpleNamespace(time=t, step=int(round(2 * t)), stop=record, rest_positions=positions[0],
                               particles=SimpleNamespace(x=x, v=v[:len(ids)], ids=ids, n=len(ids)),
                               fluid=SimpleNamespace(porosity=np.ones(grid.n_cells)))
    record, positions = new_stop_record(), [None]
    record["flow_stop_time"] = 0.0
    first = state(1.0, np.arange(50), x)
    assert not stop.after_step(first)
    positions[0] = first.rest_positions
    moved = x[1:] + [0.0, 0.0, 2e-6 * 2.0]                         # ids 1..49 rose by 4 um in 2 s
    later = state(3.0, np.append(np.arange(1, 50), 99), np.vstack([moved, [[5e-4, 5e-4, 0.0]]]))
    stop.after_step(later)
    assert np.isnan(record["mean_displacement"][0])                # no earlier record
    assert record["mean_displacement"][1] == pytest.approx(-2e-6, rel=1e-9)
    assert record["mean_settling"][1] == pytest.approx(1e-3)        # the velocities say otherwise


@pytest.mark.unit
def test_a_checkpoint_without_a_stop_record_still_resumes(tmp_path):
    # checkpoints written before the stop record existed: the run resumes with nothing stopped
    scene = str(scene_copy(tmp_path, "settling_box"))
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert main(["run", scene, "--out", str(straight), "--quiet", "--end", "0.03"]) == 0
    assert main(["run", scene, "--out", str(split), "--quiet", "--end", "0.02"]) == 0
    with np.load(split / "checkpoint.npz") as z:
        arrays = {k: z[k] for k in z.files if k != "stop"}
    np.savez(split / "checkpoint.npz", **arrays)
    assert main(["run", scene, "--out", str(split), "--quiet", "--end", "0.03", "--resume"]) == 0
    with np.load(straight / "checkpoint.npz") as a, np.load(split / "checkpoint.npz") as b:
        for key in ("p_x", "p_v", "fluid_u2"):
            assert a[key].tobytes() == b[key].tobytes(), key


@pytest.mark.unit
@pytest.mark.parametrize("written", [3, None])
def test_the_fluid_fallback_count_survives_a_resume(tmp_path, written):
    # the count of steps the direct solver took over is the run's, not the last process's: a
    # checkpoint holding 3 resumes at 3 (no fallback in this scene after it); one written before the
    # counter existed resumes at 0
    scene = str(scene_copy(tmp_path, "settling_box"))
    out = tmp_path / "out"
    assert main(["run", scene, "--out", str(out), "--quiet", "--end", "0.02"]) == 0
    with np.load(out / "checkpoint.npz") as z:
        arrays = {k: z[k] for k in z.files}
    names, counts = list(arrays["counter_names"]), arrays["counters"].copy()
    k = names.index("fluid_fallbacks")
    assert counts[k] == 0
    if written is None:
        arrays["counter_names"], arrays["counters"] = np.delete(arrays["counter_names"], k), np.delete(counts, k)
    else:
        counts[k] = written
        arrays["counters"] = counts
    np.savez(out / "checkpoint.npz", **arrays)
    assert main(["run", scene, "--out", str(out), "--quiet", "--end", "0.03", "--resume"]) == 0
    records = json.loads((out / "result.json").read_text())["records"]
    assert records[-1]["fluid_fallbacks"] == (written or 0) and records[-1]["time"] == pytest.approx(0.03)


def _bed_state(grid, level, height, step, time, v):
    """A state whose eps_bar(z) is linear through ``level`` at ``height`` (m above the bottom), so
    that the crossing interpolated between cell centres is exactly ``height``."""
    z = grid.cell_centres(2) - grid.origin[2]
    eps = np.broadcast_to(level + 40.0 * (z - height), grid.shape).reshape(-1)
    return SimpleNamespace(time=time, step=step, fluid=SimpleNamespace(porosity=eps),
                           particles=SimpleNamespace(v=v, n=len(v)))


@pytest.mark.unit
def test_steady_and_rest_criteria_are_met_when_their_windows_first_hold():
    from dpm.grid import Grid
    from dpm.stopping import StopCriteria, new_stop_record

    # no bed until t0 = 10 s, then h = h_inf (1 - exp(-(t - t0) / tau)); records every c = 0.5 s;
    # steady when the means of h over the last n = W / c records and the n before differ by <= tol:
    # h_inf / n (e^{W/tau} - 1)^2 / (e^{c/tau} - 1) e^{-(t - t0)/tau} <= tol
    grid = Grid.from_box((0, 0, 0), (0.1, 1e-3, 1e-3), (20, 2, 10))
    dt, every, h_inf, tau, t0, tol, window = 0.1, 5, 6e-4, 4.0, 10.0, 1e-5, 5.0
    stop = StopCriteria(grid, dt, every, "steady", True, 0.05, tol, window, 0.95, 0.02, rest_speed=1e-5,
                        rest_window=2.0, rest_measure="max_speed")
    record = new_stop_record()
    c = every * dt
    t_steady = t0 + tau * np.log(h_inf * (np.exp(window / tau) - 1) ** 2 / ((window / c) * tol * (np.exp(c / tau) - 1)))
    ended = None
    for step in range(1, 1000):
        t = step * dt
        h = 0.0 if t < t0 else h_inf * (1 - np.exp(-(t - t0) / tau))
        # every particle slows as exp(-(t - t_stop) / 1 s) from 1e-4 m/s once the flow has stopped
        t_stop = record["flow_stop_time"]
        speed = 1e-4 if np.isnan(t_stop) else 1e-4 * np.exp(-(t - t_stop) / 1.0)
        state = _bed_state(grid, 0.95, h, step, t, np.full((3, 3), speed / np.sqrt(3)))
        state.stop = record
        if stop.after_step(state):
            ended = t
            break
    grid_time = np.ceil(t_steady / (every * dt) - 1e-9) * every * dt         # the first record after it
    assert record["steady_time"] == pytest.approx(grid_time) and record["flow_stop_time"] == record["steady_time"]
    assert np.all(np.abs(np.array(record["h_station"])[np.array(record["times"]) < t0]) < 1e-15)   # no bed yet
    x = grid.cell_centres(0)
    stations = x[(x >= 0.01) & (x <= 0.09)]
    h_stop = h_inf * (1 - np.exp(-(grid_time - t0) / tau))
    np.testing.assert_allclose(record["h_at_stop"], np.full(len(stations), h_stop))
    # at rest once the speed stayed below 1e-5 m/s for 2 s: the first record at or after
    # t_stop + ln(10) s, plus the window
    t_rest = grid_time + np.log(10.0) + 2.0
    assert ended == record["rest_time"] == pytest.approx(np.ceil(t_rest / (every * dt) - 1e-9) * every * dt)


@pytest.mark.unit
@pytest.mark.parametrize("spacing, layers", [(1.0, 20), (1.1, 18)])
def test_annulus_bed_height_and_packing_of_a_known_lattice(spacing, layers):
    from dpm.diagnostics import annulus_bed

    # the seed's annulus (R_i 25 mm, R_o 50 mm, 10 mm deep, axis x): a simple cubic lattice of
    # d = 200 um spheres, spacing s, whose layers fill [z_b, z_b + n s] above the outer wall's
    # bottom z_b = -R_o (every site whose sphere lies inside the annulus)
    ri, ro, length, d = 0.025, 0.05, 0.01, 2e-4
    s = spacing * d
    height = layers * s
    axes = (np.arange(s / 2, length, s), np.arange(-0.02 + s / 2, 0.02, s), -ro + s / 2 + s * np.arange(layers))
    x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    r = np.hypot(x[:, 1], x[:, 2])
    x = x[(r <= ro - d / 2) & (x[:, 0] <= length - d / 2)]
    band = 0.005
    bed = annulus_bed(x, np.full(len(x), d / 2), np.full(len(x), np.pi / 6 * d ** 3),
                      {"inner_radius": ri, "outer_radius": ro, "centre": [0, 0, 0], "axis": 0}, length, band)
    # its packing: the spheres in the band over the band's area under z_b + H inside the outer
    # circle, in closed form: 2 w (H - R_o) + w sqrt(R_o^2 - w^2) + R_o^2 asin(w / R_o)
    area = 2 * band * (height - ro) + band * np.sqrt(ro ** 2 - band ** 2) + ro ** 2 * np.arcsin(band / ro)
    packing = np.sum(np.abs(x[:, 1]) < band) * np.pi / 6 * d ** 3 / (area * length)
    assert bed["packing"] == pytest.approx(packing, rel=0.01)
    # the lattice's own packing pi/6 / (s/d)^3 less the sites the curved wall cuts off (2-4% here)
    assert 0.94 < packing / (np.pi / 6 / spacing ** 3) < 0.99
    # height within a tenth of a diameter for touching spheres (exact on a flat wall; the curved
    # bottom lowers phi_bed and lifts the half-level crossing), a fifth for the loose lattice
    assert bed["height_m"] == pytest.approx(height, abs=(0.1 if spacing == 1.0 else 0.2) * d)


BAD_STOPS = {
    "stop time after the end": ("channel_stop_short", {"flow_stop = 20.0": "flow_stop = 200.0"}, "stop.flow_stop"),
    "stop time neither a time nor steady": ("channel_stop_short", {"flow_stop = 20.0": 'flow_stop = "later"'},
                                            "stop.flow_stop"),
    "rest fraction never met": ("channel_stop_short", {"rest_speed_fraction = 0.1": "rest_speed_fraction = 0.0"},
                                "stop.rest_speed_fraction"),
    "rest while the inflow never stops": ("channel_stop_short", {"flow_stop = 20.0": ""}, "never stops"),
    "rest first checked after the end": ("channel_stop_short",
                                         {"rest_window = 2.0": "rest_window = 2.0\nrest_after = 99.0"},
                                         "stop.rest_after"),
    "unknown rest measure": ("channel_stop_short", {'rest_measure = "mean_settling"': 'rest_measure = "median"'},
                             "stop.rest_measure"),
    "steady station outside the box": ("channel_stop_short",
                                       {"flow_stop = 20.0": "flow_stop = 20.0\nsteady_station = 0.02"},
                                       "stop.steady_station"),
    # output.bed_window = 1 mm: the station must lie at least 0.5 mm from the ends
    "steady station too close to an end": ("channel_stop_short",
                                           {"flow_stop = 20.0": "flow_stop = 20.0\nsteady_station = 0.0003"},
                                           "stop.steady_station"),
    "steady without inflow": ("settling_box", {"[time]": '[stop]\nflow_stop = "steady"\n\n[time]'}, "stop.flow_stop"),
    "steady station without inflow": ("settling_box", {"[time]": "[stop]\nsteady_station = 0.002\n\n[time]"},
                                      "stop.steady_station"),
}


@pytest.mark.unit
@pytest.mark.parametrize("case", sorted(BAD_STOPS))
def test_bad_stop_exits_2_with_the_key_named_and_writes_nothing(tmp_path, capsys, case):
    name, edit, expected = BAD_STOPS[case]
    out = tmp_path / "out"
    assert main(["run", str(scene_copy(tmp_path, name, edit)), "--out", str(out)]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.unit
def test_keys_prints_every_stop_key_with_its_units(capsys):
    from dpm.scene import SCHEMA

    assert main(["keys"]) == 0
    out = capsys.readouterr().out
    section = out[out.index("[stop]"):].split("\n[")[0]
    assert all(key in section for key in SCHEMA["stop"])
    assert "U_Stokes = (rho_p - rho_f) |g| d^2 / (18 eta_0)" in section and ", s" in section and ", m" in section


@pytest.mark.unit
def test_keys_prints_the_dem_sleep_keys_with_their_units(capsys):
    assert main(["keys"]) == 0
    out = capsys.readouterr().out
    section = out[out.index('(collisions.model = "dem_hertz")'):].split("\n[")[0]
    for key, unit in (("sleep", "bool"), ("sleep_speed", "m/s"), ("sleep_acceleration", "m/s^2"),
                      ("sleep_steps", "int"), ("wake_acceleration", "m/s^2"), ("multirate", "bool")):
        line = next(row for row in section.splitlines() if row.split()[0] == key)
        assert unit in line and "default" in line, line
