"""Data area: excitation, collection + synchronization, dataset files, normalization, windows, CLI."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from usv_nmpc.cli import main
from usv_nmpc.config import NU_MAX, NU_MIN, TAU_MAX, TAU_MIN, THRUST_MAX, THRUST_MIN
from usv_nmpc.data.collect import (add_velocity_noise, collect, collect_dataset, interpolate_odometry,
                                   synchronize, wrap_angle)
from usv_nmpc.data.dataset import (Dataset, DatasetError, ExcitationError, check_dataset, excitation_report,
                                   read_dataset, write_dataset)
from usv_nmpc.data.excitation import (Break, Chirp, Constant, ExcitationConfig, Sinusoid, event_from_dict,
                                      event_to_dict, generate_events, generate_excitation, play)
from usv_nmpc.data.normalization import Normalization
from usv_nmpc.data.windows import make_windows
from usv_nmpc.plant.base import Observation
from usv_nmpc.plant.heron import HeronPlant


# ---------------------------------------------------------------- excitation

@pytest.mark.parametrize("duration", [764.1, 180.0, 12.3, 0.1])
def test_excitation_length_and_thrust_bounds(duration):
    tau = generate_excitation(duration, seed=1)
    assert tau.shape == (round(duration / 0.1), 2)
    assert np.all(np.isfinite(tau))
    assert tau.min() >= THRUST_MIN and tau.max() <= THRUST_MAX


def test_excitation_is_seeded():
    a = generate_excitation(180.0, seed=7)
    b = generate_excitation(180.0, seed=7)
    c = generate_excitation(180.0, seed=8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_all_event_families_appear_and_params_in_ranges():
    cfg = ExcitationConfig()
    events = generate_events(764.1, seed=0, config=cfg)
    kinds = {e.kind for e in events}
    assert kinds == {"sinusoid", "chirp", "constant", "break"}
    n_break = sum(e.kind == "break" for e in events)
    assert n_break >= 10  # "many break events" (thesis 4.2)
    for e in events:
        if isinstance(e, Sinusoid):
            assert cfg.sin_frequency[0] <= e.frequency <= cfg.sin_frequency[1]
            assert cfg.sin_duration[0] - 0.05 <= e.duration <= cfg.sin_duration[1] + 0.05
        elif isinstance(e, Chirp):
            assert cfg.chirp_frequency[0] <= min(e.f_start, e.f_end) <= max(e.f_start, e.f_end) <= cfg.chirp_frequency[1]
        elif isinstance(e, Break):
            assert cfg.break_duration[0] - 0.05 <= e.duration <= cfg.break_duration[1] + 0.05
        # every event survives the trip through the sidecar
        assert event_from_dict(json.loads(json.dumps(event_to_dict(e)))) == e
    # the shuffled library, played, is the excitation
    assert np.array_equal(play(events, 7641), generate_excitation(764.1, seed=0))


def test_event_waveforms():
    n = 100
    # phase pi: differential thrust around each thruster's bias -> yaw excitation
    s = Sinusoid(frequency=0.2, bias=(5.0, 8.0), amplitude=10.0, phase=math.pi, duration=n * 0.1).play()
    assert s.shape == (n, 2)
    np.testing.assert_allclose(s[:, 0] - 5.0, -(s[:, 1] - 8.0), atol=1e-9)
    assert s[:, 0].max() == pytest.approx(15.0, abs=0.1)
    # phase 0: common mode
    s0 = Sinusoid(frequency=0.2, bias=(5.0, 5.0), amplitude=10.0, phase=0.0, duration=n * 0.1).play()
    np.testing.assert_allclose(s0[:, 0], s0[:, 1])
    # an up-chirp oscillates faster at the end than at the start
    c = Chirp(f_start=0.05, f_end=1.0, duration=20.0, amplitude=5.0, bias=(0.0, 0.0), phase=0.0).play()
    sign_changes = np.flatnonzero(np.diff(np.sign(c[:, 0])) != 0)
    assert np.sum(sign_changes > 150) > 3 * np.sum(sign_changes < 50)
    np.testing.assert_array_equal(Constant(3.0, -4.0, 0.5).play(), [[3.0, -4.0]] * 5)
    np.testing.assert_array_equal(Break(0.3).play(), np.zeros((3, 2)))


def test_excitation_config_rejects_bad_ranges():
    with pytest.raises(ValueError, match="sin_frequency"):
        ExcitationConfig(sin_frequency=(0.5, 0.1))
    with pytest.raises(ValueError, match="weights"):
        ExcitationConfig(weights=(1.0, 0.0, -1.0, 0.0))
    with pytest.raises(ValueError, match="duration"):
        generate_excitation(0.0, seed=0)


# ---------------------------------------------------------------- collection

@pytest.fixture(scope="module")
def train_ds():
    """The thesis-length training record (764.1 s), collected once from the built-in Heron."""
    return collect_dataset(764.1, seed=0, progress=False)


def test_full_collection_rows_and_operating_range(train_ds):
    ds = train_ds
    assert len(ds) == 7641
    np.testing.assert_allclose(np.diff(ds.t), 0.1, atol=1e-9)
    assert ds.t[0] == 0.0
    u, v, r = ds.nu.T
    # Table 4.4: full ahead, full astern, strong turning both ways, and near rest are all visited.
    assert u.max() > 2.3 and u.min() < -1.4
    assert r.max() > 1.2 and r.min() < -1.2
    assert np.abs(v).max() > 0.5
    assert np.mean(np.linalg.norm(ds.nu, axis=1) < 0.05) > 0.02
    # recorded thrusts are the excitation of the same seed
    np.testing.assert_array_equal(ds.tau, generate_excitation(764.1, seed=0))
    assert np.all(np.abs(ds.eta[:, 2]) <= math.pi)


def test_collection_meta(train_ds):
    import usv_nmpc

    m = train_ds.meta
    assert m["seed"] == 0 and m["duration"] == 764.1 and m["noise_std"] == 0.0
    assert m["version"] == usv_nmpc.__version__
    assert m["plant"]["class"].endswith("HeronPlant")
    assert m["plant"]["latency"] == pytest.approx(0.05)
    assert m["plant"]["params"]["m"] == 28.0
    assert m["excitation"]["config"] == ExcitationConfig().to_dict()
    ev = m["excitation"]["events"]
    assert ev[0]["start"] == 0.0
    assert sum(e["played"] for e in ev) == pytest.approx(764.1)
    assert m["raw"]["commands"] == 7641
    assert m["raw"]["odometry"] == 2 * 7641 + 1  # 20 Hz odometry plus the sample at reset
    json.dumps(m)  # the whole sidecar is plain JSON


def test_validation_length():
    assert len(collect_dataset(180.0, seed=1, progress=False)) == 1800


def test_synchronize_odometry_phase_offset_reproduces_true_velocity_at_command_stamps():
    tau = generate_excitation(120.0, seed=3)
    shifted = collect(HeronPlant(seed=0, odom_phase=0.025), tau, progress=False)
    # an identical plant whose odometry falls exactly on the command stamps gives the truth there
    aligned = collect(HeronPlant(seed=0, odom_phase=0.0), tau, progress=False)
    t_cmd = shifted.cmd[:, 0]
    np.testing.assert_allclose(t_cmd, np.arange(len(tau)) * 0.1, atol=1e-9)
    assert not np.any(np.isin(np.round(shifted.odom[1:, 0], 6), np.round(t_cmd, 6)))
    idx = np.searchsorted(aligned.odom_true[:, 0], t_cmd - 1e-9)
    np.testing.assert_allclose(aligned.odom_true[idx, 0], t_cmd, atol=1e-9)
    truth_nu, truth_eta = aligned.odom_true[idx, 1:4], aligned.odom_true[idx, 4:7]

    ds = synchronize(shifted)
    np.testing.assert_array_equal(ds.tau, tau)
    err = ds.nu - truth_nu
    assert np.abs(err).max() < 0.02
    assert np.sqrt(np.mean(err**2)) < 2e-3
    # the latest sample before each stamp (no interpolation) is an order of magnitude worse
    j = np.searchsorted(shifted.odom[:, 0], t_cmd, side="right") - 1
    hold_err = shifted.odom[j, 1:4] - truth_nu
    assert np.sqrt(np.mean(err**2)) < 0.1 * np.sqrt(np.mean(hold_err**2))
    assert np.abs(ds.eta[:, :2] - truth_eta[:, :2]).max() < 5e-3
    assert np.abs(wrap_angle(ds.eta[:, 2] - truth_eta[:, 2])).max() < 5e-3


def test_interpolation_unwraps_yaw():
    t = np.arange(0.0, 20.0, 0.05) + 0.025
    psi_true = 1.3 * t - 0.2  # several turns
    odom = np.column_stack([t, np.ones_like(t), 0 * t, 1.3 + 0 * t, t, t, wrap_angle(psi_true)])
    tq = np.arange(0.1, 19.9, 0.1)
    nu, eta = interpolate_odometry(odom, tq)
    np.testing.assert_allclose(wrap_angle(eta[:, 2] - (1.3 * tq - 0.2)), 0.0, atol=1e-9)
    np.testing.assert_allclose(eta[:, 0], tq, atol=1e-9)
    np.testing.assert_allclose(nu[:, 2], 1.3)


class _BarePlant:
    """A plant that only fills obs.t/nu/eta (no info["odom"], no cmd_time): the fallback path."""

    def __init__(self, inner):
        self.inner, self.ts = inner, inner.ts

    def _strip(self, obs):
        return Observation(t=obs.t, nu=obs.nu, eta=obs.eta, true_nu=np.full(3, np.nan), true_eta=np.full(3, np.nan))

    def reset(self):
        return self._strip(self.inner.reset())

    def step(self, tau):
        return self._strip(self.inner.step(tau))


def test_collect_any_plant_falls_back_to_observation_samples():
    tau = generate_excitation(30.0, seed=4)
    full = synchronize(collect(HeronPlant(seed=0), tau, progress=False))
    raw = collect(_BarePlant(HeronPlant(seed=0)), tau, progress=False)
    assert raw.odom_true is None
    assert len(raw.odom) == len(tau) + 1  # one sample per step plus the reset sample
    bare = synchronize(raw)
    np.testing.assert_allclose(bare.t, full.t)
    np.testing.assert_allclose(bare.nu, full.nu, atol=1e-12)
    np.testing.assert_allclose(bare.eta, full.eta, atol=1e-12)


def test_collect_rejects_bad_thrust_array():
    with pytest.raises(ValueError, match="shape"):
        collect(HeronPlant(), np.zeros((5, 3)), progress=False)
    with pytest.raises(ValueError, match="not finite"):
        collect(HeronPlant(), np.array([[0.0, 0.0], [np.nan, 1.0]]), progress=False)


def test_add_velocity_noise_is_seeded_and_only_touches_velocities(train_ds):
    a = add_velocity_noise(train_ds, 0.1, seed=5)
    b = add_velocity_noise(train_ds, 0.1, seed=5)
    c = add_velocity_noise(train_ds, 0.1, seed=6)
    np.testing.assert_array_equal(a.nu, b.nu)
    assert not np.allclose(a.nu, c.nu)
    d = a.nu - train_ds.nu
    assert np.abs(d.mean(axis=0)).max() < 0.01
    np.testing.assert_allclose(d.std(axis=0), 0.1, rtol=0.05)
    np.testing.assert_array_equal(a.tau, train_ds.tau)
    np.testing.assert_array_equal(a.eta, train_ds.eta)
    assert a.meta["added_velocity_noise"] == {"std": [0.1, 0.1, 0.1], "seed": 5}
    assert "added_velocity_noise" not in train_ds.meta


def test_measurement_noise_reaches_dataset():
    clean = collect_dataset(20.0, seed=2, progress=False)
    noisy = collect_dataset(20.0, seed=2, noise_std=0.1, progress=False)
    d = noisy.nu - clean.nu
    assert 0.08 < d.std() < 0.12
    np.testing.assert_array_equal(noisy.tau, clean.tau)


# ---------------------------------------------------------------- CLI and files

def test_cli_collect_is_byte_identical(tmp_path, capsys):
    paths = []
    for name in ("a", "b"):
        out = tmp_path / name / "train.csv"
        rc = main(["collect", "--duration", "30", "--seed", "0", "--out", str(out), "--no-progress"])
        assert rc == 0
        paths.append(out)
    text = capsys.readouterr().out
    assert "300 rows" in text and "Tab. 4.4" in text
    a, b = paths
    assert a.read_bytes() == b.read_bytes()
    assert a.with_suffix(".json").read_bytes() == b.with_suffix(".json").read_bytes()
    other = tmp_path / "c" / "train.csv"
    assert main(["collect", "--duration", "30", "--seed", "1", "--out", str(other), "--no-progress"]) == 0
    assert other.read_bytes() != a.read_bytes()
    ds = read_dataset(a)
    assert len(ds) == 300 and ds.meta["seed"] == 0 and ds.meta["rows"] == 300


def test_cli_collect_latency_and_plot(tmp_path):
    out = tmp_path / "val.csv"
    png = tmp_path / "val.png"
    rc = main(["collect", "--duration", "20", "--seed", "3", "--out", str(out), "--latency", "0",
               "--plot", str(png), "--no-progress"])
    assert rc == 0
    assert read_dataset(out).meta["plant"]["latency"] == 0.0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_dataset_check(tmp_path, capsys):
    path = _small_dataset(tmp_path)
    assert main(["dataset", "check", str(path)]) == 0
    assert "OK, 50 rows" in capsys.readouterr().out
    bad = tmp_path / "bad.csv"
    bad.write_text(path.read_text().replace("t,F_left", "t,F_lft", 1))
    assert main(["dataset", "inspect", str(bad)]) == 2  # a user error: one line, exit 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "F_left" in err


def _small_dataset(tmp_path, n=50):
    k = np.arange(n)
    ds = Dataset(t=k * 0.1, tau=np.column_stack([np.sin(k / 5) * 10, np.cos(k / 5) * 10]),
                 nu=np.column_stack([k / n, -k / (2 * n), 0.01 * k]), eta=np.column_stack([k, 2 * k, 0 * k]),
                 meta={"seed": 0})
    return write_dataset(tmp_path / "small.csv", ds)


def _corrupt(path, row, column, value):
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[row - 1].split(",")
    cells[header.index(column)] = value
    lines[row - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


def test_dataset_roundtrip(tmp_path):
    path = _small_dataset(tmp_path)
    ds = read_dataset(path)
    assert len(ds) == 50 and ds.meta["seed"] == 0
    np.testing.assert_allclose(ds.nu[:, 2], 0.01 * np.arange(50), atol=1e-9)


@pytest.mark.parametrize("row, column, value, message", [
    (7, "u", "nan", "not finite"),
    (12, "v", "", "empty value"),
    (5, "r", "abc", "value 'abc' is not a number"),  # text is not "not finite"
    (9, "t", "0.3", "time step"),  # row 9 repeats an earlier time: not monotonic
    (20, "F_right", "50", "outside the physical range"),
])
def test_dataset_errors_name_file_row_column(tmp_path, row, column, value, message):
    path = _small_dataset(tmp_path)
    _corrupt(path, row, column, value)
    with pytest.raises(DatasetError) as info:
        read_dataset(path)
    text = str(info.value)
    assert "small.csv" in text and f"row {row}" in text and f"column '{column}'" in text and message in text


FAST_BOAT = {"name": "Fast", "F_left": [-100.0, 100.0], "F_right": [-100.0, 100.0], "u": [-1e6, 1e6],
             "v": [-1.0, 1.0], "r": [-1.0, 1.0]}


@pytest.mark.parametrize("column, value, plant_limits", [
    ("x", "1e308", "absent"),
    ("y", "-3e7", "absent"),
    ("F_left", "1e308", None),  # a boat that declares no thrust limits still has no 1e308 N
    ("u", "1e5", FAST_BOAT),  # declared ranges do not widen what is plausible past any boat of this kind
])
def test_implausible_numbers_are_an_error_naming_file_row_and_column(tmp_path, capsys, column, value, plant_limits):
    import json

    path = _small_dataset(tmp_path)
    if plant_limits != "absent":
        side = path.with_suffix(".json")
        side.write_text(json.dumps({**json.loads(side.read_text()), "plant_limits": plant_limits}))
    _corrupt(path, 17, column, value)
    assert main(["dataset", "check", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"usv-nmpc: error: {path}: row 17, column '{column}': value ")
    assert "far outside what a boat of this kind reaches" in err[0]


def test_dataset_missing_column(tmp_path):
    path = _small_dataset(tmp_path)
    lines = path.read_text().splitlines()
    path.write_text("\n".join(",".join(line.split(",")[:-1]) for line in lines) + "\n")  # drop psi
    with pytest.raises(DatasetError, match=r"small\.csv: row 1 \(header\): missing column\(s\) \['psi'\]"):
        read_dataset(path)


def test_dataset_reader_names_directory_truncated_row_and_empty_file(tmp_path):
    with pytest.raises(DatasetError, match=r"is a directory, expected a dataset CSV file"):
        read_dataset(tmp_path)
    with pytest.raises(DatasetError, match=r"no such dataset file"):
        read_dataset(tmp_path / "missing.csv")
    path = _small_dataset(tmp_path)
    lines = path.read_text().splitlines()
    lines[9] = lines[9].rsplit(",", 2)[0]  # row 10 cut short
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"small\.csv: row 10: 7 values, expected 9") as info:
        read_dataset(path)
    assert info.value.row == 10
    path.write_text("")
    with pytest.raises(DatasetError, match=r"empty file"):
        read_dataset(path)


def test_dataset_reader_accepts_bom_and_crlf(tmp_path):
    """A spreadsheet export (BOM, Windows line endings) reads as the same numbers."""
    path = _small_dataset(tmp_path)
    ref = read_dataset(path)
    other = tmp_path / "excel.csv"
    other.write_bytes(b"\xef\xbb\xbf" + path.read_text().replace("\n", "\r\n").encode())
    ds = read_dataset(other)
    np.testing.assert_array_equal(ds.table(), ref.table())


# ---------------------------------------------------------------- excitation checks

def _record(tau, nu):
    n = len(tau)
    return Dataset(t=np.round(np.arange(n) * 0.1, 9), tau=np.asarray(tau, float), nu=np.asarray(nu, float),
                   eta=np.zeros((n, 3)))


def test_excitation_of_the_thesis_collection_has_no_error_or_warning(train_ds):
    """No false positives: the thesis excitation (and its validation-length record) passes silently."""
    for ds in (train_ds, collect_dataset(180.0, seed=1, progress=False)):
        rep = excitation_report(ds)
        assert rep.ok and rep.errors == [] and rep.warnings == [], rep.warnings + rep.errors
        assert min(rep.thrust_std.values()) > 10 and rep.moving_fraction > 0.75


def test_zero_record_is_an_error_naming_what_is_missing():
    rep = excitation_report(_record(np.zeros((600, 2)), np.zeros((600, 3))))
    assert not rep.ok
    text = "; ".join(rep.errors)
    assert "F_left and F_right never move" in text and "u, v and r never change" in text
    assert rep.thrust_std == {"F_left": 0.0, "F_right": 0.0}
    with pytest.raises(ExcitationError, match=r"rec: cannot identify a model: F_left and F_right never move"):
        rep.raise_if_errors("rec")


def test_one_idle_thruster_is_an_error(train_ds):
    ds = train_ds.slice(0, 3000)
    ds.tau = ds.tau.copy()
    ds.tau[:, 1] = 0.0
    rep = excitation_report(ds)
    assert len(rep.errors) == 1 and rep.errors[0].startswith("F_right never moves (thrust std 0 N")
    assert rep.still == ["F_right"]


def test_constant_velocities_and_identical_thrusts_are_errors():
    k = np.arange(600)
    tau = np.column_stack([10 + 8 * np.sin(0.03 * k), 10 + 8 * np.sin(0.05 * k)])
    rep = excitation_report(_record(tau, np.tile([1.2, 0.0, 0.1], (600, 1))))  # odometry stuck
    assert any("u, v and r never change" in e and "constant 1.2, 0 and 0.1" in e for e in rep.errors)
    rep = excitation_report(_record(np.column_stack([tau[:, 0], tau[:, 0]]), np.tile([1.2, 0.0, 0.1], (600, 1))))
    assert any(e.startswith("F_left - F_right never changes") for e in rep.errors)


def test_weak_excitation_is_a_warning_naming_the_signal():
    k = np.arange(600)
    tau = np.column_stack([10 + 8 * np.sin(0.03 * k), 10 + 0.5 * np.sin(0.05 * k)])  # F_right std 0.35 N
    nu = np.column_stack([0.8 + 0.5 * np.sin(0.03 * k), 0.3 * np.sin(0.02 * k), 0.01 * np.sin(0.04 * k)])
    rep = excitation_report(_record(tau, nu))
    assert rep.ok
    assert any(w.startswith("F_right barely moves (thrust std 0.35") for w in rep.warnings)
    assert any(w.startswith("r barely changes (range 0.02 rad/s") for w in rep.warnings)
    assert rep.weak == ["F_right", "r"]
    # A boat that drifts most of the time: moving in 10 % of the rows only.
    nu = np.zeros((600, 3))
    nu[100:160] = [1.0, 0.2, 0.3]
    nu[160:] = 0.01 * np.sin(0.1 * k[160:, None])
    rep = excitation_report(_record(tau, nu))
    assert rep.moving_fraction == pytest.approx(0.1, abs=0.01)
    assert any(w.startswith("the boat moves in only 10% of the rows") for w in rep.warnings)


def test_weak_levels_follow_the_boat_declared_in_the_sidecar():
    """A boat with +-50 N thrusters and its own velocity ranges is judged on its scale, not the Heron's."""
    k = np.arange(600)
    tau = np.column_stack([10 + 8 * np.sin(0.03 * k), 10 + 2.8 * np.sin(0.05 * k)])  # F_right std 2.0 N
    nu = np.column_stack([0.8 + 0.5 * np.sin(0.03 * k), 0.3 * np.sin(0.02 * k), 0.25 * np.sin(0.04 * k)])
    heron = _record(tau, nu)
    assert excitation_report(heron).warnings == []  # 2 N > 1.4 N, r range 0.5 > 10 % of 3.0
    boat = _record(tau, nu)
    boat.meta = {"plant_limits": {"name": "bigboat", "F_left": [-100, 100], "F_right": [-100, 100],
                                  "u": [-3, 3], "v": [-3, 3], "r": [-4, 4]}}
    warnings = excitation_report(boat).warnings
    assert any(w.startswith("F_right barely moves (thrust std 1.98 N < 5.24 N)") for w in warnings)
    assert any(w.startswith("r barely changes") and "bigboat's declared span 8.00" in w for w in warnings)


