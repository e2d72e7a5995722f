"""Your own boat downstream (and its bad input): the study file, the boat a model records,
NMPC bounds, task and mission scaling, reports, plant faults in the loop, and the whole study on the
example boat (examples/twinboat)."""
from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from usv_nmpc.cli import main
from usv_nmpc.config import NU_MAX, NU_MIN, THRUST_MAX, THRUST_MIN
from usv_nmpc.control import references as refs
from usv_nmpc.control.loop import run_closed_loop
from usv_nmpc.control.missions import get_mission
from usv_nmpc.control.options import PositionOcpOptions, VelocityOcpOptions
from usv_nmpc.data.collect import collect_dataset
from usv_nmpc.data.dataset import DatasetError, read_dataset, write_dataset
from usv_nmpc.data.normalization import Normalization
from usv_nmpc.data.top_speed import measure_top_speed
from usv_nmpc.experiments.stages.position import mission_speed
from usv_nmpc.experiments.study import StudyConfig, StudyFileError, load_study, resolve
from usv_nmpc.models.boat import DATA_MARGIN, HERON_RECORD, boat_from_data, thrust_bounds
from usv_nmpc.models.fossen import FossenModel
from usv_nmpc.plant import HERON_LIMITS, HeronPlant, Observation, make_plant
from usv_nmpc.plant.frames import MissionFramePlant

from test_boat_plugin import _ensure_twinboat

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def twinboat():
    _ensure_twinboat()
    import twinboat

    return twinboat


@pytest.fixture(scope="module")
def twin_data(twinboat):
    return (collect_dataset(120.0, 0, plant="twinboat", progress=False),
            collect_dataset(60.0, 1, plant="twinboat", progress=False))


# ----------------------------------------------------------------------------- study file
def test_thesis_study_file_is_the_defaults():
    assert load_study(ROOT / "studies" / "thesis.toml") == StudyConfig()


def _write(tmp_path, text: str) -> Path:
    p = tmp_path / "study.toml"
    p.write_text(text)
    return p


def test_unknown_key_is_named_with_file_and_line(tmp_path):
    p = _write(tmp_path, "[study]\nseed = 1\n\n[data]\ntrain_durration = 100.0\n")
    with pytest.raises(StudyFileError) as e:
        load_study(p)
    msg = str(e.value)
    assert f"{p}:5:" in msg and "'data.train_durration'" in msg and "train_duration" in msg


def test_wrong_type_is_named_with_file_and_line(tmp_path):
    p = _write(tmp_path, "# a comment\n[study]\nquick = true\nseeds = \"two\"\n")
    with pytest.raises(StudyFileError, match=rf"{p}:4: 'study.seeds' must be an integer, got 'two'"):
        load_study(p)
    p = _write(tmp_path, "[models]\ncompare = [\"fossen\", \"no-such-model\"]\n")
    with pytest.raises(StudyFileError, match=r"'models.compare' names unregistered model\(s\) \['no-such-model'\]"):
        load_study(p)


def test_command_line_overrides_the_file(tmp_path):
    p = _write(tmp_path, "[study]\nseed = 3\nquick = true\n[plant]\nspec = \"twinboat\"\n[plant.args]\nnoise_std = 0.2\n")
    cfg = resolve(p, {"study.seed": None, "study.quick": None})
    assert (cfg.study.seed, cfg.study.quick, cfg.plant.spec, cfg.plant.args) == (3, True, "twinboat",
                                                                                 {"noise_std": 0.2})
    cfg = resolve(p, {"study.seed": 5, "plant.spec": "builtin", "plant.args": {"substeps": 4}})
    assert (cfg.study.seed, cfg.plant.spec, cfg.plant.args) == (5, "builtin", {"noise_std": 0.2, "substeps": 4})


