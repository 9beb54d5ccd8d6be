"""The duckling plant against closed forms: steady speed, tanh/coasting transients, yaw
equilibrium, ∫P dt, current drift, and the energy cost the planner uses."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_track.models.vessel import (
    DUCKLING,
    HOTEL_LOAD_BREAKDOWN_W,
    VECTOR_MIN_BOATS,
    ModelError,
    VesselParams,
    VesselState,
    electrical_power_w,
    energy_cost_wh,
    hotel_optimal_speed_mps,
    propulsion_energy_wh,
    steady_speed_mps,
    step,
    thrust_for_speed_n,
    thruster_power_w,
    wrap_angle,
)

P = DUCKLING
RHO = 1000.0
K_DRAG = 0.5 * RHO * (4 * 50.0 / (RHO * 1.5**2))  # ½ρCA, CA from 2 T_max = ½ρ CA u_max²
M_SURGE = 15.0 * 1.1


def power_one_thruster(thrust_n):
    """Actuator-disk power written out independently: |T|^1.5 / (√(2ρ π D²/4) η)."""
    disk = math.pi * 0.076**2 / 4
    return np.abs(thrust_n) ** 1.5 / (math.sqrt(2 * RHO * disk) * 0.30)


def run(state, left, right, dt, steps, current=(0.0, 0.0), params=P):
    trace = [state]
    for _ in range(steps):
        state = step(state, left, right, dt, current, params=params)
        trace.append(state)
    return trace


def fleet(n, **kw):
    return VesselState.initial(np.zeros((n, 2)), 0.0, **kw)


# --- parameters ---------------------------------------------------------------------------
def test_table_i_values_and_calibration():
    assert (P.length_m, P.breadth_m, P.mass_kg) == (1.12, 0.72, 15.0)
    assert (P.operational_speed_mps, P.max_speed_mps, P.battery_voltage_v) == (1.0, 1.5, 22.2)
    assert P.battery_capacity_ah in (16.0, 32.0)
    assert P.drag_area_m2 == pytest.approx(4 * P.max_thrust_n / (RHO * 1.5**2), rel=1e-12)
    # full thrust of both thrusters balances the quadratic resistance exactly at 1.5 m/s
    assert 0.5 * RHO * P.drag_area_m2 * 1.5**2 == pytest.approx(2 * P.max_thrust_n, rel=1e-12)
    assert steady_speed_mps(2 * P.max_thrust_n) == pytest.approx(1.5, rel=1e-12)
    assert P.hotel_load_w == pytest.approx(sum(HOTEL_LOAD_BREAKDOWN_W.values()))
    assert P.battery_energy_wh == pytest.approx(22.2 * 16)


def test_power_model_matches_t200_datasheet_order_of_magnitude():
    # T200 at 16 V: ≈ 5.1 kgf (50 N) at ≈ 390 W full throttle
    assert 350.0 <= thruster_power_w(50.0) <= 400.0
    assert thruster_power_w(50.0) == pytest.approx(power_one_thruster(50.0), rel=1e-12)
    assert thruster_power_w(-20.0) == pytest.approx(thruster_power_w(20.0))
    assert electrical_power_w(0.0, 0.0) == pytest.approx(P.hotel_load_w)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mass_kg=-1.0), "mass_kg"),
        (dict(max_thrust_n=float("nan")), "finite"),
        (dict(thruster_efficiency=1.5), "efficiency"),
        (dict(max_speed_mps=0.5), "operational_speed"),
        (dict(lever_arm_m=0.5), "outside the hull"),
        (dict(hotel_load_w=-1.0), "hotel_load_w"),
        (dict(battery_capacity_ah="lots"), "number"),
    ],
)
def test_bad_params_raise(kwargs, match):
    with pytest.raises(ModelError, match=match):
        VesselParams(**kwargs)


def test_model_error_is_the_shared_value_error():
    import mpc_track.models.errors

    assert ModelError is mpc_track.models.errors.ModelError and issubclass(ModelError, ValueError)


# --- surge ------------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.05, 0.1, 0.25])
def test_steady_speed_matches_closed_form(dt):
    totals = np.array([5.0, 20.0, 2 * 22.2222, 60.0, 100.0, 400.0])  # 400 N clips to 100 N
    state = fleet(len(totals))
    final = run(state, totals / 2, totals / 2, dt, int(60 / dt))[-1]
    expected = np.sqrt(np.minimum(totals, 100.0) / K_DRAG)
    np.testing.assert_allclose(final.surge_mps, expected, rtol=1e-3)
    assert final.surge_mps[-1] == pytest.approx(1.5, rel=1e-3)  # full thrust → max speed
    np.testing.assert_allclose(final.positions[:, 1], 0.0, atol=1e-12)  # straight east


def test_acceleration_from_rest_follows_tanh():
    # M u̇ = T − k u², u(0) = 0  ⇒  u(t) = u_s tanh(k u_s t / M), u_s = √(T/k)
    total, dt = 60.0, 0.02
    trace = run(fleet(1), total / 2, total / 2, dt, 250)
    t = dt * np.arange(len(trace))
    u_s = math.sqrt(total / K_DRAG)
    expected = u_s * np.tanh(K_DRAG * u_s * t / M_SURGE)
    np.testing.assert_allclose([s.surge_mps[0] for s in trace], expected, atol=2e-3)
    # distance: ∫u dt = (M/k) ln cosh(k u_s t / M)
    dist = M_SURGE / K_DRAG * np.log(np.cosh(K_DRAG * u_s * t[-1] / M_SURGE))
    assert trace[-1].positions[0, 0] == pytest.approx(dist, rel=2e-3)


def test_steady_speed_and_thrust_for_speed_are_inverse():
    speeds = np.linspace(-1.2, 1.5, 28)
    np.testing.assert_allclose(steady_speed_mps(thrust_for_speed_n(speeds)), speeds, atol=1e-12)
    np.testing.assert_allclose(thrust_for_speed_n(speeds), K_DRAG * speeds * np.abs(speeds))


# --- yaw ---------------------------------------------------------------------------------
def test_steady_yaw_rate_and_turning_circle():
    # l ΔT = N_r r + N_rr r²  ⇒  r = (−N_r + √(N_r² + 4 N_rr l ΔT)) / (2 N_rr)
    left, right, dt = 10.0, 20.0, 0.02
    torque = P.lever_arm_m * (right - left)
    r_exp = (-P.yaw_damping_linear_nms + math.sqrt(P.yaw_damping_linear_nms**2
             + 4 * P.yaw_damping_quadratic_nms2 * torque)) / (2 * P.yaw_damping_quadratic_nms2)
    u_exp = math.sqrt((left + right) / K_DRAG)
    settled = run(fleet(1), left, right, dt, int(40 / dt))[-1]
    assert settled.yaw_rate_rad_s[0] == pytest.approx(r_exp, rel=1e-6)
    assert settled.surge_mps[0] == pytest.approx(u_exp, rel=1e-6)
    # in steady state the boat runs a circle of radius u/r counter-clockwise
    radius = u_exp / r_exp
    centre = settled.positions[0] + radius * np.array([-math.sin(settled.headings_rad[0]),
                                                       math.cos(settled.headings_rad[0])])
    lap = run(settled, left, right, dt, int(2 * math.pi / r_exp / dt))
    dists = [np.linalg.norm(s.positions[0] - centre) for s in lap]
    np.testing.assert_allclose(dists, radius, rtol=1e-3)
    assert np.all(np.abs(lap[-1].headings_rad) <= math.pi)


def test_wrap_angle_interval():
    angles = np.array([-3 * math.pi, -math.pi, 0.0, math.pi, 3 * math.pi, 7.0])
    wrapped = wrap_angle(angles)
    assert np.all((wrapped > -math.pi) & (wrapped <= math.pi))
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-12)
    assert wrapped[1] == pytest.approx(math.pi)


# --- energy --------------------------------------------------------------------------------
def test_energy_equals_integral_of_power_over_a_varying_run():
    rng = np.random.default_rng(42)
    n, steps, dt = 3, 600, 0.1
    left = rng.uniform(-60.0, 60.0, (steps, n))   # some beyond the limits: clipped
    right = rng.uniform(-60.0, 60.0, (steps, n))
    state = fleet(n)
    for k in range(steps):
        state = step(state, left[k], right[k], dt, params=P)
    tl, tr = np.clip(left, -40.0, 50.0), np.clip(right, -40.0, 50.0)
    power = power_one_thruster(tl) + power_one_thruster(tr) + 10.0      # (steps, n), W
    # thrust is held over each step, so ∫P dt is the sum of the rectangles (in Wh)
    expected_wh = power.sum(axis=0) * dt / 3600.0
    np.testing.assert_allclose(state.energy_used_wh, expected_wh, rtol=1e-6)
    np.testing.assert_allclose(state.battery_wh + state.energy_used_wh, P.battery_energy_wh,
                               rtol=1e-12)
    np.testing.assert_allclose(state.power_w, power[-1], rtol=1e-12)


def test_energy_cost_matches_a_simulated_constant_speed_run():
    speeds = np.array([0.3, 0.8, 1.0, 1.5])
    duration, dt = 120.0, 0.25
    thrust = K_DRAG * speeds**2 / 2                                   # per thruster
    state = VesselState.initial(np.zeros((4, 2)), math.pi / 3, surge_mps=speeds)
    final = run(state, thrust, thrust, dt, int(duration / dt))[-1]
    distance = np.linalg.norm(final.positions, axis=1)
    np.testing.assert_allclose(distance, speeds * duration, rtol=1e-9)
    np.testing.assert_allclose(energy_cost_wh(distance, duration), final.energy_used_wh,
                               rtol=1e-9)
    # the same from the steady power P·t
    steady = (2 * power_one_thruster(thrust) + 10.0) * duration / 3600
    np.testing.assert_allclose(energy_cost_wh(speeds * duration, duration), steady, rtol=1e-12)
    np.testing.assert_allclose(propulsion_energy_wh(speeds * duration, duration),
                               steady - 10.0 * duration / 3600, rtol=1e-12)


def test_energy_cost_broadcasts_and_zero_distance_costs_hotel_only():
    e = energy_cost_wh(np.array([[0.0], [50.0]]), np.array([100.0, 200.0]))
    assert e.shape == (2, 2)
    np.testing.assert_allclose(e[0], 10.0 * np.array([100.0, 200.0]) / 3600)


@pytest.mark.parametrize(
    "distance, duration, match",
    [
        (-1.0, 10.0, "distance_m must be >= 0"),
        (10.0, 0.0, "duration_s must be > 0"),
        (10.0, -5.0, "duration_s must be > 0"),
        (100.0, 10.0, r"maximum speed 1\.5 m/s"),
        (float("nan"), 10.0, "finite"),
        (np.ones(3), np.ones(2), "broadcast"),
    ],
)
def test_energy_cost_bad_input(distance, duration, match):
    with pytest.raises(ModelError, match=match):
        energy_cost_wh(distance, duration)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(
    distance=st.floats(0.1, 2000.0),
    u1=st.floats(0.0, 1.0),
    u2=st.floats(0.0, 1.0),
)
def test_energy_cost_increases_with_speed_above_hotel_optimum(distance, u1, u2):
    u_star, u_max = hotel_optimal_speed_mps(), P.max_speed_mps
    lo, hi = sorted((u_star + u1 * (u_max - u_star), u_star + u2 * (u_max - u_star)))
    e_lo = energy_cost_wh(distance, distance / lo)
    e_hi = energy_cost_wh(distance, distance / hi)
    assert e_lo >= 0.0 and e_hi >= 0.0
    assert e_hi >= e_lo * (1 - 1e-12)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(distance=st.floats(0.0, 5000.0), duration=st.floats(1e-3, 1e5))
def test_energy_cost_is_non_negative_where_defined(distance, duration):
    if distance / duration > P.max_speed_mps:
        with pytest.raises(ModelError):
            energy_cost_wh(distance, duration)
    else:
        assert energy_cost_wh(distance, duration) >= propulsion_energy_wh(distance, duration) >= 0


def test_hotel_optimal_speed_minimises_energy_per_metre():
    u = np.linspace(0.05, 1.5, 2901)
    per_m = energy_cost_wh(1.0, 1.0 / u)
    assert u[np.argmin(per_m)] == pytest.approx(hotel_optimal_speed_mps(), abs=1e-3)


# --- battery --------------------------------------------------------------------------------
def test_empty_battery_stops_thrust_and_the_boat_coasts_to_rest():
    dt, battery = 0.1, 0.5                                   # Wh: ≈ 2.3 s at full thrust
    state = VesselState.initial(np.zeros((2, 2)), 0.0, surge_mps=1.5, battery_wh=[battery, 50.0])
    trace = run(state, 50.0, 50.0, dt, 1200)
    batt = np.array([s.battery_wh for s in trace])
    assert batt.min() >= 0.0
    assert trace[-1].battery_wh[0] == 0.0 and not trace[-1].alive[0]
    assert trace[-1].energy_used_wh[0] == pytest.approx(battery, rel=1e-12)
    k_empty = int(np.argmax(batt[:, 0] == 0.0))
    assert 0 < k_empty < 40
    # after the battery is empty: no power, and u(t) = u₀ / (1 + k u₀ t / M) (quadratic coast)
    u0 = trace[k_empty].surge_mps[0]
    t = dt * np.arange(len(trace) - k_empty)
    coast = np.array([s.surge_mps[0] for s in trace[k_empty:]])
    np.testing.assert_allclose(coast, u0 / (1 + K_DRAG * u0 * t / M_SURGE), rtol=1e-2, atol=1e-4)
    assert coast[-1] < 0.01
    assert all(s.power_w[0] == 0.0 for s in trace[k_empty + 1:])
    # the other boat keeps full speed
    assert trace[-1].surge_mps[1] == pytest.approx(1.5, rel=1e-6)


def test_battery_emptied_within_a_step_ends_at_exactly_zero():
    state = VesselState.initial(np.zeros((1, 2)), 0.0, battery_wh=1e-3)  # < one step of 0.25 s
    after = step(state, 50.0, 50.0, 0.25)
    assert after.battery_wh[0] == 0.0
    assert after.energy_used_wh[0] == pytest.approx(1e-3, rel=1e-12)
    full = step(VesselState.initial(np.zeros((1, 2))), 50.0, 50.0, 0.25)
    assert 0 < after.surge_mps[0] < full.surge_mps[0]       # only part of the step powered


# --- current ------------------------------------------------------------------------------
def test_current_drifts_a_boat_without_thrust_at_the_current_velocity():
    current = np.array([0.3, -0.2])
    trace = run(fleet(3), 0.0, 0.0, 0.25, 400, current=current)
    np.testing.assert_allclose(trace[-1].positions, np.tile(current * 100.0, (3, 1)), rtol=1e-12)
    np.testing.assert_allclose(trace[-1].surge_mps, 0.0)
    per_boat = np.array([[0.1, 0.0], [0.0, 0.1], [-0.2, 0.2]])
    drifted = run(fleet(3), 0.0, 0.0, 0.25, 40, current=per_boat)[-1]
    np.testing.assert_allclose(drifted.positions, per_boat * 10.0, rtol=1e-12)


# --- the scalar step against the vectorised one it replaced --------------------------------
def reference_step(s, thrust_left_n, thrust_right_n, dt, current, params=P):
    """The numpy step of the first implementation, kept here only as an independent check.

    ``s`` is a dict of the state arrays (positions (n, 2), heading, surge, yaw_rate, used,
    battery); returns the next dict plus the step's mean power.
    """
    n = len(s["heading"])
    tl = np.broadcast_to(np.asarray(thrust_left_n, float), (n,))
    tr = np.broadcast_to(np.asarray(thrust_right_n, float), (n,))
    cur = np.asarray(current, float)
    tl = np.minimum(np.maximum(tl, -params.max_reverse_thrust_n), params.max_thrust_n)
    tr = np.minimum(np.maximum(tr, -params.max_reverse_thrust_n), params.max_thrust_n)
    coefficient = 1.0 / (math.sqrt(2.0 * params.water_density_kgm3 * params.disk_area_m2)
                         * params.thruster_efficiency)
    al, ar = np.abs(tl), np.abs(tr)
    power = (al * np.sqrt(al) + ar * np.sqrt(ar)) * coefficient + params.hotel_load_w
    need_wh = power * (dt / 3600.0)
    battery = s["battery"]
    frac = np.minimum(1.0, battery / np.maximum(need_wh, 1e-300))
    used_wh = frac * need_wh
    u, m_surge, k = s["surge"], params.surge_mass_kg, params.drag_constant_kg_per_m
    u_new = (u + (dt / m_surge) * frac * (tl + tr)) / (1.0 + (dt * k / m_surge) * np.abs(u))
    r, inertia = s["yaw_rate"], params.yaw_inertia_kgm2
    half_lin = 0.5 * dt * params.yaw_damping_linear_nms / inertia
    r_new = (r * (1.0 - half_lin) + (dt * params.lever_arm_m / inertia) * frac * (tr - tl)) / (
        1.0 + half_lin + (dt * params.yaw_damping_quadratic_nms2 / inertia) * np.abs(r))
    psi = s["heading"]
    psi_new = psi + (0.5 * dt) * (r + r_new)
    vel = np.column_stack([u * np.cos(psi) + u_new * np.cos(psi_new),
                           u * np.sin(psi) + u_new * np.sin(psi_new)])
    return {
        "positions": s["positions"] + 0.5 * dt * vel + dt * cur,
        "heading": np.pi - np.remainder(np.pi - psi_new, 2.0 * np.pi),
        "surge": u_new, "yaw_rate": r_new, "used": s["used"] + used_wh,
        "battery": np.maximum(battery - used_wh, 0.0),
    }, frac * power


def as_reference(state):
    return {"positions": state.positions, "heading": state.headings_rad, "surge": state.surge_mps,
            "yaw_rate": state.yaw_rate_rad_s, "used": state.energy_used_wh, "battery": state.battery_wh}


# n = 40 and 192: a large fleet's array path (above VECTOR_MIN_BOATS), the others its float path
@pytest.mark.parametrize("seed, n, dt", [(0, 3, 0.25), (1, 1, 0.1), (2, 6, 0.05), (3, 40, 0.25), (4, 192, 0.1)])
def test_step_gives_the_trajectories_of_the_vectorised_reference(seed, n, dt):
    # random commands beyond both limits, a per-boat current, one battery that runs out
    rng = np.random.default_rng(seed)
    steps = 1500
    left = rng.uniform(-70.0, 70.0, (steps, n))
    right = left + rng.normal(0.0, 25.0, (steps, n))
    current = rng.normal(0.0, 0.2, (n, 2))
    state = VesselState.initial(rng.uniform(-50.0, 50.0, (n, 2)), rng.uniform(-math.pi, math.pi, n),
                                surge_mps=rng.uniform(-0.5, 1.5, n), yaw_rate_rad_s=rng.normal(0.0, 0.5, n),
                                battery_wh=np.r_[3.0, np.full(n - 1, 300.0)])
    ref = as_reference(state)
    worst = 0.0
    for k in range(steps):
        state = step(state, left[k], right[k], dt, current)
        ref, ref_power = reference_step(ref, left[k], right[k], dt, current)
        worst = max(worst, float(np.max(np.abs(state.positions - ref["positions"]))))
    assert worst <= 1e-9
    assert state.battery_wh[0] == 0.0 and ref["battery"][0] == 0.0     # the battery ran out
    np.testing.assert_allclose(state.headings_rad, ref["heading"], rtol=0, atol=1e-12)
    for name, field_name in (("surge", "surge_mps"), ("yaw_rate", "yaw_rate_rad_s"),
                             ("used", "energy_used_wh"), ("battery", "battery_wh")):
        np.testing.assert_allclose(getattr(state, field_name), ref[name], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(state.power_w, ref_power, rtol=1e-12)


@pytest.mark.parametrize("n", [2, VECTOR_MIN_BOATS + 1])
def test_step_takes_scalar_thrusts_and_a_shared_current_like_the_reference(n):
    state = VesselState.initial(np.column_stack([3.0 * np.arange(n), 4.0 * np.arange(n)]),
                                np.linspace(0.3, -2.0, n), surge_mps=np.linspace(0.5, 1.0, n))
    right = np.linspace(12.0, 45.0, n)
    ref = as_reference(state)
    for _ in range(200):
        state = step(state, 30.0, right, 0.25, (0.1, -0.05))
        ref, _ = reference_step(ref, 30.0, right, 0.25, (0.1, -0.05))
    np.testing.assert_allclose(state.positions, ref["positions"], rtol=0, atol=1e-9)


# --- input handling -------------------------------------------------------------------------
def test_step_never_mutates_inputs():
    positions = np.array([[0.0, 0.0], [5.0, 5.0]])
    heading = np.array([0.1, 0.2])
    state = VesselState.initial(positions, heading)
    left, right, current = np.array([60.0, -50.0]), np.array([10.0, 20.0]), np.array([0.1, 0.0])
    copies = [a.copy() for a in (positions, heading, left, right, current)]
    before = [a.copy() for a in (state.positions, state.headings_rad, state.surge_mps)]
    step(state, left, right, 0.1, current)
    for a, b in zip((positions, heading, left, right, current), copies):
        np.testing.assert_array_equal(a, b)
    for a, b in zip((state.positions, state.headings_rad, state.surge_mps), before):
        np.testing.assert_array_equal(a, b)
    positions[0, 0] = 99.0                                    # the state owns a copy
    assert state.positions[0, 0] == 0.0


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda s: step(s, np.zeros(3), np.zeros(2), 0.1), r"shape \(2,\)"),
        (lambda s: step(s, [np.nan, 0.0], 0.0, 0.1), "NaN"),
        (lambda s: step(s, 0.0, 0.0, 0.0), "dt_s"),
        (lambda s: step(s, 0.0, 0.0, float("inf")), "dt_s"),
        (lambda s: step(s, 0.0, 0.0, 0.1, np.zeros(3)), "current_mps"),
        (lambda s: VesselState.initial(np.zeros((2, 3))), r"shape \(n, 2\)"),
        (lambda s: VesselState.initial(np.zeros((2, 2)), [0.0, 1.0, 2.0]), "heading"),
        (lambda s: VesselState.initial(np.zeros((2, 2)), battery_wh=-1.0), "battery_wh"),
        (lambda s: VesselState.initial([[np.inf, 0.0]]), "NaN or infinite"),
    ],
)
def test_bad_state_or_step_input_raises(call, match):
    with pytest.raises(ModelError, match=match):
        call(fleet(2))
