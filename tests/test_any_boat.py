"""Any boat in closed loop: the boat's measured capability, weights in its units, maps it can fly, and the
test boat (tests/boats.py: 3 x the Heron's thrust, a quarter of its yaw-rate range) tracking and flying."""
from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from usv_nmpc.cli import main
from usv_nmpc.config import NU_MAX
from usv_nmpc.control.mission_fit import YAW_RATE_FRACTION, check_mission, fit_mission
from usv_nmpc.control.missions import get_mission, mission_from_dict
from usv_nmpc.data.capability import BoatCapability, capability_from_data, measure_capability
from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.data.top_speed import measure_top_speed
from usv_nmpc.plant import HeronPlant

from boats import Catamaran


@pytest.fixture(scope="module")
def heron_capability():
    return measure_capability(HeronPlant())


# ----------------------------------------------------------------------------- capability
def test_heron_capability_is_its_top_speed_and_table_4_4_yaw_rate(heron_capability):
    cap = heron_capability
    assert cap.top_speed_ahead == measure_top_speed(HeronPlant())["top_speed"]  # one top speed, not two
    assert cap.turns_left[-1].r == pytest.approx(NU_MAX[2], rel=0.01)  # full differential: Table 4.4's r range
    assert 1.5 < cap.top_speed_astern < cap.top_speed_ahead and cap.max_deceleration > cap.max_acceleration > 1.0
    rates = [cap.yaw_rate_at(u) for u in np.linspace(0.5, cap.top_speed_ahead, 8)]
    assert all(a > b for a, b in zip(rates, rates[1:])) and cap.yaw_rate_at(3.0) == 0.0  # faster: turns less
    assert cap.turning_radius_at(1.5) == pytest.approx(3.3, abs=0.1)  # the S map's 4 m arcs fit at 1.5 m/s
    assert BoatCapability.from_dict(json.loads(json.dumps(cap.to_dict()))) == cap


def test_a_capability_from_the_user_or_a_bad_one(heron_capability):
    given = BoatCapability.from_dict({"top_speed_ahead": 2.0, "top_speed_astern": 1.0, "max_acceleration": 1.0,
                                      "max_deceleration": 1.5, "yaw_rate_at_rest": 0.8})
    assert given.source == "given" and given.yaw_rate_at(1.0) == pytest.approx(0.4)  # linear to 0 at top speed
    with pytest.raises(ValueError, match=r"capability: unknown key\(s\) \['top_speed'\]"):
        BoatCapability.from_dict({**heron_capability.to_dict(), "top_speed": 3.0})
    with pytest.raises(ValueError, match=r"capability: missing key\(s\) \['yaw_rate_at_rest'\]"):
        BoatCapability.from_dict({k: v for k, v in heron_capability.to_dict().items() if k != "yaw_rate_at_rest"})


def test_the_capability_from_data_is_a_lower_bound(heron_capability):
    """Behind ws:// the boat is not driven full ahead: the record's envelope, never above the step tests."""
    ds = collect_dataset(120.0, 0, progress=False)
    cap = capability_from_data(ds)
    assert cap.source == "data" and "lower bound" in cap.notes[0]
    assert 0.5 * heron_capability.top_speed_ahead < cap.top_speed_ahead <= heron_capability.top_speed_ahead + 0.02
    assert cap.yaw_rate_at_rest <= heron_capability.turns_left[-1].r + 0.02


def test_collect_records_the_capability_in_the_sidecar(tmp_path, capsys):
    out = tmp_path / "d.csv"
    assert main(["collect", "--duration", "20", "--out", str(out), "--no-progress"]) == 0
    assert "capability: top speed 2.74 m/s ahead" in capsys.readouterr().out
    side = json.loads(out.with_suffix(".json").read_text())
    assert BoatCapability.from_dict(side["capability"]).source == "step tests"


# ----------------------------------------------------------------------------- maps the boat can fly
def test_the_thesis_maps_are_unchanged_on_the_heron(heron_capability):
    for tag in ("star", "s"):
        m = get_mission(tag)
        fitted, check = fit_mission(m, heron_capability)
        assert fitted is m and check.ok and check.scale == 1.0
        assert check.needed_yaw_rate <= 0.9 * check.available_yaw_rate  # with a margin


SLOW = BoatCapability(top_speed_ahead=2.85, top_speed_astern=1.9, max_acceleration=1.9, max_deceleration=2.7,
                      yaw_rate_at_rest=0.3, source="given")


def test_a_slow_turner_gets_the_maps_scaled_until_it_can_fly_them():
    s = replace(get_mission("s"), u_ref=2.6)
    fitted, check = fit_mission(s, SLOW)
    g = 2.6 / 4.0 / (YAW_RATE_FRACTION * 0.3)
    assert check.ok and check.scale == pytest.approx(g) and fitted.start == s.start
    arcs = [seg.radius for seg in fitted.track.segments if hasattr(seg, "radius")]
    assert arcs == pytest.approx([4.0 * g] * 2) and fitted.track.length == pytest.approx(s.track.length * g)
    assert fitted.limits.time_limit_s == pytest.approx(60.0 * g)
    star, check = fit_mission(replace(get_mission("star"), u_ref=1.5), SLOW)
    assert check.ok and star.acceptance_radius == pytest.approx(1.5 / (YAW_RATE_FRACTION * 0.3))
    assert np.hypot(*star.waypoints[0]) == pytest.approx(15.0 * check.scale)  # the whole star, about its centre


