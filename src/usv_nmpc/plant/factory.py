"""One place that turns a plant name on the command line into a `Plant`.

    make_plant("builtin", seed=0, noise_std=0.1)   -> HeronPlant (in-process simulation)
    make_plant("ws://127.0.0.1:9090")              -> RosbridgePlant (Gazebo, a real Heron, serve-sim)
"""
from __future__ import annotations

import dataclasses

PLANT_HELP = ("'builtin' (the in-process Heron simulation, default) or ws://HOST:PORT for a boat behind rosbridge "
              "(Gazebo + rosbridge_server, a real Heron, or `usv-nmpc serve-sim`)")

# HeronPlant settings that a remote boat cannot take from the client; they belong to the simulator.
_SIM_ONLY = ("noise_std", "latency", "disturbance", "params", "odom_phase", "initial_eta", "initial_nu")


def make_plant(spec: str = "builtin", **kw):
    """Build the plant named by `spec`; `kw` go to HeronPlant (builtin) or RosbridgeConfig (ws://).

    For ws:// the seed is ignored (a real boat has none) and simulator-only settings (noise_std,
    latency, disturbance, ...) are refused unless they are None / 0: set them on the simulator,
    e.g. `usv-nmpc serve-sim --noise-std 0.1`.
    """
    spec = (spec or "builtin").strip()
    if spec == "builtin":
        from .heron import HeronPlant

        return HeronPlant(**kw)
    if spec.startswith("ws://"):
        from .rosbridge import RosbridgeConfig, RosbridgePlant

        kw = dict(kw)
        kw.pop("seed", None)
        for name in _SIM_ONLY:
            val = kw.pop(name, None)
            if val is not None and not (isinstance(val, (int, float)) and val == 0):
                raise ValueError(f"{name}={val!r} cannot be applied to the remote plant {spec}; set it on the "
                                 f"simulator instead (e.g. `usv-nmpc serve-sim --noise-std 0.1 --latency 0.05`)")
        fields = {f.name for f in dataclasses.fields(RosbridgeConfig)}
        unknown = sorted(set(kw) - fields)
        if unknown:
            raise ValueError(f"unknown setting(s) {unknown} for a rosbridge plant; RosbridgeConfig has {sorted(fields)}")
        return RosbridgePlant(RosbridgeConfig.from_url(spec, **kw))
    if spec.startswith(("wss://", "http://", "https://")):
        raise ValueError(f"plant {spec!r}: only plain ws://HOST:PORT rosbridge addresses are supported")
    raise ValueError(f"unknown plant {spec!r}; expected {PLANT_HELP}")


__all__ = ["make_plant", "PLANT_HELP"]
