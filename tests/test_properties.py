"""Property-based tests (hypothesis): whatever a user or a client sends, the dataset
reader, the mission loader, serve-sim's rosbridge handler and check_thrust either work or say
what is wrong with one of our errors; they never raise anything else.

Bounded and reproducible: a fixed number of examples per property, derandomized (same examples
on every run), no example database on disk.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from usv_nmpc.config import DATASET_COLUMNS, THRUST_MAX, THRUST_MIN, TS  # noqa: E402
from usv_nmpc.control.missions import Mission, load_mission, mission_from_dict  # noqa: E402
from usv_nmpc.data.dataset import DatasetError, read_dataset, sidecar_path  # noqa: E402
from usv_nmpc.plant.base import check_thrust  # noqa: E402

# Same examples on every run, nothing written to .hypothesis/, no timing flakiness on a loaded machine.
PROFILE = settings(derandomize=True, database=None, deadline=None, print_blob=True,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
BOUNDED = settings(PROFILE, max_examples=150)


# ------------------------------------------------------------------------------------ JSON values

FLOATS = st.floats(allow_nan=True, allow_infinity=True)
NUMBERS = st.one_of(st.integers(min_value=-10**400, max_value=10**400), FLOATS,
                    st.floats(min_value=-100, max_value=100))
SCALARS = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=12))
JSON = st.recursive(SCALARS, lambda inner: st.one_of(st.lists(inner, max_size=6),
                                                     st.dictionaries(st.text(max_size=8), inner, max_size=6)),
                    max_leaves=25)


# ------------------------------------------------------------------------------------ dataset reader

@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("properties")


def _number_text(draw, column: str, k: int, noise: float) -> str:
    """A cell: a plausible value (so that some files load), or with probability `noise` anything."""
    if draw(st.floats(0, 1)) >= noise:
        if column == "t":
            return repr(round(k * TS, 9))
        lo, hi = (THRUST_MIN, THRUST_MAX) if column.startswith("F_") else (-3.0, 3.0)
        return repr(draw(st.floats(min_value=lo, max_value=hi)))
    kind = draw(st.sampled_from(["float", "special", "text", "empty"]))
    if kind == "float":
        return repr(draw(FLOATS))
    if kind == "special":
        return draw(st.sampled_from(["nan", "NaN", "inf", "-inf", "Infinity", "1e400", " 1.5 ", "1_0", "0x10",
                                     "1,5", "+3", "-0", "5e-324", "1.0.0", "\x00", "١"]))
    if kind == "text":
        return draw(st.text(max_size=6))
    return ""


@st.composite
def csv_files(draw) -> bytes:
    columns = list(DATASET_COLUMNS)
    shape = draw(st.sampled_from(["valid", "valid", "valid", "shuffled", "dropped", "extra", "random"]))
    if shape == "shuffled":
        columns = draw(st.permutations(columns))
    elif shape == "dropped":
        columns.pop(draw(st.integers(0, len(columns) - 1)))
    elif shape == "extra":
        columns.insert(draw(st.integers(0, len(columns))), draw(st.text(max_size=5)))
    elif shape == "random":
        columns = draw(st.lists(st.one_of(st.sampled_from(DATASET_COLUMNS), st.text(max_size=4)), max_size=12))
    noise = draw(st.sampled_from([0.0, 0.0, 0.0, 0.02, 0.2]))  # share of bad cells
    lines = [",".join(columns)]
    for k in range(draw(st.integers(0, 12))):
        cells = [_number_text(draw, c, k, noise) for c in columns]
        if draw(st.floats(0, 1)) < noise:  # a truncated or overlong row
            cells = cells[:draw(st.integers(0, len(cells)))] + draw(st.lists(st.just("0"), max_size=2))
        lines.append(",".join(cells))
    if draw(st.integers(0, 9)) == 0:
        lines.insert(draw(st.integers(0, len(lines))), "")  # a blank line somewhere
    eol = draw(st.sampled_from(["\n", "\r\n", "\r"]))
    text = eol.join(lines) + (eol if draw(st.booleans()) else "")
    encoding = draw(st.sampled_from(["utf-8"] * 5 + ["utf-8-sig", "utf-16", "latin-1"]))
    try:
        data = text.encode(encoding)
    except UnicodeEncodeError:
        data = text.encode("utf-8")
    if draw(st.integers(0, 9)) == 0:  # cut anywhere, even inside a multi-byte character
        data = data[:draw(st.integers(0, len(data)))]
    if draw(st.integers(0, 19)) == 0:
        data = draw(st.binary(max_size=64))
    return data


@BOUNDED
@given(data=csv_files(), sidecar=st.one_of(st.none(), JSON.map(json.dumps), st.text(max_size=20)))
@example(data=b"t,F_left,F_right,u,v,r,x,y,psi\n0,1,2,0,0,0,0,0,0\n", sidecar="[" * 100000)
@example(data=b"t,F_left,F_right,u,v,r,x,y,psi\n0,1,2,0,0,0,0,0,0\n", sidecar="[1, 2]")  # not an object
def test_dataset_reader_loads_or_raises_a_dataset_error(scratch, data, sidecar):
    path = scratch / "fuzz.csv"
    path.write_bytes(data)
    side = sidecar_path(path)
    if sidecar is None:
        side.unlink(missing_ok=True)
    else:
        side.write_text(sidecar)
    try:
        ds = read_dataset(path)
    except DatasetError as exc:
        text = str(exc)
        assert str(path) in text or str(side) in text  # the message names the file
        assert "\n" not in text  # one line
        return
    n = len(ds)
    assert n >= 1 and ds.tau.shape == (n, 2) and ds.nu.shape == (n, 3) and ds.eta.shape == (n, 3)
    assert np.all(np.isfinite(ds.table()))
    assert np.allclose(np.diff(ds.t), TS, atol=1e-6)
    assert isinstance(ds.meta, dict)


def test_dataset_reader_fuzz_reaches_the_loading_branch(scratch):
    """The generator above is not all garbage: a file it can make (valid header, good rows) loads."""
    rows = [",".join(DATASET_COLUMNS)] + [",".join([repr(round(k * TS, 9))] + ["1.0"] * 8) for k in range(5)]
    path = scratch / "plain.csv"
    path.write_bytes("\r\n".join(rows).encode("utf-8-sig"))
    assert len(read_dataset(path)) == 5


# ------------------------------------------------------------------------------------ missions

# Mostly plausible values, so that many examples get past the first check and into the builder.
def _mostly(good, bad=NUMBERS):
    return st.one_of(*[good] * 7, bad)


COORD = st.floats(-50, 50)
POS = _mostly(st.floats(0.01, 100))
ANGLE = _mostly(st.floats(-720, 720))
POINT = _mostly(st.lists(COORD, min_size=2, max_size=2),
                st.one_of(st.lists(NUMBERS, min_size=2, max_size=2), JSON))
SEGMENT = _mostly(
    st.one_of(st.fixed_dictionaries({"type": st.just("line"), "from": POINT, "to": POINT}),
              st.fixed_dictionaries({"type": st.just("arc"), "center": POINT, "radius": POS, "start_deg": ANGLE,
                                     "sweep_deg": ANGLE})),
    JSON)
WEIGHT_LIST = {n: _mostly(st.lists(st.floats(0, 1e4), min_size=k, max_size=k),
                          st.one_of(st.lists(NUMBERS, min_size=k, max_size=k), JSON))
               for n, k in (("Q", 7), ("R", 2), ("Qf", 7))}
WEIGHTS = _mostly(st.fixed_dictionaries({}, optional=WEIGHT_LIST), JSON)
COMMON = {"name": _mostly(st.text(max_size=8), JSON), "u_ref": POS, "time_limit_s": POS, "stuck_time_s": POS,
          "weights": WEIGHTS,
          "start": _mostly(st.fixed_dictionaries({}, optional={"x": COORD, "y": COORD, "psi_deg": ANGLE}), JSON)}
WAYPOINT_MISSIONS = st.fixed_dictionaries(
    {"type": st.just("waypoints"), "waypoints": _mostly(st.lists(POINT, min_size=1, max_size=5), JSON)},
    optional={**COMMON, "acceptance_radius": POS})
PATH_MISSIONS = st.one_of(*(st.fixed_dictionaries(
    {"type": st.just("path"), geometry: _mostly(st.lists(element, min_size=1, max_size=5), JSON)},
    optional={**COMMON, "lookahead": _mostly(st.floats(0, 5))}) for geometry, element in (("segments", SEGMENT),
                                                                                          ("polyline", POINT))))
MISSIONS = st.one_of(WAYPOINT_MISSIONS, WAYPOINT_MISSIONS, PATH_MISSIONS, PATH_MISSIONS, JSON,
                     st.dictionaries(st.sampled_from(["type", "waypoints", "segments", "polyline", "u_ref", "junk"]),
                                     JSON, max_size=4))


# Only plausible values: the missions a user means to write (a track may still be broken: gaps, zero length).
GOOD_POINT = st.lists(COORD, min_size=2, max_size=2)
GOOD_COMMON = {"u_ref": st.floats(0.01, 10), "time_limit_s": st.floats(1, 1e4),
               "start": st.fixed_dictionaries({}, optional={"x": COORD, "y": COORD, "psi_deg": st.floats(-720, 720)})}
GOOD_MISSIONS = st.one_of(
    st.fixed_dictionaries({"type": st.just("waypoints"), "waypoints": st.lists(GOOD_POINT, min_size=1, max_size=5)},
                          optional={**GOOD_COMMON, "acceptance_radius": st.floats(0.01, 20)}),
    st.fixed_dictionaries({"type": st.just("path"), "polyline": st.lists(GOOD_POINT, min_size=1, max_size=6)},
                          optional={**GOOD_COMMON, "lookahead": st.floats(0, 5)}),
    st.fixed_dictionaries({"type": st.just("path"), "segments": st.lists(st.one_of(
        st.fixed_dictionaries({"type": st.just("line"), "from": GOOD_POINT, "to": GOOD_POINT}),
        st.fixed_dictionaries({"type": st.just("arc"), "center": GOOD_POINT, "radius": st.floats(0.01, 50),
                               "start_deg": st.floats(-360, 360), "sweep_deg": st.floats(-720, 720)})),
        min_size=1, max_size=3)}, optional=GOOD_COMMON))


def _assert_close(a, b):
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b)
        for k in a:
            _assert_close(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b)
        for x, y in zip(a, b):
            _assert_close(x, y)
    elif isinstance(a, float):
        assert math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)
    else:
        assert a == b


def _check_mission(d, where: str = "fuzz.json"):
    try:
        mission = mission_from_dict(d, where)
    except ValueError as exc:
        assert where in str(exc) and "\n" not in str(exc)
        return None
    assert isinstance(mission, Mission)
    lo, hi = mission.bounds()
    assert np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
    # What we accept we can write back and read again.
    again = mission_from_dict(json.loads(json.dumps(mission.to_json())), "again.json")
    _assert_close(again.to_json(), mission.to_json())  # degrees <-> radians may move the last digit
    return mission


@BOUNDED
@given(d=MISSIONS)
@example(d={"type": "waypoints", "waypoints": [[10**400, 0]]})  # found by hypothesis: OverflowError
@example(d={"type": "waypoints", "waypoints": [[0, 0]], "u_ref": 10**400})
@example(d={"type": "path", "segments": [{"type": "arc", "center": [0, 0], "radius": 1e300, "start_deg": 0,
                                          "sweep_deg": 90}]})  # a 1e300 m track: bounds() ran out of memory
def test_mission_from_dict_builds_or_raises_a_value_error(d):
    _check_mission(d)


@BOUNDED
@given(d=GOOD_MISSIONS)
def test_plausible_missions_build_round_trip_or_raise_a_value_error(d):
    mission = _check_mission(d)
    if mission is not None:
        tracker = mission.tracker(TS, 20)
        eta = np.array([0.0, 0.0, 0.0])
        tracker.update(0.0, eta)
        ref = tracker.reference(eta)
        assert ref.shape == (21, 7) and np.all(np.isfinite(ref))


@settings(PROFILE, max_examples=60)
@given(text=st.one_of(JSON.map(json.dumps), st.text(max_size=40), st.binary(max_size=40).map(lambda b: b.hex())))
@example(text="[" * 100000)  # found: RecursionError out of json.loads (utils/io.read_json)
def test_load_mission_file_builds_or_raises_a_value_error(scratch, text):
    path = scratch / "mission.json"
    path.write_text(text)
    try:
        load_mission(path)
    except ValueError as exc:
        assert "mission.json" in str(exc)


# ------------------------------------------------------------------------------------ serve-sim handler

@pytest.fixture(scope="module")
def bridge():
    from usv_nmpc.plant.serve_sim import SimBridge, SimServerConfig

    sent = []
    sim = SimBridge(SimServerConfig(port=0), lambda client, msg: sent.append((client, msg)))
    return sim, sent


OPS = _mostly(st.sampled_from(["advertise", "subscribe", "publish", "unadvertise", "unsubscribe", "call_service",
                                "set_level", "status"]), st.one_of(st.sampled_from(["fragment", "png", ""]), JSON))
TOPICS = _mostly(st.sampled_from(["/cmd_drive", "/odometry/base", "/odometry/filtered", "/x"]), JSON)
DRIVE = _mostly(st.fixed_dictionaries({"left": _mostly(st.floats(-2, 2), JSON), "right": _mostly(st.floats(-2, 2),
                                                                                                   JSON)}), JSON)
MESSAGES = st.fixed_dictionaries(
    {"op": OPS},
    optional={"topic": TOPICS, "id": st.one_of(st.text(max_size=4), JSON),
              "type": _mostly(st.sampled_from(["heron_msgs/Drive", "nav_msgs/msg/Odometry"]), JSON),
              "msg": DRIVE, "service": _mostly(st.just("/rosapi/topics"), JSON)})
FRAMES = st.one_of(*[MESSAGES.map(json.dumps)] * 6, JSON.map(json.dumps), st.text(max_size=30),
                   st.binary(max_size=30), MESSAGES.map(lambda m: json.dumps(m).encode("utf-16")),
                   st.integers(1, 5000).map(lambda n: "[" * n))


@BOUNDED
@given(frames=st.lists(FRAMES, min_size=1, max_size=4), client=st.sampled_from(["a", "b"]))
# What hypothesis found (each raised out of the handler before the fix):
@example(frames=[json.dumps({"op": "publish", "topic": "/cmd_drive", "msg": {"left": 10**400, "right": 0}})],
         client="a")  # OverflowError
@example(frames=[json.dumps({"op": "subscribe", "topic": "/x", "id": [1]})], client="a")  # unhashable id
@example(frames=[json.dumps({"op": "advertise", "topic": "/odometry/base", "type": 5})], client="a")  # type 5
@example(frames=["[" * 100000], client="a")  # RecursionError in json.loads
def test_serve_sim_handler_never_raises_and_answers_in_json(bridge, frames, client):
    sim, sent = bridge
    sent.clear()
    for frame in frames:
        sim.handle(client, frame)  # must not raise
    for _, msg in sent:
        assert isinstance(msg, dict) and isinstance(msg.get("op"), str)
        json.dumps(msg)  # what goes back on the wire is serializable
        if msg["op"] == "status":
            assert msg["level"] == "error" and isinstance(msg["msg"], str) and "\n" not in msg["msg"]
    left, right = sim.command
    assert -1.0 <= left <= 1.0 and -1.0 <= right <= 1.0  # a held command is always a valid one
    sim.tick()  # and the simulation keeps running on it


# ------------------------------------------------------------------------------------ check_thrust

THRUSTS = st.one_of(
    st.lists(FLOATS, min_size=2, max_size=2),
    st.lists(st.floats(THRUST_MIN, THRUST_MAX), min_size=2, max_size=2),
    st.tuples(st.integers(-10**30, 10**30), st.integers(-40, 40)),
    st.lists(st.one_of(FLOATS, st.text(max_size=4), st.none(), st.booleans()), max_size=4),
    JSON,
    st.builds(lambda a, b: np.array([a, b]), FLOATS, FLOATS),
    st.builds(lambda a: np.full(a, 1.0), st.integers(0, 4)),
    st.complex_numbers(max_magnitude=10).map(lambda z: [z, z]),
)


@settings(PROFILE, max_examples=300)
@given(tau=THRUSTS)
@example(tau=[0j, 0j])  # found by hypothesis: TypeError from np.asarray before the fix
@example(tau=[10**400, 0])  # OverflowError
@example(tau={"F_left": 1.0})
def test_check_thrust_returns_a_valid_command_or_raises_a_value_error(tau):
    try:
        arr = check_thrust(tau)
    except ValueError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert arr.shape == (2,) and arr.dtype == float and np.all(np.isfinite(arr))
    assert np.all(arr >= THRUST_MIN - 1e-9) and np.all(arr <= THRUST_MAX + 1e-9)


@settings(PROFILE, max_examples=100)
@given(a=st.floats(THRUST_MIN, THRUST_MAX), b=st.floats(THRUST_MIN, THRUST_MAX),
       over=st.floats(1e-6, 1e6), right=st.booleans())
def test_check_thrust_keeps_commands_in_range_and_names_the_one_outside(a, b, over, right):
    assert check_thrust((a, b)).tolist() == [a, b]
    bad = (a, THRUST_MAX + over) if right else (THRUST_MIN - over, b)
    with pytest.raises(ValueError, match="F_right" if right else "F_left"):
        check_thrust(bad)
