"""Identification datasets from recorded ROS bags (ROS 1 .bag, ROS 2 folder with .db3 or .mcap).

Read with the pure-Python `rosbags` library (no ROS install needed; `pip install usv-nmpc[ros]`).

Streams taken from the bag:

- thruster commands, one of
  * `/cmd_drive` heron_msgs/Drive {float32 left, float32 right}: normalized commands in [-1, 1];
    the message has no header, so each is stamped with its bag record time;
  * the per-thruster pair the Heron simulator's translator republishes at 20 Hz,
    `/heron/thrusters/1/input` (left) and `/heron/thrusters/0/input` (right), with a `data` field
    holding the normalized command: uuv_gazebo_ros_plugins_msgs/FloatStamped (header stamp used),
    std_msgs/Float64 or std_msgs/Float32 (record time used);
  normalized commands become thrust [N] through Table 4.1 (`plant.thrusters.command_to_thrust`);
- odometry, `/odometry/base` nav_msgs/Odometry: body-frame twist -> (u, v, r) = twist.linear.x,
  twist.linear.y, twist.angular.z; pose -> (x, y, yaw from the quaternion); stamped with the
  header stamp (record time when the stamp is zero). Optionally the pose from another
  nav_msgs/Odometry topic (e.g. `/odometry/filtered`), linearly interpolated onto the
  odometry stamps.

Commands arrive at irregular rates (10 Hz from a controller, 20 Hz from the translator, with
jitter, or only when they change), so the command stream is first resampled to a 10 Hz grid
t_k = t_first + k Ts by zero-order hold: tau_k is the last command received at or before the
*middle* of [t_k, t_k + Ts), i.e. the command in force over that row's interval (a controller
issuing at 10 Hz with up to Ts/2 jitter gets its own commands back one per row). The grid starts
at the first instant when every command stream and the odometry have started, and ends at the
last odometry sample or Ts/2 after the last command, whichever is first. The resampled commands and the odometry then go through the same
`data.collect.synchronize` as the built-in collection (odometry linearly interpolated onto the
grid stamps), so a bag dataset has the format and row convention of every other dataset. The
t column is relative to the first grid stamp (absolute times are in the sidecar).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..config import TS

# Message definitions not in the standard typestores (heron_msgs, UUV Simulator plugins).
DRIVE_TYPE = "heron_msgs/msg/Drive"
DRIVE_MSG = "float32 left\nfloat32 right\n"
FLOAT_STAMPED_TYPE = "uuv_gazebo_ros_plugins_msgs/msg/FloatStamped"
FLOAT_STAMPED_MSG = "std_msgs/Header header\nfloat64 data\n"
ODOMETRY_TYPE = "nav_msgs/msg/Odometry"
THRUSTER_TYPES = (FLOAT_STAMPED_TYPE, "std_msgs/msg/Float64", "std_msgs/msg/Float32")

INSTALL_HINT = "reading bags needs the 'ros' extra: pip install 'usv-nmpc[ros]' (rosbags)"


@dataclass
class BagConfig:
    """Which topics of a bag make a dataset; defaults are the Heron simulator's names (thesis 4.1)."""

    odom_topic: str = "/odometry/base"  # body-frame twist, 20 Hz (thesis 4.1, [47])
    pose_topic: str | None = None  # None: pose from odom_topic; e.g. "/odometry/filtered"
    cmd_topic: str | None = None  # heron_msgs/Drive topic; None: "/cmd_drive" if present, else thrusters
    thruster_topics: tuple[str, str] = ("/heron/thrusters/1/input", "/heron/thrusters/0/input")  # (left,
    # right): the translator publishes the left thruster on 1 and the right on 0 (heron_simulator)
    ts: float = TS  # grid period [s] (thesis 4.2)
    odom_time: str = "header"  # "header" stamps (record time when zero) or "record" time for odometry
    t_start: float | None = None  # keep only grid stamps >= this many s after the first one
    t_end: float | None = None  # ... and <= this many s after the first one

    def __post_init__(self):
        if self.odom_time not in ("header", "record"):
            raise ValueError(f"BagConfig.odom_time must be 'header' or 'record', got {self.odom_time!r}")
        if not (isinstance(self.ts, (int, float)) and math.isfinite(self.ts) and self.ts > 0):
            raise ValueError(f"BagConfig.ts must be a positive number of seconds, got {self.ts!r}")
        if len(self.thruster_topics) != 2:
            raise ValueError(f"BagConfig.thruster_topics must be (left, right), got {self.thruster_topics!r}")


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ModuleNotFoundError as exc:  # pragma: no cover - depends on the install
        raise RuntimeError(f"{INSTALL_HINT} ({exc})") from None
    return AnyReader, Stores, get_types_from_msg, get_typestore


