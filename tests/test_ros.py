"""The ROS path: bags -> datasets, serve-sim + RosbridgePlant end to end against the in-process plant."""
from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from usv_nmpc.config import TS  # noqa: E402
from usv_nmpc.data.bags import DRIVE_TYPE, FLOAT_STAMPED_TYPE, BagConfig, bag_topics, heron_typestore, read_bag  # noqa: E402,E501
from usv_nmpc.data.collect import collect, interpolate_odometry, synchronize  # noqa: E402
from usv_nmpc.plant.heron import HeronPlant  # noqa: E402
from usv_nmpc.plant.thrusters import thrust_to_command  # noqa: E402

EPOCH = 1_700_000_000.0  # bag clocks are absolute ROS times


# ------------------------------------------------------------------------------------ bag helpers
def _raw_log(n: int = 50, seed: int = 3):
    """A short built-in recording: commands at 10 Hz, odometry at 20 Hz (the reference for the bags)."""
    rng = np.random.default_rng(seed)
    thrusts = np.column_stack([rng.uniform(-15, 30, n), rng.uniform(-15, 30, n)])
    thrusts = np.repeat(thrusts[::5], 5, axis=0)[:n]  # piecewise constant, changes every 0.5 s
    return collect(HeronPlant(seed=seed), thrusts, progress=False)


