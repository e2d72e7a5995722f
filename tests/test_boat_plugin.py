"""Your own boat: the example plugin package, plant specs, the boat's limits, and collect from any plant."""
from __future__ import annotations

import hashlib
import importlib
import json
import math
import site
import subprocess
import sys
import sysconfig
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest

from usv_nmpc.config import THRUST_MAX, THRUST_MIN
from usv_nmpc.data.collect import check_output, collect, collect_dataset, write_collected
from usv_nmpc.utils.errors import OutputError, UsageError
from usv_nmpc.data.excitation import ExcitationConfig, generate_excitation
from usv_nmpc.plant import (
    HERON_LIMITS,
    HeronParams,
    HeronPlant,
    Observation,
    PlantArgError,
    PlantLimits,
    PlantOutputError,
    PlantSpecError,
    available_plants,
    make_plant,
    parse_plant_args,
    plant_limits,
)
from usv_nmpc.plant import factory

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "twinboat"


def _ensure_twinboat():
    """Install examples/twinboat into this venv when it is not there yet (a clean clone, CI)."""
    if "twinboat" in available_plants():
        try:
            importlib.import_module("twinboat")
            return
        except ImportError:
            pass
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "-e", str(EXAMPLE)], check=True)
    # The editable install's .pth is read at start-up only: process it now for this process.
    site.addsitedir(sysconfig.get_paths()["purelib"])
    importlib.invalidate_caches()
    importlib.import_module("twinboat")


@pytest.fixture(scope="module")
def twinboat():
    _ensure_twinboat()
    return importlib.import_module("twinboat")


# ----------------------------------------------------------------------------- the example boat
def test_twinboat_resolves_by_entry_point_and_by_module_path(twinboat):
    assert available_plants()["twinboat"] == "twinboat:TwinBoat"
    by_name = make_plant("twinboat")
    by_path = make_plant("twinboat:TwinBoat")
    assert type(by_name) is twinboat.TwinBoat and type(by_path) is twinboat.TwinBoat
    lim = plant_limits(by_name)
    assert lim.name == "TwinBoat"
    np.testing.assert_array_equal(lim.tau_min, [-50.0, -50.0])
    np.testing.assert_array_equal(lim.tau_max, [50.0, 50.0])


def test_twinboat_is_not_the_heron_top_speed_and_lag(twinboat):
    boat = make_plant("twinboat")
    boat.reset()
    u = [boat.step((50.0, 50.0)).nu[0] for _ in range(300)]
    assert u[-1] == pytest.approx(3.3, abs=0.05)  # the Heron: 2.74 m/s
    # Symmetric thrusters: full astern is as fast as full ahead.
    boat.reset()
    for _ in range(300):
        obs = boat.step((-50.0, -50.0))
    assert obs.nu[0] == pytest.approx(-u[-1], abs=1e-9)
    # Thruster lag 0.15 s: one sample (0.1 s) after a step the thrust is 1 - exp(-0.1/0.15) of the command.
    boat.reset()
    obs = boat.step((50.0, 50.0))
    assert obs.info["thrust_delivered"][0] == pytest.approx(50.0 * (1 - math.exp(-0.1 / 0.15)), rel=1e-6)


def test_twinboat_cross_damping_couples_sway_into_yaw(twinboat):
    """The N_v v term: a drifting boat with no thrust and no yaw rate starts turning (Heron: it does not)."""
    boat = make_plant("twinboat")
    boat.reset()
    boat._s[1] = 1.0  # sway 1 m/s (the example keeps its state in _s)
    r = boat.step((0.0, 0.0)).true_nu[2]
    assert r < -1e-3
    heron = HeronPlant(initial_nu=(0.0, 1.0, 0.0), latency=0.0)
    heron.reset()
    assert heron.step((0.0, 0.0)).true_nu[2] == 0.0


def test_plant_args_reach_the_factory_typed(twinboat):
    boat = make_plant("twinboat", ["noise_std=0.2", "substeps=20"], seed=4)
    assert boat.noise_std == 0.2 and boat.substeps == 20 and boat.seed == 4
    # Caller defaults the factory does not take are dropped only when unset.
    make_plant("twinboat", seed=1, latency=None)
    with pytest.raises(PlantArgError, match=r"does not take latency=0.05"):
        make_plant("twinboat", latency=0.05)
    with pytest.raises(PlantArgError, match=r"unknown setting\(s\) \['mass'\].*noise_std"):
        make_plant("twinboat", ["mass=30"])
    with pytest.raises(PlantArgError, match=r"substeps='many' must be int"):
        make_plant("twinboat", {"substeps": "many"})


