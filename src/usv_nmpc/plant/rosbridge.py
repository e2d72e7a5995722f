"""A boat behind rosbridge (Gazebo Heron, a real Heron, or `usv-nmpc serve-sim`) as a `Plant`.

Uses roslibpy (`pip install usv-nmpc[ros]`). Subscribes to the body-frame odometry
(/odometry/base, nav_msgs/Odometry: (u, v, r) = twist.linear.x, twist.linear.y, twist.angular.z)
and a pose source (/odometry/filtered: position x, y and yaw from the orientation quaternion),
and publishes heron_msgs/Drive {left, right} on /cmd_drive, thrust [N] mapped to the normalized
command through the inverse of Table 4.1 (`thrusters.thrust_to_command`).

Pacing: the 10 Hz loop runs on the *odometry clock*. `step(tau)` publishes the command and
returns as soon as an odometry sample stamped at least Ts after the observation the command was
computed from has arrived (so a controller that takes 5 ms or 60 ms still samples every 0.1 s of
boat time), or after a timeout.

Stale data -- no odometry for more than `stale_after` s of wall time, a dropped connection, or
time stamps that go backwards (a simulator restart) -- is handled inside the plant so the
controller never acts on it:
  * the plant publishes zero thrust (when the connection is up) and logs one warning per outage;
  * `step()` returns the last good observation with `info["stale"] = True` and
    `info["stale_reason"]`; the control loop sends zero thrust while the flag is set, and the plant
    itself also replaces the command computed from a stale observation by zero thrust;
  * when fresh odometry returns, the next `step()` returns it with `stale = False` (one info
    message is logged), and control resumes.
`true_nu` / `true_eta` are NaN (unknown on a real boat) unless ground truth arrives on
`ground_truth_topic` (serve-sim publishes it on /usv_nmpc/ground_truth).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..config import TS
from .base import Observation, PlantLimits, check_thrust
from .heron import HERON_LIMITS
from .thrusters import thrust_to_command

LOG = logging.getLogger(__name__)
INSTALL_HINT = "the ROS bridge needs the 'ros' extra: pip install 'usv-nmpc[ros]' (roslibpy)"
_NAN3 = np.full(3, np.nan)


class _ClosedSendFilter(logging.Filter):
    """Drop twisted's traceback for a command queued just before the link died (reported by us instead)."""

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            text = record.getMessage()
        except Exception:
            return True
        return "Attempt to send on a closed protocol" not in text


_CLOSED_SEND_FILTER = _ClosedSendFilter()


@dataclass
class RosbridgeConfig:
    """Where the boat is and how its topics are called; defaults are the Heron simulator's (thesis 4.1)."""

    host: str = "127.0.0.1"  # rosbridge host (a port forwarded from the simulator container)
    port: int = 9090  # rosbridge_server's default WebSocket port
    odom_topic: str = "/odometry/base"  # body-frame twist at 20 Hz (thesis 4.1, [47])
    odom_type: str = "nav_msgs/Odometry"
    pose_topic: str | None = "/odometry/filtered"  # world pose (thesis 4.1); None = pose of odom_topic
    pose_type: str = "nav_msgs/Odometry"
    cmd_topic: str = "/cmd_drive"  # normalized thruster commands (thesis 4.1, Table 4.1)
    cmd_type: str = "heron_msgs/Drive"
    ground_truth_topic: str | None = "/usv_nmpc/ground_truth"  # serve-sim only; None = do not subscribe
    ground_truth_type: str = "nav_msgs/Odometry"
    ts: float = TS  # control period on the odometry clock [s] (thesis 4.2)
    stale_after: float = 0.5  # no odometry for this long [s, wall clock] = stale
    step_timeout: float | None = None  # longest wait for the next sample [s, wall]; None = stale_after
    connect_timeout: float = 10.0  # wait this long for the connection and the first odometry [s]
    reconnect_max_delay: float = 2.0  # cap of roslibpy's reconnection back-off [s]
    stamp_tolerance: float = 0.01  # a sample counts as "Ts later" from Ts - this [s] on
    transport: str | None = None  # roslibpy transport ("twisted" default, "asyncio")

    def __post_init__(self):
        if not isinstance(self.port, int) or not (0 < self.port < 65536):
            raise ValueError(f"RosbridgeConfig.port must be an integer in 1..65535, got {self.port!r}")
        for name in ("ts", "stale_after", "connect_timeout", "reconnect_max_delay"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"RosbridgeConfig.{name} must be a positive number of seconds, got {val!r}")
        if self.step_timeout is not None and not (self.step_timeout > 0):
            raise ValueError(f"RosbridgeConfig.step_timeout must be > 0 s or None, got {self.step_timeout!r}")

    @classmethod
    def from_url(cls, url: str, **kw) -> "RosbridgeConfig":
        """`ws://host:port` -> config (other fields from `kw`)."""
        host, port = parse_ws_url(url)
        return cls(host=host, port=port, **kw)