def test_a_map_the_boat_cannot_fly_is_one_line_saying_why():
    m = mission_from_dict({"type": "path", "name": "tight", "u_ref": 2.0,
                           "segments": [{"type": "arc", "center": [0, 5], "radius": 5, "start_deg": -90,
                                         "sweep_deg": 180}]})
    check = check_mission(m, SLOW)
    assert not check.ok
    msg = check.message("SlowBoat")
    assert "\n" not in msg and msg.startswith("SlowBoat cannot fly map 'tight': its 5 m arcs at 2.00 m/s need a yaw "
                                              "rate of 0.400 rad/s, against 0.180 rad/s available (60% of the 0.300")


# ----------------------------------------------------------------------------- the test boat in closed loop
@pytest.fixture(scope="module")
def catamaran_model(tmp_path_factory):
    from usv_nmpc.models.fossen import FossenModel

    train = collect_dataset(300.0, 0, plant=Catamaran(seed=0), progress=False, capability=True)
    val = collect_dataset(100.0, 1, plant=Catamaran(seed=1), progress=False)
    model = FossenModel().fit(train, val, progress=False)
    folder = tmp_path_factory.mktemp("catamaran") / "fossen"
    model.save(folder)
    return model, folder


def test_the_test_boat_tracks_the_scaled_yaw_and_surge_tasks(catamaran_model):
    """Thesis weights in the boat's units: Q / k^2, R / 9 (3 x the thrust). With the thesis's SI weights the
    thrust penalty dominates and the yaw task tracks at 27 % (docs/your-boat.md)."""
    from usv_nmpc.control.controller import RtiController
    from usv_nmpc.control.options import VelocityOcpOptions
    from usv_nmpc.experiments.stages.velocity import run_velocity_task

    model, _ = catamaran_model
    controller = RtiController(model, VelocityOcpOptions(horizon=20))
    fits = {}
    for task in ("yaw", "surge"):
        _, met = run_velocity_task(model, task, 20, plant=Catamaran(), controller=controller)
        fits[task] = met["fit"]
    assert fits["yaw"] >= 85.0 and fits["surge"] >= 85.0, fits
    w = met["weights"]
    k = met["reference_scale"]
    assert w["Q"][2] == pytest.approx(1e4 / k[2] ** 2) and w["R"] == pytest.approx([0.5 / 9.0] * 2)
    assert w["factors"]["thrust"] == pytest.approx([3.0, 3.0]) and "boat's units" in w["source"]


def test_the_test_boat_flies_the_star_and_s_maps_fitted_to_it(catamaran_model):
    from usv_nmpc.experiments.stages.position import controller_for, fly, mission_speed
    from usv_nmpc.experiments.stages.position_fit import fit_to_boat

    model, _ = catamaran_model
    cap = model.boat.capability
    assert cap is not None and cap.yaw_rate_at_rest == pytest.approx(0.306, abs=0.005)  # from the sidecar
    ctrls = {"fossen": controller_for(model, 20)}
    for tag in ("star", "s"):
        m = get_mission(tag)
        u_ref, _ = mission_speed(m, None, cap.top_speed_ahead, heron=False)  # the position stage's speed
        mission, check = fit_to_boat(tag, replace(m, u_ref=u_ref), cap)
        assert check.ok and check.scale > 1.5  # a quarter of the Heron's yaw rate: larger maps
        run = fly(mission, {"fossen": model}, noise_std=0.1, plant="boats:Catamaran", controllers=ctrls)["fossen"]
        assert run.status == "completed", (tag, run.status, run.message)
        assert run.weights["R"] == pytest.approx([r / 9.0 for r in m.R])  # the map's weights in the boat's units


def test_control_position_refuses_a_map_file_the_boat_cannot_fly(catamaran_model, tmp_path, capsys):
    _, folder = catamaran_model
    path = tmp_path / "tight.json"
    path.write_text(json.dumps({"type": "path", "name": "tight", "u_ref": 2.5, "segments": [
        {"type": "line", "from": [0, 0], "to": [5, 0]},
        {"type": "arc", "center": [5, 3], "radius": 3, "start_deg": -90, "sweep_deg": 180}]}))
    code = main(["control", "position", "--map", str(path), "--model", "fossen", "--model-dir", str(folder),
                 "--plant", "boats:Catamaran", "--out", str(tmp_path / "run"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "Catamaran cannot fly map 'tight': its 3 m arcs at 2.50 m/s need a yaw rate of 0.833 rad/s" in err[0]
    assert not (tmp_path / "run").exists()


def test_the_latency_study_runs_on_the_test_boat():
    """The latency reaches a plant without a latency setting through the wrapper; each latency its own data."""
    from usv_nmpc.experiments.stages.latency import latency_applied, latency_jobs

    jobs, mse = latency_jobs([0.0, 0.05], 60.0, 30.0, {"msmlp": 1}, horizon=5, seed=0, models=["msmlp"],
                             plant_spec="boats:Catamaran")
    (a, b) = (j["train"] for j in jobs)
    assert a.meta["plant_limits"]["name"] == b.meta["plant_limits"]["name"] == "Catamaran"
    assert not np.array_equal(a.nu, b.nu) and np.array_equal(a.tau, b.tau)  # same excitation, other plant
    assert "generic wrapper" in latency_applied(b) and b.meta["plant"]["wrappers"][0]["fraction"] == 0.5
    assert all(math.isfinite(v) for v in mse["fossen"])