def test_collect_through_the_plugin_uses_its_thrust_range(twinboat, tmp_path):
    ds = collect_dataset(120.0, 3, plant="twinboat", plant_args={"noise_std": 0.0}, progress=False)
    assert len(ds) == 1200
    assert ds.tau.max() > THRUST_MAX + 5 and ds.tau.min() < THRUST_MIN - 5  # beyond the Heron's bounds
    assert ds.tau.max() <= 50.0 and ds.tau.min() >= -50.0
    assert np.abs(ds.nu[:, 0]).max() > 2.74  # faster than the Heron can go
    out = write_collected(tmp_path / "twin.csv", ds)
    side = json.loads(out.with_suffix(".json").read_text())
    assert PlantLimits.from_dict(side["plant_limits"]) == twinboat.TwinBoat.limits
    assert side["plant_spec"] == "twinboat"
    assert side["excitation"]["config"]["thrust_max"] == 50.0
    assert side["plant"]["class"] == "twinboat.TwinBoat"


# ----------------------------------------------------------------------------- bad specs
def test_module_not_found(twinboat):
    with pytest.raises(PlantSpecError, match=r"\(package\.module:factory\): module 'no_such_pkg_h7' not found"):
        make_plant("no_such_pkg_h7.boats:make")


def test_attribute_missing(twinboat):
    with pytest.raises(PlantSpecError, match=r"module 'twinboat' has no attribute 'NoSuchBoat'.*TwinBoat"):
        make_plant("twinboat:NoSuchBoat")


def test_not_callable(twinboat):
    with pytest.raises(PlantSpecError, match=r"twinboat:F_MAX is a float, not a callable"):
        make_plant("twinboat:F_MAX")


def test_object_without_reset_step_ts():
    with pytest.raises(PlantSpecError, match=r"returned a OrderedDict, which lacks reset, step, ts"):
        make_plant("collections:OrderedDict")


def test_unregistered_name_lists_what_is_registered(twinboat):
    with pytest.raises(PlantSpecError, match=r"no plant of that name is registered; registered: builtin, twinboat"):
        make_plant("no-such-boat")


def test_entry_point_to_a_missing_module_names_the_entry_point(monkeypatch):
    fake = EntryPoint("ghostboat", "ghost_boats_h7.sim:Boat", factory.ENTRY_POINT_GROUP)
    monkeypatch.setattr(factory, "entry_points", lambda group: [fake] if group == factory.ENTRY_POINT_GROUP else [])
    with pytest.raises(PlantSpecError, match=r"entry point in usv_nmpc.plants -> ghost_boats_h7.sim:Boat\): "
                                             r"module 'ghost_boats_h7' not found") as err:
        make_plant("ghostboat")
    assert isinstance(err.value, UsageError) and isinstance(err.value, ValueError)  # the cli: one line, exit 2


@pytest.mark.parametrize("spec", ["wss://boat:9090", "ws://", "ws://boat:port"])
def test_bad_rosbridge_addresses(spec):
    with pytest.raises(PlantSpecError, match=r"\(ws://HOST:PORT\)"):
        make_plant(spec)


@pytest.mark.parametrize("items, message", [
    (["mass"], r"'mass': expected KEY=VALUE"),
    (["=3"], r"'' is not a valid setting name"),
    (["a=1", "a=2"], r"a given twice"),
])
def test_parse_plant_args_refuses_malformed_items(items, message):
    with pytest.raises(PlantArgError, match=message):
        parse_plant_args(items)


def test_parse_plant_args_types():
    assert parse_plant_args(["mass=30", "noise=0.1", "fast=true", "name=x", "d=none"]) == \
        {"mass": 30, "noise": 0.1, "fast": True, "name": "x", "d": None}


def test_builtin_takes_heron_params_as_settings():
    p = make_plant("builtin", ["m=30", "latency=0"], seed=2)
    assert p.params.m == 30.0 and p.latency == 0.0 and p.seed == 2
    assert plant_limits(p) == HERON_LIMITS  # mass does not change the reachable speeds
    q = make_plant("builtin", ["X_u=-20"])
    assert plant_limits(q).u is None and plant_limits(q).tau_max.tolist() == [THRUST_MAX, THRUST_MAX]
    with pytest.raises(PlantArgError, match=r"HeronParams.m must be a positive"):
        make_plant("builtin", ["m=-1"])