def parse_ws_url(url: str) -> tuple[str, int]:
    """'ws://host:port' (port optional, default 9090) -> (host, port)."""
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    if parts.scheme != "ws" or not parts.hostname:
        raise ValueError(f"rosbridge address must look like ws://HOST:PORT, got {url!r}")
    try:
        port = parts.port or 9090
    except ValueError:
        raise ValueError(f"rosbridge address {url!r}: port is not a number in 1..65535") from None
    return parts.hostname, int(port)


def stamp_seconds(header: dict | None) -> float:
    """Header stamp in seconds; accepts ROS 1 {secs, nsecs} and ROS 2 {sec, nanosec}; 0 if missing."""
    if not header:
        return 0.0
    st = header.get("stamp") or {}
    sec = st.get("secs", st.get("sec", 0)) or 0
    nsec = st.get("nsecs", st.get("nanosec", 0)) or 0
    return float(sec) + 1e-9 * float(nsec)


def yaw_from_quaternion(q: dict) -> float:
    """Yaw (rotation about z, counter-clockwise from x/East) of a {x, y, z, w} quaternion."""
    x, y, z, w = (float(q.get(k, 0.0)) for k in ("x", "y", "z", "w"))
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _odom_fields(msg: dict) -> tuple[float, float, float, float, float, float]:
    tw = msg["twist"]["twist"]
    po = msg["pose"]["pose"]
    return (float(tw["linear"]["x"]), float(tw["linear"]["y"]), float(tw["angular"]["z"]),
            float(po["position"]["x"]), float(po["position"]["y"]), yaw_from_quaternion(po["orientation"]))


