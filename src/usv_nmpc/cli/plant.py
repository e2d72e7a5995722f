"""`usv-nmpc serve-sim`: the built-in Heron behind a rosbridge WebSocket server."""
from __future__ import annotations

import logging

from .args import nonneg_float, port, positive_float, seed


def cmd_serve_sim(args) -> int:
    from ..plant.serve_sim import SimServerConfig, serve

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(message)s")
    cfg = SimServerConfig(host=args.host, port=args.port, latency=args.latency, latency_jitter=args.latency_jitter,
                          noise_std=args.noise_std, seed=args.seed, rate=args.rate, max_duration=args.max_duration,
                          lockstep=args.lockstep)
    return serve(cfg)  # a busy port or an unbindable host: OSError naming it (plant/serve_sim.py)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve-sim", help="serve the built-in Heron over a rosbridge WebSocket (as Gazebo + rosbridge_server)",
        description="Run the built-in Heron plant in real time behind a rosbridge v2 WebSocket server with the "
                    "Heron simulator's topics: publishes /odometry/base and /odometry/filtered (nav_msgs/Odometry, "
                    "20 Hz) and /usv_nmpc/ground_truth, subscribes /cmd_drive (heron_msgs/Drive). Connect a "
                    "controller with `--plant ws://HOST:PORT`.")
    p.add_argument("--port", type=port, default=9090,
                   help="TCP port (default 9090, rosbridge's; 0 = a free one, printed)")
    p.add_argument("--host", default="127.0.0.1", help="interface to listen on (default 127.0.0.1, loopback only)")
    p.add_argument("--latency", type=nonneg_float, default=None,
                   help="actuation latency of the plant [s] (default: the plant's, 0.05 s)")
    p.add_argument("--latency-jitter", type=nonneg_float, default=0.0, help="std of the latency jitter [s] (default 0)")
    p.add_argument("--noise-std", type=nonneg_float, default=0.0,
                   help="std of Gaussian odometry noise on u, v, r (default 0; thesis 4.5.3 uses 0.1)")
    p.add_argument("--seed", type=seed, default=0, help="seed of noise and jitter (default 0)")
    p.add_argument("--rate", type=positive_float, default=1.0,
                   help="simulation speed relative to the wall clock (default 1 = real time)")
    p.add_argument("--lockstep", action="store_true",
                   help="advance the simulation by one control period (0.1 s) per /cmd_drive message instead of "
                        "with the wall clock: a controller's computing time and the machine's load never change "
                        "its run (--rate is then unused)")
    p.add_argument("--max-duration", type=positive_float, default=None, metavar="S",
                   help="stop after S seconds of simulation time (default: run until interrupted)")
    p.add_argument("-v", "--verbose", action="store_true", help="log connections and protocol errors")
    p.set_defaults(func=cmd_serve_sim)