# ----------------------------------------------------------------------------- limits
def test_heron_limits_are_the_thesis_values():
    lim = plant_limits(HeronPlant())
    assert lim.F_left == lim.F_right == (-19.88, 33.6)
    assert lim.u == pytest.approx((-1.781828, 2.679578)) and lim.r == pytest.approx((-1.50365, 1.504609))
    assert (lim.hull_length, lim.hull_beam) == (1.3, 0.98)
    assert PlantLimits.from_dict(json.loads(json.dumps(lim.to_dict()))) == lim


def test_plant_without_limits_gives_none():
    class Bare:
        ts = 0.1

        def reset(self): ...

        def step(self, tau): ...

    assert plant_limits(Bare()) is None


@pytest.mark.parametrize("kw, message", [
    ({"F_left": (10, -10)}, r"F_left must be finite with min < max"),
    ({"u": (-1, 1)}, r"give all three velocity ranges"),
    ({"hull_beam": -1}, r"hull_beam must be a positive length"),
    ({"F_right": "big"}, r"F_right must be two numbers"),
])
def test_plant_limits_refuse_nonsense(kw, message):
    base = dict(name="b", F_left=(-1, 1), F_right=(-1, 1))
    with pytest.raises(ValueError, match=message):
        PlantLimits(**{**base, **kw})
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['mass'\]"):
        PlantLimits.from_dict({**base, "mass": 3})


# ----------------------------------------------------------------------------- excitation scaling
def test_heron_excitation_is_unchanged_by_the_scaling():
    assert ExcitationConfig.for_limits(HERON_LIMITS) == ExcitationConfig()
    assert ExcitationConfig.for_limits(None) == ExcitationConfig()
    # sha256 of the seed-0 thesis-length excitation as generated before the thrust range became the boat's.
    x = generate_excitation(764.1, 0, ExcitationConfig.for_limits(HERON_LIMITS))
    assert hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest() == \
        "aa5ad79ed817281934fd5892ea8a54a7a89db448fa8f9eb30993cc5d74c8d179"


def test_heron_dataset_is_unchanged_through_the_spec_path():
    default = collect_dataset(40.0, 5, noise_std=0.1, progress=False)
    via_spec = collect_dataset(40.0, 5, noise_std=0.1, plant="builtin", progress=False)
    assert default.content_hash() == via_spec.content_hash()
    # The same file the collect of the previous release wrote for this seed (CSV content).
    assert default.content_hash() == "c2bffcc27f7c2429e5f8b23eb4ad305a8b16a440cc4b0c7c743452304b4ba67a"
    assert default.meta["plant_limits"] == HERON_LIMITS.to_dict()


def test_excitation_scales_with_the_thrust_range():
    lim = PlantLimits(name="big", F_left=(-50, 50), F_right=(-40, 60))
    cfg = ExcitationConfig.for_limits(lim)
    k = 90.0 / (THRUST_MAX - THRUST_MIN)
    assert (cfg.thrust_min, cfg.thrust_max) == (-40.0, 50.0)  # what both thrusters can make
    assert cfg.amplitude == pytest.approx((2.0 * k, 25.0 * k))
    x = generate_excitation(300.0, 1, cfg)
    assert x.min() == -40.0 and x.max() == 50.0  # the corners are the boat's
    with pytest.raises(ValueError, match=r"do not overlap"):
        ExcitationConfig.for_limits(PlantLimits(name="odd", F_left=(-5, 0), F_right=(1, 5)))


# ----------------------------------------------------------------------------- collect from any plant
class _Scripted:
    """A plant that goes wrong at step `bad` in the way `how` says."""

    ts = 0.1

    def __init__(self, how: str, bad: int = 3):
        self.how, self.bad = how, bad

    def _obs(self, t, nu=(0.0, 0.0, 0.0)):
        return Observation(t=t, nu=np.asarray(nu, float), eta=np.zeros(3), true_nu=np.zeros(3), true_eta=np.zeros(3))

    def reset(self):
        self.k = 0
        return self._obs(0.0)

    def step(self, tau):
        self.k += 1
        if self.k - 1 == self.bad:
            if self.how == "nan":
                return self._obs(self.k * 0.1, (0.0, math.nan, 0.0))
            if self.how == "shape":
                return self._obs(self.k * 0.1, (0.0, 0.0))
            if self.how == "backwards":
                return self._obs(0.05)
            if self.how == "odom":
                o = self._obs(self.k * 0.1)
                o.info["odom"] = np.zeros((2, 6))
                return o
        return self._obs(self.k * 0.1)