def heron_typestore(ros2: bool = False):
    """A rosbags typestore (ROS 1 Noetic or ROS 2 Humble) plus heron_msgs/Drive and FloatStamped."""
    _, Stores, get_types_from_msg, get_typestore = _rosbags()
    store = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    extra = {}
    extra.update(get_types_from_msg(DRIVE_MSG, DRIVE_TYPE))
    extra.update(get_types_from_msg(FLOAT_STAMPED_MSG, FLOAT_STAMPED_TYPE))
    store.register(extra)
    return store


def _open_reader(path: Path):
    AnyReader, *_ = _rosbags()
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such bag (a ROS 1 .bag file or a ROS 2 bag folder)")
    ros2 = path.is_dir()
    reader = AnyReader([path], default_typestore=heron_typestore(ros2=ros2))
    try:
        reader.open()
    except Exception as exc:
        raise ValueError(f"{path}: cannot read as a ROS bag ({type(exc).__name__}: {exc})") from None
    # Bags with embedded definitions for some topics only: add ours for the rest.
    missing = {}
    ours = heron_typestore(ros2=reader.is2)
    for c in reader.connections:
        if c.msgtype not in reader.typestore.fielddefs and c.msgtype in ours.fielddefs:
            missing[c.msgtype] = ours.fielddefs[c.msgtype]
    if missing:
        deps = _with_dependencies(ours, set(missing))  # with Header, Time, ... they refer to
        reader.typestore.register({n: ours.fielddefs[n] for n in deps if n not in reader.typestore.fielddefs})
    return reader


def _with_dependencies(store, names: set[str]) -> set[str]:
    """`names` plus every message type their fields refer to, recursively."""
    out, todo = set(), list(names)
    while todo:
        name = todo.pop()
        if name in out or name not in store.fielddefs:
            continue
        out.add(name)
        _, fields = store.fielddefs[name]
        for _, desc in fields:
            todo.extend(_type_names(desc))
    return out


def _type_names(desc) -> list[str]:
    """Message type names inside a rosbags field descriptor ((kind, payload) tuples)."""
    names = []
    if isinstance(desc, tuple):
        for item in desc:
            if isinstance(item, str) and "/" in item:
                names.append(item)
            elif isinstance(item, tuple):
                names.extend(_type_names(item))
    return names


def bag_topics(path: str | Path) -> dict[str, tuple[str | None, int]]:
    """{topic: (message type, message count)} of a bag."""
    reader = _open_reader(Path(path))
    try:
        return {name: (info.msgtype, int(info.msgcount)) for name, info in reader.topics.items()}
    finally:
        reader.close()


def _topic_list(topics: dict) -> str:
    return ", ".join(f"{n} ({t}, {c} msgs)" for n, (t, c) in sorted(topics.items())) or "none"