def test_network_fit_refuses_a_training_set_without_excitation(train_ds):
    from usv_nmpc.models.registry import network_models, predictor_class

    idle = train_ds.slice(0, 1000)
    idle.tau = idle.tau.copy()
    idle.tau[:, 0] = 0.0
    names = network_models()
    assert names  # MS-MLP and Seq2Seq at least
    for name in names:
        model = predictor_class(name)(horizon=5, epochs=1)
        with pytest.raises(ExcitationError, match=rf"{name} training set: cannot identify a model: F_left never moves"):
            model.fit(idle, progress=False)
        # Pooled over records: a set whose other record moves F_left is fine to start training on.
        assert excitation_report([idle, train_ds.slice(1000, 2000)]).ok


def test_check_dataset_refuses_a_record_without_excitation(tmp_path):
    path = write_dataset(tmp_path / "still.csv", _record(np.zeros((600, 2)), np.zeros((600, 3))))
    with pytest.raises(ExcitationError, match=r"still\.csv: cannot identify a model: F_left and F_right never move"):
        check_dataset(path)
    ok = _small_dataset(tmp_path)
    ds, rep = check_dataset(ok)
    assert len(ds) == 50 and rep.ok and any("short" in w for w in rep.warnings)  # 5 s < 30 s


def test_cli_dataset_check_fails_on_a_record_without_excitation(tmp_path, capsys):
    path = write_dataset(tmp_path / "still.csv", _record(np.zeros((600, 2)), np.zeros((600, 3))))
    assert main(["dataset", "check", str(path)]) != 0
    captured = capsys.readouterr()
    assert "OK" not in captured.out
    assert "still.csv" in captured.err and "F_left and F_right never move" in captured.err


