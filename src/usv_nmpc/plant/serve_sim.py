"""`usv-nmpc serve-sim`: the built-in Heron behind a rosbridge v2 WebSocket server.

A controller can then run as a separate process against the simulated boat exactly as against
Gazebo + rosbridge_server: same topics, message types and JSON protocol (ops advertise,
unadvertise, publish, subscribe, unsubscribe; call_service answers /rosapi/topics and fails
other services cleanly). Built on autobahn + twisted, which roslibpy already brings
(`pip install usv-nmpc[ros]`).

Topics (Heron simulator names, thesis 4.1):
  /odometry/base      nav_msgs/Odometry, 20 Hz: pose in the world ENU frame ("odom"), twist in the
                      body FLU frame ("base_link") -- (u, v, r) in twist.linear.x/.y, angular.z
  /odometry/filtered  nav_msgs/Odometry, 20 Hz: world pose, twist in the world frame (thesis 4.1)
  /usv_nmpc/ground_truth  nav_msgs/Odometry, 20 Hz: noise-free state (body twist), serve-sim only
  /cmd_drive          heron_msgs/Drive {left, right} in [-1, 1], subscribed
Header stamps are simulation time (from 0 at start-up, as Gazebo's /clock), ROS 1 {secs, nsecs}.

Timing: the plant advances in ticks of 5 ms of simulation time, paced on the wall clock at
`rate` x real time (catching up after a late wake-up). A /cmd_drive message takes effect at the
next tick plus the plant's actuation latency (heron.md; default 0.05 s), so the total latency
seen by a remote controller is that plus the WebSocket and scheduling delays (about 1-10 ms on
loopback). The command is held until the next one; when the client that published it
disconnects, the command returns to zero (the boat stops instead of running away).
With rate > 1 the boat moves faster than real time; a controller paced on the odometry clock
(RosbridgePlant) follows as long as it computes within Ts / rate.

Lockstep (`lockstep=True`, `serve-sim --lockstep`): the wall clock plays no part; each /cmd_drive
message advances the simulation by one control period (`step`, 0.1 s) and publishes the odometry
of it. A controller paced on the odometry clock then runs the same whatever its computing time
or the machine's load (as Gazebo's lockstep mode); the command takes effect after the plant's
actuation latency as in the in-process plant.
"""
from __future__ import annotations

import json
import logging
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from .heron import HeronParams, HeronPlant
from .thrusters import command_to_thrust

LOG = logging.getLogger(__name__)
INSTALL_HINT = "serve-sim needs the 'ros' extra: pip install 'usv-nmpc[ros]' (autobahn, twisted via roslibpy)"
LOOPBACK = ("127.0.0.1", "localhost", "::1")


@dataclass
class SimServerConfig:
    """Settings of the simulated rosbridge server; topic defaults are the Heron simulator's (thesis 4.1)."""

    host: str = "127.0.0.1"  # loopback only unless asked otherwise
    port: int = 9090  # rosbridge_server's default port; 0 = any free port (printed at start-up)
    latency: float | None = None  # actuation latency [s]; None = the plant's (0.05 s, heron.md)
    latency_jitter: float = 0.0  # std of a Gaussian jitter on the latency [s] (heron.md)
    noise_std: float = 0.0  # odometry noise on (u, v, r) (thesis 4.5.3 uses 0.1)
    seed: int = 0  # seeds noise and jitter
    rate: float = 1.0  # simulation speed / wall-clock speed
    max_duration: float | None = None  # stop after this much simulation time [s]; None = run until killed
    lockstep: bool = False  # advance `step` of simulation per /cmd_drive message instead of with the wall clock
    step: float = 0.1  # [s] lockstep: simulation time per command, the control period Ts (thesis 4.2)
    tick: float = 0.005  # simulation tick [s]: command pick-up granularity; divides 1 / odom_rate
    odom_topic: str = "/odometry/base"
    filtered_topic: str = "/odometry/filtered"
    truth_topic: str | None = "/usv_nmpc/ground_truth"
    cmd_topic: str = "/cmd_drive"
    odom_frame: str = "odom"
    base_frame: str = "base_link"

    def __post_init__(self):
        if not isinstance(self.port, int) or not (0 <= self.port < 65536):
            raise ValueError(f"port must be an integer in 0..65535, got {self.port!r}")
        if not (math.isfinite(self.rate) and 0 < self.rate <= 100):
            raise ValueError(f"rate must be in (0, 100] (simulation speed / wall clock), got {self.rate}")
        per = 1.0 / HeronParams().odom_rate
        if not (0 < self.tick <= per) or abs(per / self.tick - round(per / self.tick)) > 1e-9:
            raise ValueError(f"tick must divide the odometry period {per:g} s, got {self.tick}")
        if self.max_duration is not None and not self.max_duration > 0:
            raise ValueError(f"max_duration must be > 0 s, got {self.max_duration}")
        if not (self.step > 0 and abs(self.step / self.tick - round(self.step / self.tick)) <= 1e-9):
            raise ValueError(f"step must be a positive multiple of the tick {self.tick:g} s, got {self.step}")