def _odom_msg(store, t, row, ros2):
    Odometry = store.types["nav_msgs/msg/Odometry"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    g = store.types
    sec = int(math.floor(t))
    stamp = Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))
    header = Header(stamp=stamp, frame_id="odom") if ros2 else Header(seq=0, stamp=stamp, frame_id="odom")
    _, u, v, r, x, y, psi = row
    V3, Q = g["geometry_msgs/msg/Vector3"], g["geometry_msgs/msg/Quaternion"]
    pose = g["geometry_msgs/msg/PoseWithCovariance"](
        pose=g["geometry_msgs/msg/Pose"](position=g["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
                                         orientation=Q(x=0.0, y=0.0, z=math.sin(psi / 2), w=math.cos(psi / 2))),
        covariance=np.zeros(36))
    twist = g["geometry_msgs/msg/TwistWithCovariance"](
        twist=g["geometry_msgs/msg/Twist"](linear=V3(x=u, y=v, z=0.0), angular=V3(x=0.0, y=0.0, z=r)),
        covariance=np.zeros(36))
    return Odometry(header=header, child_frame_id="base_link", pose=pose, twist=twist)


def _write_bag(path: Path, raw, *, ros2: bool, commands: str = "drive", with_odom: bool = True,
               storage: str = "sqlite3", seed: int = 0):
    """Write `raw` as a bag: /cmd_drive (10 Hz, jittered record times) or the 20 Hz thruster pair."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

    store = heron_typestore(ros2=ros2)
    ser = store.serialize_cdr if ros2 else store.serialize_ros1
    rng = np.random.default_rng(seed)
    if ros2:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    else:
        writer = Writer1(path)
    msgs = []  # (record time [s], connection key, message, type)
    cmd = raw.cmd
    if commands == "drive":
        Drive = store.types[DRIVE_TYPE]
        jitter = np.concatenate([[0.0], rng.uniform(-0.03, 0.03, len(cmd) - 1)])  # first on time
        for (t, fl, fr), dj in zip(cmd, jitter):
            c = thrust_to_command(np.array([fl, fr]))
            msgs.append((EPOCH + t + dj, "/cmd_drive", Drive(left=float(c[0]), right=float(c[1])), DRIVE_TYPE))
    else:
        # The translator republishes the latest /cmd_drive per thruster at 20 Hz (thesis 4.1).
        FloatStamped, Header, Time = (store.types[FLOAT_STAMPED_TYPE], store.types["std_msgs/msg/Header"],
                                      store.types["builtin_interfaces/msg/Time"])
        t_end = cmd[-1, 0] + TS
        for t in np.arange(0.025, t_end, 0.05):
            k = int(np.searchsorted(cmd[:, 0], t + 1e-9, side="right") - 1)
            c = thrust_to_command(cmd[k, 1:3])
            ta = EPOCH + t
            sec = int(ta)
            stamp = Time(sec=sec, nanosec=int(round((ta - sec) * 1e9)))
            for idx, val in (("1", c[0]), ("0", c[1])):  # 1 = left, 0 = right
                hdr = Header(stamp=stamp, frame_id="") if ros2 else Header(seq=0, stamp=stamp, frame_id="")
                msgs.append((ta + 0.002, f"/heron/thrusters/{idx}/input", FloatStamped(header=hdr, data=float(val)),
                             FLOAT_STAMPED_TYPE))
    if with_odom:
        for row in raw.odom:
            msgs.append((EPOCH + row[0] + 0.001, "/odometry/base", _odom_msg(store, EPOCH + row[0], row, ros2),
                         "nav_msgs/msg/Odometry"))
    msgs.sort(key=lambda m: m[0])
    with writer:
        conns = {}
        for _, topic, _, typ in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, typ, typestore=store)
        for t, topic, msg, typ in msgs:
            writer.write(conns[topic], int(round(t * 1e9)), ser(msg, typ))
    return path


# ------------------------------------------------------------------------------------ bag tests
@pytest.mark.parametrize("ros2,commands,storage", [(False, "drive", None), (True, "thrusters", "sqlite3"),
                                                   (True, "drive", "mcap")])
def test_bag_to_dataset_matches_builtin_synchronization(tmp_path, ros2, commands, storage):
    raw = _raw_log()
    ref = synchronize(raw)
    bag = _write_bag(tmp_path / ("rec" if ros2 else "rec.bag"), raw, ros2=ros2, commands=commands,
                     storage=storage or "sqlite3")
    ds = read_bag(bag)
    # The grid starts where every stream has started: at the first /cmd_drive (t = 0) or at the
    # first 20 Hz thruster sample (t = 0.025 s), and holds a row per Ts.
    t0 = ds.meta["t0_abs_s"] - EPOCH
    assert abs(t0 - (0.0 if commands == "drive" else 0.025)) < 1e-6
    n = len(ref)
    assert len(ds) == n
    np.testing.assert_allclose(ds.t, np.arange(n) * TS, atol=1e-9)  # 10 Hz grid from 0
    grid = t0 + np.arange(n) * TS
    # tau_k: the command in force in the middle of [t_k, t_k + Ts) (Table 4.1 round trip, float32 Drive).
    k_cmd = np.searchsorted(raw.cmd[:, 0], grid + TS / 2, side="right") - 1
    np.testing.assert_allclose(ds.tau, raw.cmd[k_cmd, 1:3], atol=1e-4)
    # nu_k, eta_k: odometry linearly interpolated at t_k, exactly as the built-in synchronization.
    nu, eta = interpolate_odometry(raw.odom, grid)
    np.testing.assert_allclose(ds.nu, nu, atol=1e-6)
    np.testing.assert_allclose(ds.eta[:, :2], eta[:, :2], atol=1e-6)
    np.testing.assert_allclose(np.unwrap(ds.eta[:, 2]), np.unwrap(eta[:, 2]), atol=1e-6)
    if commands == "drive":  # commands on the built-in grid: the built-in dataset itself
        np.testing.assert_allclose(ds.tau, ref.tau, atol=1e-4)
        np.testing.assert_allclose(ds.nu, ref.nu, atol=1e-6)
    assert ds.meta["bag_format"] == ("ros2" if ros2 else "ros1")


def test_bag_commands_resampled_by_zero_order_hold(tmp_path):
    """Commands only when they change (irregular): each row holds the last command before its mid-point."""
    raw = _raw_log(n=30)
    changes = np.flatnonzero(np.concatenate([[True], np.any(np.diff(raw.cmd[:, 1:], axis=0) != 0, axis=1)]))
    sparse = raw.__class__(cmd=raw.cmd[changes], odom=raw.odom, ts=raw.ts)
    bag = _write_bag(tmp_path / "sparse.bag", sparse, ros2=False)
    ds = read_bag(bag)
    ref = synchronize(raw)
    # The last command change is at row changes[-1]; rows end Ts/2 after it.
    assert len(ds) == changes[-1] + 1
    np.testing.assert_allclose(ds.tau, ref.tau[: len(ds)], atol=1e-4)


def test_bag_without_topic_lists_the_topics(tmp_path):
    raw = _raw_log(n=10)
    bag = _write_bag(tmp_path / "noodom.bag", raw, ros2=False, with_odom=False)
    assert set(bag_topics(bag)) == {"/cmd_drive"}
    with pytest.raises(ValueError, match=r"no topic '/odometry/base'.*/cmd_drive \(heron_msgs/msg/Drive, 10 msgs\)"):
        read_bag(bag)
    with pytest.raises(ValueError, match="no topic '/odom'"):
        read_bag(bag, BagConfig(odom_topic="/odom"))


def test_collect_from_bag_cli(tmp_path):
    from usv_nmpc.cli import main
    from usv_nmpc.data.dataset import read_dataset

    raw = _raw_log(n=20)
    bag = _write_bag(tmp_path / "rec.bag", raw, ros2=False)
    out = tmp_path / "train.csv"
    assert main(["collect", "--from-bag", str(bag), "--out", str(out)]) == 0
    ds = read_dataset(out)
    assert len(ds) == 20
    np.testing.assert_allclose(ds.tau, synchronize(raw).tau, atol=1e-4)
    assert ds.meta["generator"] == "usv_nmpc.data.bags.read_bag"


# ------------------------------------------------------------------------------------ serve-sim end to end
roslibpy = pytest.importorskip("roslibpy")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start_serve_sim(*extra: str) -> tuple[subprocess.Popen, int]:
    """`usv-nmpc serve-sim` on a free loopback port, as a separate process; returns (process, port)."""
    port = _free_port()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "usv_nmpc.cli", "serve-sim", "--port", str(port),
                             "--max-duration", "60", *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    if f":{port}" not in line:
        proc.kill()
        raise AssertionError(f"serve-sim did not start: {line!r} {proc.stderr.read()}")
    from loopback import listening_addresses, off_loopback

    # It listens on its port, on loopback only, and names no other address.
    assert any(a.endswith(f":{port}") for a in listening_addresses(proc.pid)), listening_addresses(proc.pid)
    bad = off_loopback([proc.pid])
    if bad:
        proc.kill()
        raise AssertionError("serve-sim is not on loopback only:\n" + "\n".join(bad))
    return proc, port


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=10)
    for f in (proc.stdout, proc.stderr):
        f.close()


@pytest.fixture(scope="module")
def fossen_controller():
    """The velocity NMPC (control.controller.RtiController) around the thesis Table 4.2 Fossen model."""
    pytest.importorskip("casadi")
    from usv_nmpc.config import THESIS_FOSSEN_PARAMS
    from usv_nmpc.control.controller import RtiController
    from usv_nmpc.control.options import VelocityOcpOptions
    from usv_nmpc.models.fossen import FossenModel

    return RtiController(FossenModel(dict(THESIS_FOSSEN_PARAMS)), VelocityOcpOptions(horizon=10))


def _surge_step():
    """0 m/s for 0.5 s, then 1.2 m/s surge; no sway, no yaw rate."""
    from usv_nmpc.control.references import Reference, Sinusoid

    return Reference([Sinusoid("u", 1.2, 0.0, 0.0, start=0.5)], "surge step")


class _Events:
    """A plant wrapper that runs events[k]() before step k, and records what the loop sent."""

    def __init__(self, plant, events):
        self.plant, self.events, self.ts, self.k = plant, events, plant.ts, 0
        self.sent, self.stale = [], []

    def reset(self):
        return self.plant.reset()

    def step(self, tau):
        if self.k in self.events:
            self.events[self.k]()
        self.k += 1
        obs = self.plant.step(tau)
        self.sent.append(np.asarray(obs.info["command"], float))
        self.stale.append(bool(obs.info["stale"]))
        return obs


def _runs(stale) -> list[tuple[int, int]]:
    """(first, end) of each run of consecutive True in `stale`."""
    s = np.concatenate([[False], np.asarray(stale, bool), [False]]).astype(int)
    d = np.diff(s)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def test_velocity_nmpc_over_serve_sim_matches_in_process(fossen_controller):
    """serve-sim in lockstep (one control period per command): the remote run does not depend on
    how fast this machine is, so every step is one Ts of boat time."""
    from usv_nmpc.control.loop import run_closed_loop
    from usv_nmpc.models.metrics import fit_percent
    from usv_nmpc.plant.factory import make_plant

    ref = _surge_step()
    local = run_closed_loop(make_plant("builtin"), fossen_controller, ref, 6.0)
    proc, port = _start_serve_sim("--lockstep")
    try:
        # stale_after: no wall-clock deadline a loaded machine could miss between two steps
        plant = make_plant(f"ws://127.0.0.1:{port}", {"stale_after": "60"})
        rec = _Events(plant, {})
        try:
            remote = run_closed_loop(rec, fossen_controller, ref, 6.0)
        finally:
            plant.close()
    finally:
        _stop(proc)
    assert remote.stale_steps == 0 and not any(rec.stale)
    # Paced on the odometry clock: exactly one Ts of boat time per step; the loop's time starts at 0.
    assert remote.t[0] == 0.0 and len(remote.t) == len(local.t)
    np.testing.assert_allclose(np.diff(remote.t), TS, atol=1e-9)
    assert np.all(np.isfinite(remote.true_nu))  # serve-sim's ground-truth topic
    fit_local = fit_percent(local.ref[:, 0], local.true_nu[:, 0])
    fit_remote = fit_percent(remote.ref[:, 0], remote.true_nu[:, 0])
    assert fit_local > 60.0
    assert abs(fit_remote - fit_local) < 3.0, (fit_local, fit_remote)
    # The remote boat receives the commands through the inverse of Table 4.1.
    np.testing.assert_allclose(np.array(rec.sent), thrust_to_command(remote.tau), atol=1e-12)


def _outage_run(fossen_controller, caplog, events, duration: float):
    """A lockstep serve-sim, the NMPC on it for `duration` with events[k](proc) before step k;
    returns (stale flags, loop log, warnings, sent commands)."""
    import signal

    from usv_nmpc.control.loop import run_closed_loop
    from usv_nmpc.plant.rosbridge import RosbridgePlant

    proc, port = _start_serve_sim("--lockstep")
    plant = RosbridgePlant(port=port, stale_after=2.0)  # longer than any pause between two steps here
    rec = _Events(plant, {k: (lambda f=f: f(proc)) for k, f in events.items()})
    try:
        with caplog.at_level("WARNING", logger="usv_nmpc.plant.rosbridge"):
            log = run_closed_loop(rec, fossen_controller, _surge_step(), duration)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            _stop(proc)
        plant.close()
    warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
    return np.array(rec.stale), log, warnings, np.array(rec.sent)


def _assert_zero_thrust_while_stale(stale, log, sent) -> None:
    from usv_nmpc.control.loop import STALE_STATUS

    # The loop skips the solver and applies zero thrust on every stale observation ...
    skipped = np.flatnonzero(stale[:-1]) + 1  # flag of the observation step k returned = the loop's input k + 1
    assert log.stale_steps == len(skipped)
    np.testing.assert_array_equal(log.tau[skipped], 0.0)
    assert np.all(log.status[skipped] == STALE_STATUS)
    # ... and the plant sent zero thrust while stale, whatever it was asked for.
    np.testing.assert_array_equal(sent[stale], 0.0)
    assert np.any(np.abs(log.tau[:10]) > 1.0)  # it did drive before


def test_stale_odometry_gives_zero_thrust_until_it_returns(fossen_controller, caplog):
    """In lockstep odometry comes only as the answer to a command, so SIGSTOP before step 10 stops
    it from step 10 on, whatever the machine's speed; after SIGCONT control resumes."""
    import signal

    stale, log, warnings, sent = _outage_run(fossen_controller, caplog, {
        10: lambda proc: os.kill(proc.pid, signal.SIGSTOP),  # odometry stops, the connection stays
        22: lambda proc: os.kill(proc.pid, signal.SIGCONT),  # data returns
    }, 6.0)
    ((stop, back),) = _runs(stale)  # one outage, nothing stale before or after it
    assert stop == 10 and 22 <= back < len(stale), _runs(stale)  # it ends once the simulator answers again
    _assert_zero_thrust_while_stale(stale, log, sent)
    assert len(warnings) == 1 and "no odometry" in warnings[0], warnings  # one warning per outage


def test_a_lost_connection_gives_zero_thrust_to_the_end(fossen_controller, caplog):
    stale, log, warnings, sent = _outage_run(fossen_controller, caplog, {10: _stop}, 2.0)  # the simulator dies
    assert _runs(stale) == [(10, len(stale))]
    _assert_zero_thrust_while_stale(stale, log, sent)
    assert len(warnings) == 1 and "connection lost" in warnings[0], warnings


def test_serve_sim_protocol_checks_types_and_messages():
    """The bridge answers bad requests with a status error and never drives on a malformed command."""
    from usv_nmpc.plant.serve_sim import SimBridge, SimServerConfig

    out = []
    bridge = SimBridge(SimServerConfig(), lambda client, msg: out.append((client, msg)))
    bridge.handle("a", '{"op": "advertise", "id": "1", "topic": "/cmd_drive", "type": "std_msgs/Float64"}')
    assert out[-1][1]["op"] == "status" and "does not match" in out[-1][1]["msg"]
    bridge.handle("a", '{"op": "publish", "topic": "/cmd_drive", "msg": {"left": "x", "right": 0.5}}')
    assert out[-1][1]["level"] == "error" and bridge.command == (0.0, 0.0)
    bridge.handle("a", '{"op": "publish", "topic": "/cmd_drive", "msg": {"left": 2.0, "right": -0.5}}')
    assert bridge.command == (1.0, -0.5)  # clamped to [-1, 1] like the thruster plugin
    bridge.handle("b", '{"op": "subscribe", "id": "s", "topic": "/odometry/base", "type": "nav_msgs/msg/Odometry"}')
    n = len(out)
    for _ in range(20):  # 0.1 s of simulation at 5 ms ticks: two odometry samples at 20 Hz
        bridge.tick()
    pubs = [m for c, m in out[n:] if c == "b" and m["op"] == "publish"]
    assert [p["msg"]["header"]["stamp"] for p in pubs] == [{"secs": 0, "nsecs": 50_000_000},
                                                           {"secs": 0, "nsecs": 100_000_000}]
    assert pubs[-1]["msg"]["twist"]["twist"]["linear"]["x"] > 0  # it moves forward on the command
    bridge.drop("a")  # the commanding client leaves: thrust back to zero
    assert bridge.command == (0.0, 0.0)
    bridge.handle("b", "not json")
    assert out[-1][1]["op"] == "status"