@pytest.mark.parametrize("how, message", [
    ("nan", r"plant step 3: nu is not finite"),
    ("shape", r"plant step 3: nu must have shape \(3,\), got shape \(2,\)"),
    ("backwards", r"plant step 3: time stamp went backwards, t=0.05 s after t=0.3 s"),
    ("odom", r"plant step 3: info\['odom'\] must have shape \(n, 7\)"),
])
def test_collect_names_the_step_of_a_bad_observation(how, message):
    with pytest.raises(PlantOutputError, match=message):
        collect(_Scripted(how), np.zeros((10, 2)), progress=False)


def test_collect_accepts_a_plant_without_limits_with_a_warning():
    with pytest.warns(UserWarning, match=r"declares no limits"):
        ds = collect_dataset(2.0, 0, plant=_Scripted("none"), progress=False)
    assert len(ds) == 20 and ds.meta["plant_limits"] is None


def test_out_that_is_a_folder_is_refused_before_work_and_leaves_nothing(tmp_path):
    (tmp_path / "d.csv").mkdir()
    with pytest.raises(OutputError, match=r"d.csv: is a folder"):
        check_output(tmp_path / "d.csv")
    with pytest.raises(OutputError, match=r"must name a .csv file"):
        check_output(tmp_path)
    ds = collect_dataset(1.0, 0, progress=False)
    with pytest.raises(OutputError):
        write_collected(tmp_path / "d.csv", ds)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.csv"]  # no orphan d.json


def test_a_failed_csv_write_leaves_no_orphan_sidecar(tmp_path, monkeypatch):
    import usv_nmpc.data.collect as collect_mod

    ds = collect_dataset(1.0, 0, progress=False)
    real = collect_mod.write_dataset

    def sidecar_then_fail(path, d):
        path.with_suffix(".json").write_text("{}")
        raise OSError("disk full")

    monkeypatch.setattr(collect_mod, "write_dataset", sidecar_then_fail)
    with pytest.raises(OSError):
        write_collected(tmp_path / "a.csv", ds)
    assert list(tmp_path.iterdir()) == []
    # An earlier dataset of ours keeps its own sidecar when the rewrite fails.
    monkeypatch.setattr(collect_mod, "write_dataset", real)
    write_collected(tmp_path / "a.csv", ds)
    before = (tmp_path / "a.json").read_bytes()
    monkeypatch.setattr(collect_mod, "write_dataset", sidecar_then_fail)
    with pytest.raises(OSError):
        write_collected(tmp_path / "a.csv", ds)
    assert (tmp_path / "a.json").read_bytes() == before


def test_user_files_at_out_are_not_overwritten(tmp_path):
    ds = collect_dataset(1.0, 0, progress=False)
    (tmp_path / "mine.json").write_text('{"my": "notes"}')
    with pytest.raises(OutputError, match=r"mine.json: exists and is not a dataset sidecar"):
        write_collected(tmp_path / "mine.csv", ds)
    assert (tmp_path / "mine.json").read_text() == '{"my": "notes"}' and not (tmp_path / "mine.csv").exists()
    (tmp_path / "table.csv").write_text("a,b\n1,2\n")
    with pytest.raises(OutputError, match=r"table.csv: exists and has no usv-nmpc sidecar"):
        write_collected(tmp_path / "table.csv", ds)
    assert (tmp_path / "table.csv").read_text() == "a,b\n1,2\n"
    write_collected(tmp_path / "table.csv", ds, force=True)
    write_collected(tmp_path / "table.csv", ds)  # our own earlier output is replaced
    assert (tmp_path / "table.csv").read_text().startswith("t,F_left")


def test_heron_params_default_limits_follow_damping():
    assert plant_limits(HeronPlant(params=HeronParams(Iz=12.0))) == HERON_LIMITS
    assert plant_limits(HeronPlant(params=HeronParams(N_rr=-6.0))).r is None


def test_cli_collect_drives_the_plugin(twinboat, tmp_path, capsys):
    from usv_nmpc.cli import main

    out = tmp_path / "twin.csv"
    assert main(["collect", "--plant", "twinboat", "--plant-arg", "noise_std=0", "--duration", "60", "--seed", "2",
                 "--out", str(out), "--no-progress"]) == 0
    tau = np.loadtxt(out, delimiter=",", skiprows=1)[:, 1:3]
    assert tau.max() > THRUST_MAX and tau.min() < THRUST_MIN
    assert json.loads(out.with_suffix(".json").read_text())["plant_limits"]["name"] == "TwinBoat"
    capsys.readouterr()
    assert main(["collect", "--plant", "twinboat", "--plant-arg", "mass=3", "--duration", "1",
                 "--out", str(tmp_path / "x.csv"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["usv-nmpc: error: plant 'twinboat': unknown setting(s) ['mass']; it takes "
                   "['noise_std', 'seed', 'substeps']"]
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.json").exists()