TOPIC_TYPES_ODOM = "nav_msgs/Odometry"
TOPIC_TYPE_DRIVE = "heron_msgs/Drive"


def _same_type(a: str, b: str) -> bool:
    """'nav_msgs/Odometry' == 'nav_msgs/msg/Odometry' (ROS 1 and ROS 2 spellings)."""
    return a.replace("/msg/", "/") == b.replace("/msg/", "/")


def odometry_message(t: float, seq: int, frame: str, child: str, pose, twist) -> dict:
    """A nav_msgs/Odometry as rosbridge JSON (ROS 1 field names): pose (x, y, psi), twist (vx, vy, wz)."""
    x, y, psi = (float(v) for v in pose)
    vx, vy, wz = (float(v) for v in twist)
    secs = int(math.floor(t))
    nsecs = int(round((t - secs) * 1e9))
    if nsecs >= 1_000_000_000:
        secs, nsecs = secs + 1, nsecs - 1_000_000_000
    zero36 = [0.0] * 36
    return {
        "header": {"seq": seq, "stamp": {"secs": secs, "nsecs": nsecs}, "frame_id": frame},
        "child_frame_id": child,
        "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0},
                          "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(psi / 2), "w": math.cos(psi / 2)}},
                 "covariance": zero36},
        "twist": {"twist": {"linear": {"x": vx, "y": vy, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": wz}},
                  "covariance": zero36},
    }


class SimBridge:
    """The rosbridge protocol state and the simulated boat; transport-independent (tested directly).

    Clients are any objects; `send(client, dict)` delivers a message to one of them.
    """

    def __init__(self, cfg: SimServerConfig, send):
        self.cfg = cfg
        self.send = send
        params = HeronParams(latency_jitter_std=cfg.latency_jitter)
        # The built-in plant stepped at the tick instead of Ts: same physics, finer command pick-up.
        tick_plant = type("TickHeronPlant", (HeronPlant,), {"ts": float(cfg.tick)})
        self.plant = tick_plant(seed=cfg.seed, noise_std=cfg.noise_std, params=params, latency=cfg.latency)
        self.plant.reset()
        self.types = {cfg.odom_topic: TOPIC_TYPES_ODOM, cfg.filtered_topic: TOPIC_TYPES_ODOM,
                      cfg.cmd_topic: TOPIC_TYPE_DRIVE}
        if cfg.truth_topic:
            self.types[cfg.truth_topic] = TOPIC_TYPES_ODOM
        self.subs: dict[str, dict] = {}  # topic -> {client: set(subscription ids)}
        self.pubs: dict[str, dict] = {}  # topic -> {client: set(advertise ids)}
        self.command = (0.0, 0.0)  # normalized (left, right) held by the thrusters
        self.command_owner = None
        self.seq = 0
        self.n_commands = 0
        self.after_step = None  # lockstep: called after each command's step (serve() stops at max_duration)

    # ------------------------------------------------------------------ protocol
    def drop(self, client) -> None:
        for table in (self.subs, self.pubs):
            for clients in table.values():
                clients.pop(client, None)
        if client is self.command_owner:
            self.command = (0.0, 0.0)
            self.command_owner = None
            LOG.info("serve-sim: the client commanding %s left; thrust back to zero", self.cfg.cmd_topic)

    def _status(self, client, msg: str, op_id=None, level: str = "error") -> None:
        out = {"op": "status", "level": level, "msg": msg}
        if op_id is not None:
            out["id"] = op_id
        LOG.info("serve-sim: %s", msg)
        self.send(client, out)

    def handle(self, client, text) -> None:
        try:
            msg = json.loads(text)
        except (ValueError, UnicodeDecodeError, RecursionError) as exc:  # RecursionError: nested too deep
            self._status(client, f"message is not JSON: {exc}")
            return
        if not isinstance(msg, dict) or not isinstance(msg.get("op"), str):
            self._status(client, "message has no 'op' field")
            return
        op, op_id, topic = msg["op"], msg.get("id"), msg.get("topic")
        if op_id is not None and (isinstance(op_id, bool) or not isinstance(op_id, (str, int, float))):
            self._status(client, f"{op}: 'id' must be a string, got {type(op_id).__name__}")
            return
        if op in ("advertise", "subscribe", "publish", "unadvertise", "unsubscribe") and not isinstance(topic, str):
            self._status(client, f"{op}: missing 'topic'", op_id)
            return
        if op in ("advertise", "subscribe"):
            typ = msg.get("type")
            if typ is not None and not isinstance(typ, str):
                self._status(client, f"{op} {topic}: 'type' must be a string such as {TOPIC_TYPE_DRIVE}", op_id)
                return
            known = self.types.get(topic)
            if typ and known and not _same_type(typ, known):
                self._status(client, f"{op} {topic}: type {typ} does not match the topic's type {known}", op_id)
                return
            if typ and not known:
                self.types[topic] = typ
            table = self.subs if op == "subscribe" else self.pubs
            table.setdefault(topic, {}).setdefault(client, set()).add(op_id)
        elif op in ("unadvertise", "unsubscribe"):
            table = self.subs if op == "unsubscribe" else self.pubs
            ids = table.get(topic, {}).get(client)
            if ids is not None:
                ids.discard(op_id)
                if not ids or op_id is None:
                    table[topic].pop(client, None)
        elif op == "publish":
            body = msg.get("msg")
            if not isinstance(body, dict):
                self._status(client, f"publish {topic}: 'msg' must be an object", op_id)
                return
            if topic == self.cfg.cmd_topic:
                try:
                    left, right = float(body["left"]), float(body["right"])
                except (KeyError, TypeError, ValueError, OverflowError):
                    self._status(client, f"publish {topic}: heron_msgs/Drive needs numbers 'left' and 'right', "
                                         f"got {body!r}", op_id)
                    return
                if not (math.isfinite(left) and math.isfinite(right)):
                    self._status(client, f"publish {topic}: left/right must be finite, got {body!r}", op_id)
                    return
                self.command = (min(1.0, max(-1.0, left)), min(1.0, max(-1.0, right)))  # clamp as the plugin
                self.command_owner = client
                self.n_commands += 1
                if self.cfg.lockstep:
                    self.publish(topic, body, exclude=client)
                    self.advance(self.cfg.step)
                    return
            self.publish(topic, body, exclude=client)
        elif op == "call_service":
            service = msg.get("service")
            out = {"op": "service_response", "service": service, "id": op_id}
            if service == "/rosapi/topics":
                names = sorted(self.types)
                out.update(result=True, values={"topics": names, "types": [self.types[n] for n in names]})
            else:
                out.update(result=False, values=f"serve-sim provides no service {service}")
            self.send(client, out)
        elif op in ("set_level", "status"):
            pass
        else:
            self._status(client, f"unsupported op {op!r}", op_id)

    def publish(self, topic: str, body: dict, exclude=None) -> None:
        clients = self.subs.get(topic)
        if not clients:
            return
        out = {"op": "publish", "topic": topic, "msg": body}
        for client in list(clients):
            if client is not exclude:
                self.send(client, out)

    # ------------------------------------------------------------------ simulation
    @property
    def t(self) -> float:
        return self.plant.t

    def advance(self, seconds: float) -> None:
        """Lockstep: `seconds` of simulation (whole ticks) with the held command, then after_step()."""
        for _ in range(int(round(seconds / self.cfg.tick))):
            self.tick()
        if self.after_step is not None:
            self.after_step()

    def tick(self) -> None:
        """Advance one tick with the held command; publish the odometry samples that fell in it."""
        thrust = command_to_thrust(np.asarray(self.command))  # Table 4.1 (the plant maps it back)
        obs = self.plant.step((float(thrust[0]), float(thrust[1])))
        odom, odom_true = obs.info["odom"], obs.info["odom_true"]
        cfg = self.cfg
        for row, true_row in zip(odom, odom_true):
            t, u, v, r, x, y, psi = (float(a) for a in row)
            self.seq += 1
            c, s = math.cos(psi), math.sin(psi)
            if cfg.truth_topic and cfg.truth_topic in self.subs:
                tt = true_row
                self.publish(cfg.truth_topic, odometry_message(t, self.seq, cfg.odom_frame, cfg.base_frame,
                                                               tt[4:7], tt[1:4]))
            self.publish(cfg.odom_topic, odometry_message(t, self.seq, cfg.odom_frame, cfg.base_frame,
                                                          (x, y, psi), (u, v, r)))
            self.publish(cfg.filtered_topic, odometry_message(t, self.seq, cfg.odom_frame, cfg.odom_frame,
                                                              (x, y, psi), (c * u - s * v, s * u + c * v, r)))


def _listen(reactor, cfg: SimServerConfig, factory):
    """reactor.listenTCP, with a busy port or an unbindable host as one OSError naming them."""
    import errno

    from twisted.internet.error import CannotListenError

    try:
        return reactor.listenTCP(cfg.port, factory, interface=cfg.host)
    except CannotListenError as exc:
        err = getattr(exc.socketError, "errno", None)
        if err == errno.EADDRINUSE:
            why = (f"port {cfg.port} is already in use (another rosbridge or serve-sim?); pass --port with a free "
                   f"one, or --port 0 for any")
        elif err in (errno.EACCES, errno.EPERM):
            why = f"permission denied for port {cfg.port} (ports below 1024 need privileges)"
        else:
            why = f"cannot listen on host {cfg.host!r}: {exc.socketError} (pass --host with a local address)"
        raise OSError(err or errno.EADDRNOTAVAIL, f"serve-sim: {why}") from None


def serve(cfg: SimServerConfig, announce=print) -> int:
    """Run the server until killed (or `max_duration` of simulation time); blocking."""
    try:
        from autobahn.twisted.websocket import WebSocketServerFactory, WebSocketServerProtocol
        from twisted.internet import reactor
    except ModuleNotFoundError as exc:
        raise RuntimeError(f"{INSTALL_HINT} ({exc})") from None

    def send(client, message: dict) -> None:
        client.sendMessage(json.dumps(message).encode("utf-8"), isBinary=False)

    bridge = SimBridge(cfg, send)

    class BridgeProtocol(WebSocketServerProtocol):
        def onOpen(self):
            LOG.info("serve-sim: client %s connected", self.peer)

        def onMessage(self, payload, isBinary):
            if isBinary:
                bridge._status(self, "binary messages are not supported")
                return
            try:
                bridge.handle(self, payload.decode("utf-8"))
            except Exception:  # never let one bad message stop the boat
                LOG.exception("serve-sim: error handling a message")

        def onClose(self, wasClean, code, reason):
            LOG.info("serve-sim: client %s disconnected", self.peer)
            bridge.drop(self)

    factory = WebSocketServerFactory()
    factory.protocol = BridgeProtocol
    listener = _listen(reactor, cfg, factory)
    if cfg.host not in LOOPBACK:  # said once it listens (a host that cannot be bound is just the error)
        LOG.warning("serve-sim: listening on %s, not loopback: anyone who reaches it can drive the boat", cfg.host)
    port = listener.getHost().port

    wall0 = time.monotonic()
    state = {"lag_warned": False}

    def advance():
        nonlocal wall0
        now = time.monotonic()
        target = (now - wall0) * cfg.rate
        n = 0
        while bridge.t + 0.5 * cfg.tick <= target:
            bridge.tick()
            n += 1
            if n >= 200:  # more than 1 s of simulation behind: re-anchor instead of racing
                wall0 = now - bridge.t / cfg.rate
                if not state["lag_warned"]:
                    LOG.warning("serve-sim: cannot keep up with rate %g; simulation time slips", cfg.rate)
                    state["lag_warned"] = True
                break
        if cfg.max_duration is not None and bridge.t >= cfg.max_duration - 1e-9:
            LOG.info("serve-sim: reached max duration %.1f s", cfg.max_duration)
            reactor.stop()
            return
        next_wall = wall0 + (bridge.t + cfg.tick) / cfg.rate
        reactor.callLater(max(0.0, next_wall - time.monotonic()), advance)

    def done_stepping():
        if cfg.max_duration is not None and bridge.t >= cfg.max_duration - 1e-9:
            LOG.info("serve-sim: reached max duration %.1f s", cfg.max_duration)
            reactor.stop()

    def start():
        nonlocal wall0
        wall0 = time.monotonic()
        pace = f"lockstep, {cfg.step:g} s per command" if cfg.lockstep else f"rate {cfg.rate:g}x"
        announce(f"serve-sim listening on ws://{cfg.host}:{port} ({pace}, latency "
                 f"{bridge.plant.latency:g} s, noise {cfg.noise_std:g})")
        sys.stdout.flush()
        if cfg.lockstep:
            bridge.after_step = done_stepping
        else:
            advance()

    reactor.callWhenRunning(start)
    reactor.run()
    return 0


__all__ = ["SimServerConfig", "SimBridge", "serve", "odometry_message"]