def _stamp(msg, base_ns: int) -> float | None:
    """Header stamp [s] relative to base_ns (integer nanoseconds first: float64 keeps full precision);
    None for an unset (zero) stamp."""
    st = msg.header.stamp
    ns = int(st.sec) * 1_000_000_000 + int(st.nanosec)
    return (ns - base_ns) * 1e-9 if ns else None


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _read_topic(reader, path: Path, topic: str, topics: dict, allowed: tuple[str, ...]):
    """Yield (record time [s] after the bag start, message) of one topic, checking its type."""
    if topic not in topics:
        raise ValueError(f"{path}: bag has no topic {topic!r}; topics in the bag: {_topic_list(topics)}")
    msgtype = topics[topic][0]
    if msgtype not in allowed:
        raise ValueError(f"{path}: topic {topic!r} has message type {msgtype}; supported: {', '.join(allowed)}")
    conns = [c for c in reader.connections if c.topic == topic]
    for conn, t_ns, raw in reader.messages(connections=conns):
        yield (t_ns - reader.start_time) * 1e-9, reader.deserialize(raw, conn.msgtype)


def _odometry(reader, path, topic, topics, odom_time) -> np.ndarray:
    rows = []
    for t_rec, msg in _read_topic(reader, path, topic, topics, (ODOMETRY_TYPE,)):
        t = _stamp(msg, reader.start_time) if odom_time == "header" else t_rec
        if t is None:
            t = t_rec
        tw, po = msg.twist.twist, msg.pose.pose
        rows.append((t, tw.linear.x, tw.linear.y, tw.angular.z, po.position.x, po.position.y, _yaw(po.orientation)))
    if not rows:
        raise ValueError(f"{path}: topic {topic!r} has no messages")
    arr = np.array(rows, dtype=float)
    arr = arr[np.argsort(arr[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(arr[:, 0]) > 1e-9])  # drop repeated stamps
    arr = arr[keep]
    arr[:, 6] = np.unwrap(arr[:, 6])
    return arr


def _zoh(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold: the last value with t_src <= t (t_src sorted; t >= t_src[0])."""
    idx = np.searchsorted(t_src, t + 1e-9, side="right") - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def _command_streams(reader, path, cfg: BagConfig, topics) -> tuple[list[np.ndarray], str, dict]:
    """[(t, left), (t, right)] normalized command streams and a description of the source."""
    from ..plant.thrusters import command_to_thrust

    cmd_topic = cfg.cmd_topic
    if cmd_topic is None and "/cmd_drive" in topics:
        cmd_topic = "/cmd_drive"
    if cmd_topic is not None:
        rows = [(t, float(m.left), float(m.right))
                for t, m in _read_topic(reader, path, cmd_topic, topics, (DRIVE_TYPE,))]
        if not rows:
            raise ValueError(f"{path}: topic {cmd_topic!r} has no messages")
        arr = np.array(rows)
        streams = [arr[:, [0, 1]], arr[:, [0, 2]]]
        source = {"topic": cmd_topic, "type": DRIVE_TYPE, "stamp": "record time"}
    else:
        left, right = cfg.thruster_topics
        if left not in topics and right not in topics:
            raise ValueError(
                f"{path}: bag has neither a heron_msgs/Drive command topic ('/cmd_drive') nor the thruster "
                f"topics {left!r} (left) and {right!r} (right); topics in the bag: {_topic_list(topics)}")
        streams, types = [], []
        for topic in (left, right):
            rows = []
            for t_rec, m in _read_topic(reader, path, topic, topics, THRUSTER_TYPES):
                t = _stamp(m, reader.start_time) if hasattr(m, "header") else t_rec
                rows.append((t_rec if t is None else t, float(m.data)))
            if not rows:
                raise ValueError(f"{path}: topic {topic!r} has no messages")
            types.append(topics[topic][0])
            streams.append(np.array(rows))
        source = {"topic": [left, right], "type": types, "stamp": "header stamp (FloatStamped) or record time"}
    out = []
    for s in streams:
        s = s[np.argsort(s[:, 0], kind="stable")]
        if not np.all(np.isfinite(s[:, 1])):
            i = int(np.flatnonzero(~np.isfinite(s[:, 1]))[0])
            raise ValueError(f"{path}: command at t={s[i, 0]:.6f} s is not finite")
        s = s.copy()
        s[:, 1] = command_to_thrust(np.clip(s[:, 1], -1.0, 1.0))  # Table 4.1
        out.append(s)
    gaps = [float(np.max(np.diff(s[:, 0]))) if len(s) > 1 else 0.0 for s in out]
    source["max_command_gap_s"] = max(gaps)
    source["commands"] = [int(len(s)) for s in out]
    return out, cmd_topic or "thrusters", source


def read_bag(path: str | Path, config: BagConfig | None = None, **overrides):
    """Read a ROS 1 .bag or ROS 2 bag folder into a synchronized `Dataset` (see the module docstring).

    `overrides` replace fields of `config` (e.g. `read_bag(p, cmd_topic="/cmd_drive")`).
    Raises ValueError naming the bag and listing its topics when a needed topic is missing.
    """
    from .collect import RawLog, synchronize

    cfg = config or BagConfig()
    if overrides:
        cfg = BagConfig(**{**asdict(cfg), **overrides})
    path = Path(path)
    reader = _open_reader(path)
    try:
        topics = {name: (info.msgtype, int(info.msgcount)) for name, info in reader.topics.items()}
        base_ns = int(reader.start_time)
        odom = _odometry(reader, path, cfg.odom_topic, topics, cfg.odom_time)
        if cfg.pose_topic is not None:
            pose = _odometry(reader, path, cfg.pose_topic, topics, cfg.odom_time)
            for j in (4, 5, 6):
                odom[:, j] = np.interp(odom[:, 0], pose[:, 0], pose[:, j])
        streams, _, source = _command_streams(reader, path, cfg, topics)
    finally:
        reader.close()

    ts = float(cfg.ts)
    t_first = max([s[0, 0] for s in streams] + [odom[0, 0]])
    # Last row: odometry still covers its stamp, and a command was seen within Ts/2 of it (no row
    # past the end of the recorded commands on the strength of the hold alone).
    t_last = min([odom[-1, 0]] + [s[-1, 0] + 0.5 * cfg.ts for s in streams])
    n = int(math.floor((t_last - t_first) / ts + 1e-9)) + 1
    if n < 2:
        raise ValueError(f"{path}: commands and odometry overlap for {max(0.0, t_last - t_first):.3f} s only; "
                         f"need at least two samples at Ts = {ts} s")
    grid = t_first + np.arange(n) * ts
    # Zero-order hold at the middle of each row's interval: the command in force over [t_k, t_k + Ts).
    tau = np.column_stack([_zoh(s[:, 0], s[:, 1], grid + 0.5 * ts) for s in streams])
    keep = np.ones(n, bool)
    if cfg.t_start is not None:
        keep &= grid - t_first >= cfg.t_start - 1e-9
    if cfg.t_end is not None:
        keep &= grid - t_first <= cfg.t_end + 1e-9
    if keep.sum() < 2:
        raise ValueError(f"{path}: t_start/t_end leave {int(keep.sum())} rows")
    grid, tau = grid[keep], tau[keep]
    t0 = float(grid[0])
    rel = np.round(grid - t0, 9)
    odom_rel = odom.copy()
    odom_rel[:, 0] -= t0
    raw = RawLog(cmd=np.column_stack([rel, tau]), odom=odom_rel, ts=ts)
    ds = synchronize(raw)
    ds.meta = {
        "generator": "usv_nmpc.data.bags.read_bag",
        "bag": str(path),
        "bag_format": "ros2" if path.is_dir() else "ros1",
        "t0_abs_s": base_ns * 1e-9 + t0,  # absolute time of row 0 (bag clock)
        "commands": source,
        "odometry": {"topic": cfg.odom_topic, "pose_topic": cfg.pose_topic or cfg.odom_topic,
                     "stamp": cfg.odom_time, "samples": int(len(odom))},
        "resampling": "zero-order hold of each command stream at the middle of each Ts interval of the "
                      "grid t_first + k Ts, then odometry linearly interpolated onto the grid stamps",
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        **ds.meta,
    }
    return ds


__all__ = ["BagConfig", "read_bag", "bag_topics", "heron_typestore", "DRIVE_TYPE", "DRIVE_MSG",
           "FLOAT_STAMPED_TYPE", "FLOAT_STAMPED_MSG"]