def test_bad_study_file_is_one_line_and_exit_2(tmp_path, capsys):
    p = _write(tmp_path, "[tasks]\nmissions = [\"star\", 3]\n")
    code = main(["reproduce", "--out", str(tmp_path / "out"), "--config", str(p)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and f"{p}:2:" in err[0] and "tasks.missions" in err[0]
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- the boat of a model
def test_heron_data_keeps_table_4_4_normalization_bit_identical():
    ds = collect_dataset(60.0, 0, progress=False)
    assert ds.meta["plant_limits"] == HERON_LIMITS.to_dict()
    rec = boat_from_data([ds])
    assert rec.is_heron and rec.normalization() == Normalization()
    ds.meta.pop("plant_limits")  # a record from before plant limits (or a bag): the Heron as before
    assert boat_from_data([ds]).normalization() == Normalization()


def test_declared_ranges_normalize_and_bound_another_boat(twin_data):
    rec = boat_from_data([twin_data[0]])
    norm = rec.normalization()
    assert norm.tau.lo == (-50.0, -50.0) and norm.tau.hi == (50.0, 50.0)
    assert norm.nu.lo == (-3.3, -1.43, -1.5) and rec.thrust_bounds == (-50.0, 50.0)
    assert rec.velocity_source == rec.thrust_source == "declared"


def test_undeclared_limits_come_from_data_with_a_margin_and_a_warning(twin_data):
    ds = twin_data[0].slice(0, len(twin_data[0]))
    ds.meta = dict(ds.meta, plant_limits=None)
    with pytest.warns(UserWarning, match="declares no limits.*training data"):
        rec = boat_from_data([ds])
    lo, hi = ds.nu.min(axis=0), ds.nu.max(axis=0)
    np.testing.assert_allclose(rec.normalization().nu.lo, lo - DATA_MARGIN * (hi - lo))
    np.testing.assert_allclose(rec.normalization().nu.hi, hi + DATA_MARGIN * (hi - lo))
    lo, hi = rec.thrust_bounds  # per thruster: never more than was seen
    assert np.array_equal(np.broadcast_to(lo, (2,)), ds.tau.min(axis=0))
    assert np.array_equal(np.broadcast_to(hi, (2,)), ds.tau.max(axis=0))


def test_model_folder_records_the_boat_and_refuses_another_boats_data(twin_data, tmp_path):
    train, val = twin_data
    model = FossenModel().fit(train, val, progress=False)
    model.save(tmp_path / "fossen")
    meta = json.loads((tmp_path / "fossen" / "model.json").read_text())
    assert meta["boat"]["name"] == "TwinBoat" and meta["boat"]["thrust"]["F_left"] == [-50.0, 50.0]
    loaded = FossenModel.load(tmp_path / "fossen")
    assert thrust_bounds(loaded) == (-50.0, 50.0)
    heron_val = collect_dataset(60.0, 1, progress=False)
    with pytest.raises(ValueError, match=r"identified on TwinBoat .* but the validation set .* is Clearpath Heron"):
        FossenModel().fit(train, heron_val, progress=False)


def test_nmpc_bounds_default_to_the_models_boat(twin_data):
    model = FossenModel().fit(twin_data[0], progress=False)
    opts = VelocityOcpOptions(horizon=5).bounded_for(model)
    assert (opts.thrust_min, opts.thrust_max) == (-50.0, 50.0)
    assert PositionOcpOptions().bounded_for(FossenModel.thesis()).thrust_max == THRUST_MAX  # no record: Heron
    given = VelocityOcpOptions(thrust_min=-10.0, thrust_max=10.0).bounded_for(model)
    assert (given.thrust_min, given.thrust_max) == (-10.0, 10.0)
    lop = VelocityOcpOptions(horizon=3, thrust_min=(-40.0, -30.0), thrust_max=[50.0, 45.0])  # one box per thruster
    lbu, ubu = lop.thrust_box(3)  # the condensed plan [tau_0; tau_1; tau_2]
    assert lbu.tolist() == [-40.0, -30.0] * 3 and ubu.tolist() == [50.0, 45.0] * 3
    with pytest.raises(ValueError, match="min < max"):
        VelocityOcpOptions(thrust_min=(-40.0, 60.0), thrust_max=(50.0, 45.0))


# ----------------------------------------------------------------------------- tasks and missions
def test_velocity_references_are_the_thesis_on_the_heron_and_scale_on_another_boat():
    k = refs.boat_scale(HERON_RECORD.nu_min, HERON_RECORD.nu_max)
    assert np.all(k == 1.0)
    t = np.arange(0, 40, 0.1)
    for make in (refs.yaw_task, refs.surge_task, refs.noisy_surge_task, refs.noisy_yaw_task):
        ref = make(40.0)
        assert np.array_equal(refs.scaled(ref, k).at(t), ref.at(t))  # bit-identical on the Heron
    slow = refs.boat_scale([-1.0, -0.5, -0.5], [1.2, 0.5, 0.5])  # a boat that turns at 0.5 rad/s at most
    (piece,) = refs.scaled(refs.noisy_yaw_task(), slow).pieces
    assert piece.amplitude == pytest.approx(1.5 * 0.5 / NU_MAX[2], rel=1e-12) and piece.amplitude < 0.5
    u = refs.scaled(refs.surge_task(40.0), slow).at(t)[:, 0]
    assert u.max() <= 1.2 * 2.25 / NU_MAX[0] + 1e-12 and u.min() >= -1.0 - 1e-12


def test_mission_speeds_heron_thesis_other_boat_fraction_of_top_speed(twinboat):
    star, s = get_mission("star"), get_mission("s")
    assert mission_speed(star, None, 2.74, heron=True)[0] == 1.5
    assert mission_speed(s, {}, 2.74, heron=True)[0] == 2.5
    top = measure_top_speed(make_plant("twinboat"))["top_speed"]
    assert top == pytest.approx(3.30, abs=0.01)
    assert mission_speed(s, None, top, heron=False)[0] == pytest.approx(2.5 / 2.74 * top)
    assert mission_speed(s, {"u_ref_fraction": 0.5}, top, heron=False)[0] == pytest.approx(0.5 * top)
    assert mission_speed(star, {"u_ref": 2.0}, top, heron=False)[0] == 2.0
    with pytest.raises(ValueError, match="top speed, which was not measured"):
        mission_speed(s, None, None, heron=False)


def test_heron_top_speed_is_heron_md():
    assert measure_top_speed(HeronPlant())["top_speed"] == pytest.approx(2.74, abs=0.01)


def test_a_plugin_boat_flies_the_mission_in_its_frame(twinboat):
    start = (3.0, -2.0, np.pi / 2)
    boat = MissionFramePlant(make_plant("twinboat"), start)
    obs = boat.reset()
    np.testing.assert_allclose(obs.eta, start)
    for _ in range(20):
        obs = boat.step((30.0, 30.0))  # straight ahead: along the start heading (+y)
    assert obs.eta[1] > start[1] + 1.0 and obs.eta[0] == pytest.approx(start[0], abs=1e-9)
    assert boat.limits.name == "TwinBoat"


# ----------------------------------------------------------------------------- dataset check
def test_dataset_check_uses_the_boats_limits(twin_data, tmp_path):
    path = write_dataset(tmp_path / "twin.csv", twin_data[0])
    assert read_dataset(path).tau.max() > THRUST_MAX  # beyond the Heron's, inside the TwinBoat's
    assert main(["dataset", "check", str(path)]) == 0
    side = json.loads(path.with_suffix(".json").read_text())
    side["plant_limits"]["F_left"] = [-40.0, 40.0]
    path.with_suffix(".json").write_text(json.dumps(side))
    with pytest.raises(DatasetError, match=r"column 'F_left': value .* outside the physical range \[-40.0, 40.0\] "
                                           r"\(TwinBoat's limits in the sidecar\)"):
        read_dataset(path)


# ----------------------------------------------------------------------------- plant faults in the loop
class _FaultyPlant:
    """The Heron, but step 5 returns NaN, step 8 a wrong shape and step 12 a time stamp going back."""

    def __init__(self):
        self.inner, self.k = HeronPlant(), 0
        self.ts = self.inner.ts

    def reset(self):
        self.k = 0
        return self.inner.reset()

    def step(self, tau):
        self.k += 1
        obs = self.inner.step(tau)
        if self.k == 5:
            return Observation(obs.t, np.full(3, np.nan), obs.eta, obs.true_nu, obs.true_eta)
        if self.k == 8:
            return Observation(obs.t, np.zeros(2), obs.eta, obs.true_nu, obs.true_eta)
        if self.k == 12:
            return Observation(obs.t - 1.0, obs.nu, obs.eta, obs.true_nu, obs.true_eta)
        return obs


class _ConstantController:
    """A stand-in NMPC: constant thrust, the members the loop reads."""

    horizon = 3

    def reset(self):
        from usv_nmpc.control.controller import UpdateTiming

        self.failures = {"qp_status": 0}
        self.timing, self.statuses = UpdateTiming(), []

    def __call__(self, nu, window):
        assert np.all(np.isfinite(nu))  # never handed a bad observation
        self.timing.prep.append(0.0)
        self.timing.solve.append(0.0)
        self.statuses.append(0)
        return np.array([10.0, 10.0])


def test_a_faulty_plant_gets_zero_thrust_and_counted_faults():
    log = run_closed_loop(_FaultyPlant(), _ConstantController(), refs.constant(u=1.0), 2.0)
    assert log.failures["plant_fault"] == 3
    bad = np.flatnonzero(~np.isfinite(log.nu[:, 0]))
    assert bad.tolist() == [5, 8, 12]
    assert np.all(log.tau[bad] == 0.0) and np.all(log.tau[[4, 6, 7, 13]] == 10.0)


# ----------------------------------------------------------------------------- the whole study on the example boat
E2E_STUDY = """
[study]
quick = true
only = ["velocity", "position"]
[plant]
spec = "twinboat"
[models]
compare = ["fossen", "msmlp"]
[tasks]
velocity = ["surge", "noisy-yaw"]
missions = ["s"]
"""


@pytest.mark.slow
def test_reproduce_on_the_example_boat_end_to_end(twinboat, tmp_path, capsys):
    """collect -> identify -> train -> velocity NMPC -> position NMPC -> report, all on the TwinBoat."""
    study = _write(tmp_path, E2E_STUDY)
    out = tmp_path / "study"
    assert main(["reproduce", "--out", str(out), "--config", str(study), "--no-progress"]) == 0
    resolved = json.loads((out / "study.resolved.json").read_text())
    assert resolved["plant"]["spec"] == "twinboat" and resolved["models"]["compare"] == ["fossen", "msmlp"]
    stages = out / "stages"
    (neural,) = stages.glob("neural-*")
    meta = json.loads((neural / "msmlp_H5" / "model.json").read_text())
    assert meta["boat"]["name"] == "TwinBoat"
    assert meta["normalization"]["tau"] == {"lo": [-50.0, -50.0], "hi": [50.0, 50.0]}  # the boat's, not Table 4.4
    assert meta["normalization"]["nu"]["hi"] == [3.3, 1.43, 1.5]
    results = json.loads((out / "results.json").read_text())
    assert results["velocity"]["thrust_bounds"] == {"fossen": [-50.0, 50.0], "msmlp": [-50.0, 50.0]}
    # Thrusts the Heron cannot make (> 33.6 N) were commanded, never beyond the boat's 50 N.
    tau = []
    for log in [*stages.glob("velocity-*/*/*/log.csv"), *stages.glob("position-*/s_*.csv")]:
        rows = list(csv.DictReader(log.open()))
        tau += [float(r[k]) for r in rows for k in ("F_left", "F_right")]
    assert max(tau) > THRUST_MAX + 1.0 and max(tau) <= 50.0 + 1e-6 and min(tau) >= -50.0 - 1e-6
    report = (out / "report.md").read_text()
    assert "**Boat:** TwinBoat: thrust [-50, 50] N per thruster" in report
    assert "Not the thesis's Heron" in report and "| thesis mean |" not in report
    assert "of the measured top speed 3.30 m/s" in report  # the S map's speed scaled to this boat


class NoLimitsBoat:
    """The example boat without declared limits (a plant spec of this module: test_your_boat:NoLimitsBoat)."""

    def __new__(cls, seed: int = 0, noise_std: float = 0.0):
        _ensure_twinboat()
        import twinboat

        boat = twinboat.TwinBoat(seed=seed, noise_std=noise_std)
        boat.limits = None  # an instance attribute hides the class's declared limits
        return boat


def test_a_boat_without_limits_works_from_data_with_a_warning(tmp_path, capsys):
    study = _write(tmp_path, '[study]\nquick = true\nonly = ["fossen"]\n[data]\nquick_train_duration = 120.0\n'
                             'quick_val_duration = 40.0\n')
    out = tmp_path / "study"
    code = main(["reproduce", "--out", str(out), "--config", str(study), "--plant", "test_your_boat:NoLimitsBoat",
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "declares no limits" in err  # said, not silently assumed
    (fossen,) = (out / "stages").glob("fossen-*")
    boat = json.loads((fossen / "fossen" / "model.json").read_text())["boat"]
    assert boat["thrust_source"] == boat["velocity_source"] == "data" and boat["plant_limits"] is None
    assert "boat without declared limits" in (out / "report.md").read_text()


def test_control_position_flies_a_plugin_boat_from_its_own_start(twin_data, tmp_path, capsys):
    """`control position --plant twinboat`: the mission is flown in the boat's frame, bounded by its 50 N."""
    model = FossenModel().fit(*twin_data, progress=False)
    model.save(tmp_path / "fossen")
    out = tmp_path / "run"
    code = main(["control", "position", "--map", "s", "--model", "fossen", "--model-dir", str(tmp_path / "fossen"),
                 "--plant", "twinboat", "--out", str(out), "--no-progress"])
    assert code == 0, capsys.readouterr().err
    doc = json.loads((out / "s_metrics.json").read_text())
    assert doc["metrics"]["fossen"]["status"] == "completed"
    rows = list(csv.DictReader((out / doc["files"]["log_fossen"]).open()))
    tau = [float(r[k]) for r in rows for k in ("F_left", "F_right")]
    assert max(tau) > THRUST_MAX and max(tau) <= 50.0 + 1e-6
    assert main(["control", "position", "--map", "s", "--model", "fossen", "--model-dir", str(tmp_path / "fossen"),
                 "--out", str(tmp_path / "heron"), "--no-progress"]) == 2  # the Heron: not the model's boat
    assert "identified on TwinBoat" in capsys.readouterr().err


def test_reproduce_refuses_a_bad_plant_setting_before_any_work(twinboat, tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["reproduce", "--out", str(out), "--quick", "--plant", "twinboat", "--plant-arg", "mass=3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown setting(s) ['mass']" in err[0] and "noise_std" in err[0]
    assert not out.exists()


def test_each_thruster_is_bounded_by_its_own_range(twin_data):
    """A boat whose thrusters differ: the NMPC bounds each by its own range (not one box for both)."""
    from dataclasses import replace

    from usv_nmpc.control.controller import RtiController

    model = FossenModel().fit(*twin_data, progress=False)
    model.boat = replace(model.boat, thrust=((-40.0, 50.0), (-30.0, 45.0)), limits=None)
    ctrl = RtiController(model, VelocityOcpOptions(horizon=5))
    assert (ctrl.options.thrust_min, ctrl.options.thrust_max) == ((-40.0, -30.0), (50.0, 45.0))
    log = run_closed_loop(make_plant("twinboat"), ctrl, refs.constant(u=3.0), 4.0)
    assert log.tau[:, 0].max() > 45.0 + 1.0  # the left thruster uses its 50 N
    assert log.tau[:, 1].max() <= 45.0 + 1e-6 and log.tau[:, 1].min() >= -30.0 - 1e-6