def test_plot_dataset(tmp_path, train_ds):
    from usv_nmpc.data.figures import plot_dataset

    out = plot_dataset(train_ds, tmp_path / "snap.png", t0=100.0, t1=250.0)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="window"):
        plot_dataset(train_ds, tmp_path / "x.png", t0=900.0, t1=1000.0)


# ---------------------------------------------------------------- normalization and windows

def test_normalization_maps_table_4_4_limits_to_unit_interval():
    norm = Normalization()
    np.testing.assert_allclose(norm.nu.normalize(NU_MIN), -1.0)
    np.testing.assert_allclose(norm.nu.normalize(NU_MAX), 1.0)
    np.testing.assert_allclose(norm.tau.normalize(TAU_MIN), -1.0)
    np.testing.assert_allclose(norm.tau.normalize(TAU_MAX), 1.0)
    np.testing.assert_allclose(norm.tau.normalize([6.86, 6.86]), 0.0, atol=1e-12)  # centre of [-19.88, 33.6]
    z = np.array([[0.3, -0.2, 1.1], [2.0, 1.0, -1.4]])
    np.testing.assert_allclose(norm.nu.denormalize(norm.nu.normalize(z)), z)
    assert Normalization.from_dict(json.loads(json.dumps(norm.to_dict()))) == norm


