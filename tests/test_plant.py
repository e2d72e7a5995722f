"""The built-in Heron plant: the facts of heron.md, the latency/lag chain and the interface."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from usv_nmpc.config import CMD_TABLE, THRUST_MAX, THRUST_MIN, THRUST_TABLE
from usv_nmpc.plant import (
    Disturbance,
    HeronParams,
    HeronPlant,
    Plant,
    command_to_thrust,
    thrust_to_command,
)

P = HeronParams()


def run(plant: HeronPlant, tau, steps: int):
    obs = None
    for _ in range(steps):
        obs = plant.step(tau)
    return obs


# ----------------------------------------------------------------------------- thrusters
def test_thrust_command_round_trip_exact_over_table_range():
    f = np.concatenate([np.linspace(THRUST_MIN, THRUST_MAX, 4001), THRUST_TABLE])
    c = thrust_to_command(f)
    assert np.all(np.diff(thrust_to_command(np.sort(f))) >= 0)  # monotonic
    assert np.all((c >= -1) & (c <= 1))
    np.testing.assert_allclose(command_to_thrust(c), f, rtol=0, atol=1e-9)
    np.testing.assert_allclose(thrust_to_command(THRUST_TABLE), CMD_TABLE, rtol=0, atol=1e-12)


def test_thruster_map_clamps_and_keeps_shape():
    assert command_to_thrust(1.7) == pytest.approx(33.6)
    assert command_to_thrust(-3.0) == pytest.approx(-19.88)
    assert thrust_to_command(50.0) == 1.0 and thrust_to_command(-50.0) == -1.0
    assert isinstance(command_to_thrust(0.3), float) and isinstance(thrust_to_command(5.0), float)
    assert command_to_thrust(np.zeros((4, 2))).shape == (4, 2)
    # Between knots: linear interpolation of Table 4.1 (0.5 is half-way between 0.4 and 0.6).
    assert command_to_thrust(0.5) == pytest.approx(0.5 * (9.52 + 21.28))


# ----------------------------------------------------------------------------- steady states
def _surge_steady(force_total: float) -> float:
    return brentq(lambda u: P.X_u * u + P.X_uu * abs(u) * u + force_total, -10, 10)


def _yaw_steady(moment: float) -> float:
    return brentq(lambda r: P.N_r * r + P.N_rr * abs(r) * r + moment, -10, 10)


@pytest.mark.parametrize(
    "tau, expected, which",
    [
        ((33.6, 33.6), 2.74, "u"),  # heron.md: full ahead u -> about 2.74 m/s
        ((-19.88, -19.88), -1.82, "u"),  # full astern u -> about -1.82 m/s
        ((33.6, -19.88), 1.50, "|r|"),  # full differential |r| -> about 1.50 rad/s
    ],
)
def test_steady_states_match_heron_md(tau, expected, which):
    fl, fr = tau
    # The equations of heron.md imply these numbers (straight-line surge / decoupled yaw).
    exact = _surge_steady(fl + fr) if which == "u" else abs(_yaw_steady(P.half_beam * (fr - fl)))
    assert exact == pytest.approx(expected, rel=0.02)
    obs = run(HeronPlant(), tau, 300)  # 30 s >> the ~1.7 s surge time constant
    sim = obs.true_nu[0] if which == "u" else abs(obs.true_nu[2])
    assert sim == pytest.approx(expected, rel=0.02)
    assert sim == pytest.approx(exact, rel=1e-6)


# ----------------------------------------------------------------------------- lag and latency
def test_rotor_lag_reaches_63_percent_after_one_time_constant():
    plant = HeronPlant(latency=0.0)
    obs = plant.step((THRUST_MAX, THRUST_MAX))  # command +1 from rest
    t = obs.info["odom"][:, 0]
    np.testing.assert_allclose(t, [0.05, 0.1])
    rotor = obs.info["rotor"][:, 0]
    assert rotor[0] == pytest.approx(1 - math.exp(-1), abs=1e-6)  # 63.2 % at tau = 0.05 s
    assert rotor[1] == pytest.approx(1 - math.exp(-2), abs=1e-6)
    np.testing.assert_allclose(plant.rotor_command, [rotor[1]] * 2)


def test_nothing_moves_before_default_latency():
    plant = HeronPlant()  # latency 0.05 s
    assert plant.latency == 0.05
    obs = plant.step((THRUST_MAX, THRUST_MAX))
    first, last = obs.info["odom_true"]
    assert first[0] == pytest.approx(0.05) and np.all(first[1:] == 0.0)
    assert obs.info["rotor"][0].tolist() == [0.0, 0.0]
    assert last[0] == pytest.approx(0.1) and last[1] > 0.0
    assert obs.info["rotor"][1, 0] == pytest.approx(1 - math.exp(-1), abs=1e-6)
    assert obs.info["cmd_time"] == 0.0 and obs.info["cmd_effective_time"] == pytest.approx(0.05)


def test_latency_with_odometry_phase_shows_samples_before_and_after():
    plant = HeronPlant(latency=0.07, odom_phase=0.02)
    obs1 = plant.step((20.0, 20.0))
    np.testing.assert_allclose(obs1.info["odom"][:, 0], [0.02, 0.07])
    assert np.all(obs1.info["odom_true"][:, 1:] == 0.0)  # 0.07 s is exactly the switch: still at rest
    assert obs1.t == pytest.approx(0.07)
    obs2 = plant.step((20.0, 20.0))
    np.testing.assert_allclose(obs2.info["odom"][:, 0], [0.12, 0.17])
    assert np.all(obs2.info["odom_true"][:, 1] > 0.0)


def test_latency_longer_than_a_sample_time_queues_commands():
    plant = HeronPlant(latency=0.25)
    rows = np.concatenate([plant.step((30.0, 30.0)).info["odom_true"] for _ in range(4)])
    moving = rows[:, 1] > 0
    np.testing.assert_array_equal(moving, rows[:, 0] > 0.25 + 1e-9)


def test_latency_off_the_substep_grid_is_handled_exactly():
    tau = (25.0, 10.0)
    coarse = HeronPlant(latency=0.0123)
    fine = HeronPlant(latency=0.0123, params=HeronParams(substep=0.0005))
    for _ in range(10):
        a, b = coarse.step(tau), fine.step(tau)
    np.testing.assert_allclose(a.true_nu, b.true_nu, atol=1e-8)
    np.testing.assert_allclose(a.true_eta, b.true_eta, atol=1e-8)
    # First step: rotor follows 1 - exp(-(0.1 - 0.0123) / tau) of the command exactly.
    p = HeronPlant(latency=0.0123)
    p.step(tau)
    cmd = thrust_to_command(np.array(tau))
    np.testing.assert_allclose(p.rotor_command, cmd * (1 - math.exp(-(0.1 - 0.0123) / 0.05)), atol=1e-6)


def test_latency_jitter_is_seeded_non_negative_and_keeps_order():
    def eff_times(seed):
        plant = HeronPlant(seed=seed, params=HeronParams(latency=0.05, latency_jitter_std=0.08))
        out = [(o.info["cmd_time"], o.info["cmd_effective_time"]) for o in (plant.step((5, 5)) for _ in range(200))]
        return np.array(out)

    a, b, c = eff_times(1), eff_times(1), eff_times(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(a[:, 1] >= a[:, 0] - 1e-12)  # never before it was issued
    assert np.all(np.diff(a[:, 1]) >= 0)  # never overtakes an earlier command
    assert np.std(a[:, 1] - a[:, 0]) > 0.01  # the jitter is really there


# ----------------------------------------------------------------------------- kinematics and signs
def test_rest_stays_at_rest():
    plant = HeronPlant()
    obs = run(plant, (0.0, 0.0), 50)
    assert np.all(obs.true_nu == 0.0) and np.all(obs.true_eta == 0.0)
    assert np.all(plant.rotor_command == 0.0)


def test_pure_surge_at_psi_90_deg_moves_along_plus_y():
    plant = HeronPlant(initial_eta=(0.0, 0.0, math.pi / 2))
    obs = run(plant, (15.0, 15.0), 50)
    x, y, psi = obs.true_eta
    assert y > 5.0 and abs(x) < 1e-9
    assert psi == pytest.approx(math.pi / 2, abs=1e-12)
    assert obs.true_nu[0] > 1.0 and obs.true_nu[1] == 0.0 and obs.true_nu[2] == 0.0


def test_more_thrust_on_the_left_turns_clockwise():
    obs = run(HeronPlant(), (20.0, 5.0), 20)
    assert obs.true_nu[2] < -0.1 and obs.true_eta[2] < 0.0
    obs = run(HeronPlant(), (5.0, 20.0), 20)
    assert obs.true_nu[2] > 0.1 and obs.true_eta[2] > 0.0


def test_yaw_is_reported_unwrapped():
    plant = HeronPlant()
    psis = np.array([plant.step((33.6, -19.88)).true_eta[2] for _ in range(200)])
    assert psis[-1] < -4 * math.pi  # spun around more than twice, no wrap
    assert np.max(np.abs(np.diff(psis))) < 0.2


def test_substep_convergence():
    rng = np.random.default_rng(0)
    taus = rng.uniform(THRUST_MIN, THRUST_MAX, size=(50, 2))
    a, b = HeronPlant(), HeronPlant(params=HeronParams(substep=0.001))
    for tau in taus:
        oa, ob = a.step(tau), b.step(tau)
    np.testing.assert_allclose(oa.true_nu, ob.true_nu, atol=1e-6)
    np.testing.assert_allclose(oa.true_eta, ob.true_eta, atol=1e-6)


# ----------------------------------------------------------------------------- interface
def test_protocol_sample_time_and_reset():
    plant = HeronPlant(noise_std=0.1, seed=3, initial_nu=(0.5, 0.0, 0.1), initial_eta=(1.0, 2.0, 0.3))
    assert isinstance(plant, Plant) and plant.ts == 0.1
    o0 = plant.reset()
    assert o0.t == 0.0 and o0.info["odom"].shape == (1, 7)
    np.testing.assert_array_equal(o0.true_nu, [0.5, 0.0, 0.1])
    np.testing.assert_array_equal(o0.true_eta, [1.0, 2.0, 0.3])
    first = [plant.step((10.0, -3.0)) for _ in range(5)]
    assert plant.t == pytest.approx(0.5)
    again0 = plant.reset()
    assert plant.t == 0.0
    np.testing.assert_array_equal(again0.nu, o0.nu)
    second = [plant.step((10.0, -3.0)) for _ in range(5)]
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.info["odom"], b.info["odom"])


def test_odometry_holds_every_sample_of_the_step():
    plant = HeronPlant()
    plant.step((10.0, 10.0))
    obs = plant.step((10.0, 10.0))
    odom = obs.info["odom"]
    assert odom.shape == (2, 7) and obs.info["odom_true"].shape == (2, 7)
    np.testing.assert_allclose(odom[:, 0], [0.15, 0.2])
    assert obs.t == odom[-1, 0]
    np.testing.assert_array_equal(obs.nu, odom[-1, 1:4])
    np.testing.assert_array_equal(obs.eta, odom[-1, 4:7])
    assert obs.info["cmd_time"] == pytest.approx(0.1)


@pytest.mark.parametrize(
    "tau, match",
    [
        ((40.0, 0.0), "outside"),
        ((0.0, -25.0), "F_right"),
        ((float("nan"), 0.0), "finite"),
        ((1.0, 2.0, 3.0), "shape"),
        (5.0, "shape"),
    ],
)
def test_bad_commands_raise_clear_errors(tau, match):
    with pytest.raises(ValueError, match=match):
        HeronPlant().step(tau)


def test_bad_configuration_raises():
    with pytest.raises(ValueError, match="substep"):
        HeronParams(substep=0.02)
    with pytest.raises(ValueError, match="odom_phase"):
        HeronPlant(odom_phase=0.05)
    with pytest.raises(ValueError, match="latency"):
        HeronPlant(latency=-0.01)
    with pytest.raises(ValueError, match="noise_std"):
        HeronPlant(noise_std=-1)


def test_noise_is_seeded_and_only_on_measured_velocity():
    taus = [(10.0 + k, 5.0) for k in range(20)]

    def obs_list(seed, noise):
        plant = HeronPlant(seed=seed, noise_std=noise)
        return [plant.step(t) for t in taus]

    a, b, c, clean = obs_list(7, 0.1), obs_list(7, 0.1), obs_list(8, 0.1), obs_list(7, 0.0)
    for oa, ob, oc, o0 in zip(a, b, c, clean):
        np.testing.assert_array_equal(oa.nu, ob.nu)
        assert not np.array_equal(oa.nu, oc.nu)
        np.testing.assert_array_equal(oa.true_nu, o0.true_nu)  # truth untouched by noise
        np.testing.assert_array_equal(oa.eta, oa.true_eta)  # no noise on the pose
        np.testing.assert_array_equal(oa.info["odom"][:, 4:], oa.info["odom_true"][:, 4:])
        assert np.all(oa.info["odom"][:, 1:4] != oa.info["odom_true"][:, 1:4])
    err = np.array([o.nu - o.true_nu for o in a])
    assert 0.05 < err.std() < 0.2


# ----------------------------------------------------------------------------- disturbances
def test_no_disturbance_by_default():
    a = HeronPlant()
    b = HeronPlant(disturbance=Disturbance())
    assert not Disturbance().active
    for _ in range(20):
        oa, ob = a.step((12.0, 3.0)), b.step((12.0, 3.0))
    np.testing.assert_array_equal(oa.true_eta, ob.true_eta)


@pytest.mark.parametrize("psi0", [0.0, math.pi / 2])
def test_current_carries_an_idle_boat(psi0):
    vc = np.array([0.3, -0.2])
    plant = HeronPlant(disturbance=Disturbance(current_velocity=tuple(vc)), initial_eta=(0, 0, psi0))
    obs = run(plant, (0.0, 0.0), 400)
    psi = obs.true_eta[2]
    u, v = obs.true_nu[:2]
    world = np.array([math.cos(psi) * u - math.sin(psi) * v, math.sin(psi) * u + math.cos(psi) * v])
    np.testing.assert_allclose(world, vc, atol=1e-4)  # over-ground velocity = current
    assert abs(obs.true_nu[2]) < 1e-9


def test_constant_current_only_shifts_the_relative_motion():
    # Irrotational constant current, zero added mass: nu_r = nu - R^T V_c obeys the current-free
    # equations (Fossen 2011, Property 8.1), and the pose is the current-free pose + V_c t.
    vc = np.array([0.4, 0.25])
    psi0 = 0.3
    c, s = math.cos(psi0), math.sin(psi0)
    nu_c0 = (c * vc[0] + s * vc[1], -s * vc[0] + c * vc[1], 0.0)
    still = HeronPlant(initial_eta=(0, 0, psi0))
    moving = HeronPlant(initial_eta=(0, 0, psi0), initial_nu=nu_c0,
                        disturbance=Disturbance(current_velocity=tuple(vc)))
    rng = np.random.default_rng(5)
    for tau in rng.uniform(THRUST_MIN, THRUST_MAX, size=(60, 2)):
        a, b = still.step(tau), moving.step(tau)
    psi = b.true_eta[2]
    c, s = math.cos(psi), math.sin(psi)
    nu_r = b.true_nu - np.array([c * vc[0] + s * vc[1], -s * vc[0] + c * vc[1], 0.0])
    np.testing.assert_allclose(nu_r, a.true_nu, atol=1e-6)
    np.testing.assert_allclose(b.true_eta[:2] - vc * b.t, a.true_eta[:2], atol=1e-6)


def test_wind_force_balances_damping():
    plant = HeronPlant(disturbance=Disturbance(wind_force=(5.0, 0.0)))
    obs = run(plant, (0.0, 0.0), 300)
    assert obs.true_nu[0] == pytest.approx(_surge_steady(5.0), rel=1e-4)
    plant = HeronPlant(disturbance=Disturbance(wind_moment=2.0))
    obs = run(plant, (0.0, 0.0), 300)
    assert obs.true_nu[2] == pytest.approx(_yaw_steady(2.0), rel=1e-4)


def test_wave_drift_is_seeded_and_moves_the_boat():
    d = Disturbance(wave_force_std=3.0, wave_moment_std=0.5)

    def final(seed):
        return run(HeronPlant(seed=seed, disturbance=d), (0.0, 0.0), 100).true_eta

    a, b, c = final(1), final(1), final(2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.linalg.norm(a[:2]) > 0.05
    fixed = Disturbance(wave_force_std=3.0, seed=11)
    np.testing.assert_array_equal(
        run(HeronPlant(seed=1, disturbance=fixed), (0, 0), 30).true_eta,
        run(HeronPlant(seed=2, disturbance=fixed), (0, 0), 30).true_eta,
    )
    with pytest.raises(ValueError, match="wave"):
        Disturbance(wave_force_std=-1.0)


# ----------------------------------------------------------------------------- noise and latency for any plant
class _Recorder:
    """A plant that applies nothing: it records the thrust each step receives (u = F_left, v = F_right)."""

    ts = 0.1

    def reset(self):
        from usv_nmpc.plant import Observation

        self.k = 0
        z = np.zeros(3)
        return Observation(0.0, z, z, z, z)

    def step(self, tau):
        from usv_nmpc.plant import Observation

        self.k += 1
        nu = np.array([tau[0], tau[1], 0.0])
        return Observation(round(self.k * self.ts, 9), nu, np.zeros(3), nu.copy(), np.zeros(3))


def test_latency_wrapper_delays_whole_steps_and_blends_a_fraction_of_one():
    from usv_nmpc.plant import ActuationLatency

    cmds = [(float(k), -float(k)) for k in range(1, 7)]
    for latency, expect in ((0.0, [1, 2, 3, 4, 5, 6]), (0.2, [0, 0, 1, 2, 3, 4]),
                            (0.05, [0.5, 1.5, 2.5, 3.5, 4.5, 5.5]), (0.125, [0, 0.75, 1.75, 2.75, 3.75, 4.75])):
        p = ActuationLatency(_Recorder(), latency)
        p.reset()
        got = [p.step(c).nu[0] for c in cmds]
        np.testing.assert_allclose(got, expect, atol=1e-12, err_msg=f"latency {latency}")
        p.reset()  # nothing commanded before t = 0 again
        assert p.step((9.0, 9.0)).nu[0] == (9.0 if latency == 0.0 else (4.5 if latency == 0.05 else 0.0))


def test_noise_wrapper_is_seeded_and_leaves_the_truth():
    from usv_nmpc.plant import MeasurementNoise

    p = MeasurementNoise(_Recorder(), (0.1, 0.2, 0.3), seed=4)
    runs = []
    for _ in range(2):
        p.reset()
        runs.append(np.array([p.step((1.0, 2.0)).nu for _ in range(400)]))
    np.testing.assert_array_equal(runs[0], runs[1])  # same seed, same numbers after every reset
    np.testing.assert_allclose(runs[0].std(axis=0), [0.1, 0.2, 0.3], rtol=0.12)
    obs = p.step((1.0, 2.0))
    assert obs.true_nu.tolist() == [1.0, 2.0, 0.0]
    assert not np.array_equal(MeasurementNoise(_Recorder(), 0.1, seed=5).reset().nu, p.reset().nu)


def test_the_heron_keeps_its_own_latency_and_noise_other_plants_get_the_wrappers():
    from usv_nmpc.data.collect import collect_dataset
    from usv_nmpc.plant import disturbed_plant
    from usv_nmpc.plant.wrappers import wrappers_of

    heron = disturbed_plant("builtin", seed=3, noise_std=0.1, latency=0.025)
    assert isinstance(heron, HeronPlant) and heron.latency == 0.025  # exact: switched inside its integrator
    spec = collect_dataset(20.0, 3, noise_std=0.1, plant="builtin", plant_kwargs={"latency": 0.025}, progress=False)
    native = collect_dataset(20.0, 3, noise_std=0.1, plant_kwargs={"latency": 0.025}, progress=False)
    assert spec.content_hash() == native.content_hash()
    boat = disturbed_plant("boats:Catamaran", seed=3, noise_std=0.1, latency=0.05)
    assert [w["wrapper"] for w in wrappers_of(boat)] == ["ActuationLatency"] and boat.inner.noise_std == 0.1
    with pytest.raises(ValueError, match="takes no water current"):
        disturbed_plant("boats:Catamaran", current=(0.2, 0.0))