class RosbridgePlant:
    """`Plant` over rosbridge (reset/step at Ts = 0.1 s on the odometry clock); see the module docstring.

    `obs.info` holds: odom (n, 7) [t, u, v, r, x, y, psi] of every sample received since the
    previous step (as HeronPlant), cmd_time (odometry time the command was issued at), command
    (the normalized (left, right) sent), stale (bool), stale_reason (str or None), connected (bool).
    psi is unwrapped (continuous), as in HeronPlant.
    """

    # It speaks heron_msgs/Drive through the Heron's Table 4.1, so it drives a Heron: the Heron's limits.
    limits = HERON_LIMITS

    def __init__(self, config: RosbridgeConfig | None = None, **overrides):
        if config is None:
            config = RosbridgeConfig(**overrides)
        elif overrides:
            from dataclasses import replace

            config = replace(config, **overrides)
        self.config = config
        self.ts = float(config.ts)
        self._cv = threading.Condition()
        self._ros = None
        self._topics: dict = {}
        self._reset_buffers()

    # ------------------------------------------------------------------ connection
    def connect(self) -> None:
        """Open the WebSocket and subscribe; raises RuntimeError when rosbridge does not answer."""
        if self._ros is not None:
            return
        try:
            import roslibpy
        except ModuleNotFoundError as exc:
            raise RuntimeError(f"{INSTALL_HINT} ({exc})") from None
        cfg = self.config
        if _CLOSED_SEND_FILTER not in logging.getLogger("twisted").filters:
            logging.getLogger("twisted").addFilter(_CLOSED_SEND_FILTER)
        ros = roslibpy.Ros(host=cfg.host, port=cfg.port, transport=cfg.transport)
        ros.factory.maxDelay = float(cfg.reconnect_max_delay)
        ros.factory.initialDelay = min(0.5, float(cfg.reconnect_max_delay))
        try:
            ros.run(timeout=cfg.connect_timeout)
        except Exception as exc:
            try:
                ros.factory.stopTrying() if hasattr(ros.factory, "stopTrying") else None
            except Exception:
                pass
            raise RuntimeError(f"no rosbridge at ws://{cfg.host}:{cfg.port} within {cfg.connect_timeout:g} s "
                               f"({type(exc).__name__}); start it with `roslaunch rosbridge_server "
                               f"rosbridge_websocket.launch` or `usv-nmpc serve-sim`") from None
        self._ros = ros
        ros.on("close", self._on_close)
        ros.on("ready", self._on_ready)
        t_odom = roslibpy.Topic(ros, cfg.odom_topic, cfg.odom_type, queue_length=10)
        t_odom.subscribe(self._on_odom)
        self._topics["odom"] = t_odom
        if cfg.pose_topic and cfg.pose_topic != cfg.odom_topic:
            t_pose = roslibpy.Topic(ros, cfg.pose_topic, cfg.pose_type, queue_length=10)
            t_pose.subscribe(self._on_pose)
            self._topics["pose"] = t_pose
        if cfg.ground_truth_topic:
            t_gt = roslibpy.Topic(ros, cfg.ground_truth_topic, cfg.ground_truth_type, queue_length=10)
            t_gt.subscribe(self._on_truth)
            self._topics["truth"] = t_gt
        self._cmd = roslibpy.Topic(ros, cfg.cmd_topic, cfg.cmd_type, queue_size=1)
        self._cmd.advertise()
        self._Message = roslibpy.Message
        with self._cv:
            self._connected = True

    def close(self) -> None:
        """Send zero thrust and close the connection (the reactor thread stays for later plants)."""
        ros, self._ros = self._ros, None
        if ros is None:
            return
        try:
            if ros.is_connected:
                self._publish(0.0, 0.0, ros=ros)
                time.sleep(0.05)
            for topic in self._topics.values():
                topic.unsubscribe()
            self._cmd.unadvertise()
            ros.factory.stopTrying() if hasattr(ros.factory, "stopTrying") else None
            ros.close(timeout=2.0)
        except Exception as exc:  # closing a dead link: nothing left to do
            LOG.debug("closing rosbridge connection: %s", exc)
        self._topics = {}
        with self._cv:
            self._connected = False

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    @property
    def connected(self) -> bool:
        return self._ros is not None and bool(self._ros.is_connected) and self._connected

    # ------------------------------------------------------------------ protocol
    def reset(self) -> Observation:
        """Connect, command zero thrust, wait for the first odometry (and pose) and return it.

        A real boat cannot be put back; reset() starts observing it where it is.
        """
        self.connect()
        with self._cv:
            self._last_obs = None
            self._stale = False
            self._warned = False
            self._pending.clear()
        self._publish(0.0, 0.0)  # after the clear: a lockstep simulator answers this command only
        deadline = time.monotonic() + self.config.connect_timeout
        with self._cv:
            while not self._has_first_sample():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RuntimeError(self._no_data_message())
                self._cv.wait(min(left, 0.1))
            rows = list(self._pending)
            self._pending.clear()
        obs = self._make_obs(rows, cmd_time=None, command=None, stale=False, reason=None)
        self._last_obs = obs
        return obs

    def command(self, thrust: np.ndarray) -> tuple[float, float]:
        """(F_left, F_right) [N] -> the normalized (left, right) of cmd_type: the Heron's Table 4.1 inverted.
        Another boat behind rosbridge: subclass, set `limits` and override this with its own thrust map."""
        c = np.clip(thrust_to_command(thrust), -1.0, 1.0)
        return float(c[0]), float(c[1])

    def step(self, tau) -> Observation:
        """Publish (F_left, F_right) [N] and return the odometry sample Ts later on the odometry clock."""
        lim = self.limits if isinstance(self.limits, PlantLimits) else HERON_LIMITS
        arr = check_thrust(tau, lim.tau_min, lim.tau_max)
        if self._last_obs is None:
            raise RuntimeError("call reset() before step()")
        cfg = self.config
        with self._cv:
            fresh = self._fresh_locked()
            # A command computed from a stale observation is never sent: zero thrust instead.
            use_zero = self._stale or not fresh
            t_ref = self._last_obs.t if not self._stale else (self._newest_t if fresh else None)
        if use_zero:
            cmd = (0.0, 0.0)
        else:
            cmd = self.command(arr)
        self._publish(*cmd)
        timeout = cfg.step_timeout if cfg.step_timeout is not None else cfg.stale_after
        start = time.monotonic()
        # While stale (or disconnected) a step lasts one Ts of wall time, so a loop does not spin.
        deadline = start + (self.ts if use_zero else timeout)
        reason = None
        with self._cv:
            while True:
                if self._time_jump:
                    reason = "odometry time stamps went backwards"
                    self._time_jump = False
                    break
                if self._pending and (t_ref is None or self._newest_t >= t_ref + self.ts - cfg.stamp_tolerance):
                    break
                now = time.monotonic()
                link_up = self._connected and self._ros is not None and bool(self._ros.is_connected)
                if not link_up and now >= min(deadline, start + self.ts):
                    reason = "rosbridge connection lost"
                    break
                if now >= deadline:
                    reason = (f"no odometry on {cfg.odom_topic} for more than {cfg.stale_after:g} s"
                              if not self._fresh_locked() else f"no odometry Ts after the command within {timeout:g} s")
                    break
                self._cv.wait(min(deadline - now, 0.02))
            rows = list(self._pending)
            self._pending.clear()
        if reason is not None:
            return self._go_stale(reason, t_ref)
        if self._stale:
            LOG.info("rosbridge plant: odometry is back on %s (t = %.2f s); control resumes",
                     cfg.odom_topic, rows[-1][0])
        self._stale = False
        self._warned = False
        obs = self._make_obs(rows, cmd_time=t_ref, command=np.array(cmd), stale=False, reason=None)
        self._last_obs = obs
        return obs

    # ------------------------------------------------------------------ internals
    def _reset_buffers(self) -> None:
        self._pending: deque = deque(maxlen=1000)  # (t, u, v, r, x, y, psi) since the last step
        self._newest_t: float | None = None
        self._newest_wall = -math.inf
        self._pose: tuple[float, float, float] | None = None
        self._psi_prev: float | None = None
        self._truth: dict = {}  # stamp (rounded) -> (u, v, r, x, y, psi)
        self._truth_psi: float | None = None
        self._time_jump = False
        self._connected = False
        self._stale = False
        self._warned = False
        self._last_obs: Observation | None = None

    def _has_first_sample(self) -> bool:
        return self._newest_t is not None and bool(self._pending)

    def _no_data_message(self) -> str:
        cfg = self.config
        what = f"{cfg.odom_topic} ({cfg.odom_type})"
        if cfg.pose_topic and cfg.pose_topic != cfg.odom_topic and self._pose is None:
            what += f" and {cfg.pose_topic} ({cfg.pose_type})"
        return (f"connected to ws://{cfg.host}:{cfg.port} but no message on {what} within "
                f"{cfg.connect_timeout:g} s; check the topic names (RosbridgeConfig) and that the simulator runs")

    def _fresh_locked(self) -> bool:
        return (self._connected and self._ros is not None and bool(self._ros.is_connected)
                and time.monotonic() - self._newest_wall <= self.config.stale_after)

    def _publish(self, left: float, right: float, ros=None) -> None:
        ros = ros or self._ros
        # roslibpy queues messages while disconnected and flushes them on reconnection: a burst of
        # old commands. Only send over a live connection.
        if ros is None or not ros.is_connected:
            return
        self._cmd.publish(self._Message({"left": float(left), "right": float(right)}))

    def _go_stale(self, reason: str, t_ref) -> Observation:
        if not self._warned:
            LOG.warning("rosbridge plant: %s; commanding zero thrust and flagging observations stale "
                        "until fresh odometry arrives", reason)
            self._warned = True
        self._stale = True
        self._publish(0.0, 0.0)
        last = self._last_obs
        info = dict(last.info)
        info.update(odom=np.empty((0, 7)), cmd_time=t_ref, command=np.zeros(2), stale=True,
                    stale_reason=reason, connected=self.connected)
        return Observation(t=last.t, nu=last.nu.copy(), eta=last.eta.copy(), true_nu=last.true_nu.copy(),
                           true_eta=last.true_eta.copy(), info=info)

    def _make_obs(self, rows, cmd_time, command, stale, reason) -> Observation:
        odom = np.array(rows, dtype=float).reshape(-1, 7)
        last = odom[-1]
        truth = self._truth.get(round(float(last[0]), 6))
        true_nu = np.array(truth[:3]) if truth else _NAN3.copy()
        true_eta = np.array(truth[3:]) if truth else _NAN3.copy()
        info = {"odom": odom, "cmd_time": cmd_time, "command": command, "stale": stale,
                "stale_reason": reason, "connected": self.connected}
        if truth:
            info["odom_true"] = np.array([[t, *self._truth[round(float(t), 6)]] if round(float(t), 6) in self._truth
                                          else [t, *([np.nan] * 6)] for t in odom[:, 0]])
        return Observation(t=float(last[0]), nu=last[1:4].copy(), eta=last[4:7].copy(), true_nu=true_nu,
                           true_eta=true_eta, info=info)

    # callbacks run in roslibpy's event-loop thread
    def _on_odom(self, msg: dict) -> None:
        try:
            t = stamp_seconds(msg.get("header"))
            if t == 0.0:  # no stamp: use the arrival time
                t = time.time()
            u, v, r, x, y, psi_o = _odom_fields(msg)
        except (KeyError, TypeError, ValueError) as exc:
            LOG.warning("rosbridge plant: malformed odometry on %s ignored (%s)", self.config.odom_topic, exc)
            return
        with self._cv:
            if self._newest_t is not None and t < self._newest_t - 1e-9:
                # Time went backwards (simulator restarted): restart the clock from this sample.
                self._time_jump = True
                self._pending.clear()
                self._psi_prev = None
            elif self._newest_t is not None and t <= self._newest_t + 1e-9:
                return  # repeated sample
            if self.config.pose_topic and self.config.pose_topic != self.config.odom_topic:
                if self._pose is None:
                    return  # no pose yet: wait for the pose source
                x, y, psi = self._pose
            else:
                psi = self._unwrap(psi_o)
            self._pending.append((t, u, v, r, x, y, psi))
            self._newest_t = t
            self._newest_wall = time.monotonic()
            self._cv.notify_all()

    def _on_pose(self, msg: dict) -> None:
        try:
            _, _, _, x, y, psi = _odom_fields(msg)
        except (KeyError, TypeError, ValueError):
            return
        with self._cv:
            self._pose = (x, y, self._unwrap(psi))

    def _on_truth(self, msg: dict) -> None:
        try:
            t = stamp_seconds(msg.get("header"))
            vals = _odom_fields(msg)
        except (KeyError, TypeError, ValueError):
            return
        with self._cv:
            prev = self._truth_psi
            psi = vals[5] if prev is None else prev + math.remainder(vals[5] - prev, 2 * math.pi)
            self._truth_psi = psi
            self._truth[round(t, 6)] = (*vals[:5], psi)
            if len(self._truth) > 400:  # keep the last ~20 s at 20 Hz
                for k in list(self._truth)[:100]:
                    del self._truth[k]

    def _unwrap(self, psi: float) -> float:
        if self._psi_prev is not None:
            psi = self._psi_prev + math.remainder(psi - self._psi_prev, 2 * math.pi)
        self._psi_prev = psi
        return psi

    def _on_close(self, _proto=None) -> None:
        with self._cv:
            self._connected = False
            self._cv.notify_all()

    def _on_ready(self, _proto=None) -> None:
        with self._cv:
            self._connected = True
            self._cv.notify_all()


__all__ = ["RosbridgeConfig", "RosbridgePlant", "parse_ws_url", "stamp_seconds", "yaw_from_quaternion"]