def test_windows_literal():
    # nu_k = (k, -k, 10k), tau_k = (100 + k, -100 - k), k = 0..6
    nu = np.array([[0, 0, 0], [1, -1, 10], [2, -2, 20], [3, -3, 30], [4, -4, 40], [5, -5, 50], [6, -6, 60]], float)
    tau = np.array([[100, -100], [101, -101], [102, -102], [103, -103], [104, -104], [105, -105], [106, -106]],
                   float)
    w = make_windows(nu, tau, vel_history=2, thrust_history=2, horizon=2)
    assert len(w) == 3
    np.testing.assert_array_equal(w.anchor, [2, 3, 4])
    # first window, anchored at k = 2
    np.testing.assert_array_equal(w.nu_hist[0], [[1, -1, 10], [2, -2, 20]])
    np.testing.assert_array_equal(w.tau_hist[0], [[100, -100], [101, -101]])
    np.testing.assert_array_equal(w.tau_future[0], [[102, -102], [103, -103]])
    np.testing.assert_array_equal(w.target[0], [[3, -3, 30], [4, -4, 40]])
    # last window, anchored at k = 4
    np.testing.assert_array_equal(w.nu_hist[-1], [[3, -3, 30], [4, -4, 40]])
    np.testing.assert_array_equal(w.tau_hist[-1], [[102, -102], [103, -103]])
    np.testing.assert_array_equal(w.tau_future[-1], [[104, -104], [105, -105]])
    np.testing.assert_array_equal(w.target[-1], [[5, -5, 50], [6, -6, 60]])
    with pytest.raises(ValueError, match="too short"):
        make_windows(nu[:4], tau[:4], vel_history=2, thrust_history=2, horizon=2)
