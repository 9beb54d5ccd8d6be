"""Fig. 5 autopilot: waypoint arrival, 5 m deadband, yaw priority, anti-windup, and the
python-control loop analysis checked against closed forms and the nonlinear simulation."""

import math
import subprocess
import sys

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mpc_track.models.autopilot import (
    ANALYSIS_SAMPLE_TIME_S,
    DEFAULT_GAINS,
    MIN_GAIN_MARGIN_DB,
    MIN_PHASE_MARGIN_DEG,
    Autopilot,
    AutopilotGains,
    PidGains,
    heading_loop,
    speed_loop,
    stability_margins,
    yaw_rate_loop,
)
from mpc_track.models.vessel import DUCKLING, ModelError, VesselState, step

P = DUCKLING


def simulate(state, autopilot, waypoints, speeds, dt, duration, current=(0.0, 0.0)):
    trace = [state]
    thrusts = []
    for _ in range(int(round(duration / dt))):
        left, right = autopilot.command(state, waypoints, speeds, dt)
        thrusts.append((left, right))
        state = step(state, left, right, dt, current)
        trace.append(state)
    return trace, thrusts


# --- closed-loop behaviour ------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.1, 0.25])
def test_reaches_a_waypoint_100_m_away_from_any_heading(dt):
    n = 12
    headings = np.linspace(-math.pi, math.pi, n, endpoint=False)   # includes pointing away
    state = VesselState.initial(np.zeros((n, 2)), headings)
    waypoints = np.tile([0.0, 100.0], (n, 1))                      # due north
    trace, _ = simulate(state, Autopilot(P, DEFAULT_GAINS, n), waypoints, 1.0, dt, 160.0)
    dist = np.array([np.linalg.norm(waypoints - s.positions, axis=1) for s in trace])
    arrived = dist < 5.0
    assert arrived.any(axis=0).all()
    t_arrive = dt * np.argmax(arrived, axis=0)
    assert t_arrive.max() < 110.0          # ≈ 95 s at 1 m/s plus at most a half turn
    assert t_arrive.min() > 90.0           # the cruise speed is held, not exceeded much
    assert dist[-1].max() < 5.0            # coasts to rest inside the radius
    assert max(s.surge_mps.max() for s in trace) < 1.1


def test_stops_acting_inside_the_arrival_radius_and_resets_integrators():
    positions = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    waypoints = np.array([[4.9, 0.0], [0.0, -3.0], [40.0, 0.0]])
    state = VesselState.initial(positions, 0.0)
    ap = Autopilot(P, DEFAULT_GAINS, 3)
    left, right = ap.command(state, waypoints, 1.0, 0.1)
    assert np.all(left[:2] == 0.0) and np.all(right[:2] == 0.0)
    assert left[2] > 0.0 and right[2] > 0.0
    assert list(ap.last_active) == [False, False, True]
    # wind up the integrators on a far waypoint, step inside: zero; step out: like new
    far = np.tile([200.0, 50.0], (3, 1))
    moving = VesselState.initial(positions, 0.0, surge_mps=0.4, yaw_rate_rad_s=-0.2)
    for _ in range(30):
        ap.command(moving, far, 1.0, 0.1)
    near = moving.positions + [[3.0, 0.0]] * 3
    left, right = ap.command(moving, near, 1.0, 0.1)
    np.testing.assert_array_equal(left, 0.0)
    np.testing.assert_array_equal(right, 0.0)
    fresh = Autopilot(P, DEFAULT_GAINS, 3)
    np.testing.assert_allclose(ap.command(moving, far, 1.0, 0.1),
                               fresh.command(moving, far, 1.0, 0.1))


def test_hold_mask_turns_a_boat_off():
    state = VesselState.initial(np.zeros((2, 2)), 0.0)
    left, right = Autopilot(P, n=2).command(state, [[50.0, 0.0]] * 2, 1.0, 0.1,
                                            active=[True, False])
    assert left[0] > 0 and left[1] == 0.0 and right[1] == 0.0


@pytest.mark.parametrize("error_deg", [180.0, -179.0, 120.0, 90.0])
def test_yaw_priority_turns_in_place_at_large_heading_errors(error_deg):
    bearing = math.radians(error_deg)
    state = VesselState.initial(np.zeros((1, 2)), 0.0, surge_mps=1.0)
    ap = Autopilot(P, n=1)
    waypoint = [[100 * math.cos(bearing), 100 * math.sin(bearing)]]
    left, right = ap.command(state, waypoint, 1.5, 0.1)
    common = 0.5 * (left[0] + right[0])
    assert abs(common) <= 0.02 * P.max_thrust_n          # forward thrust given up to turn
    turn = right[0] - left[0]
    assert turn * math.copysign(1.0, math.sin(bearing) or 1.0) > 20.0   # turns the short way


def test_yaw_priority_weight_scales_common_thrust_with_cos_error():
    # fresh integrators, at rest: c = cos(e) (½ρCA v² + K_p v) / 2 where it fits the limits
    v, e = 0.6, math.radians(40.0)
    state = VesselState.initial(np.zeros((1, 2)), 0.0)
    left, right = Autopilot(P, n=1).command(state, [[100 * math.cos(e), 100 * math.sin(e)]], v, 0.1)
    k = 0.5 * 1000.0 * P.drag_area_m2
    expected = math.cos(e) * (k * v * v + DEFAULT_GAINS.speed.kp * v) / 2
    assert 0.5 * (left[0] + right[0]) == pytest.approx(expected, rel=1e-12)


def test_differential_thrust_is_kept_when_the_sum_saturates():
    # no cos weighting: full speed demand saturates, the differential part must survive
    gains = AutopilotGains(yaw_priority_exponent=0.0)
    e = math.radians(60.0)
    state = VesselState.initial(np.zeros((1, 2)), 0.0)
    left, right = Autopilot(P, gains, 1).command(
        state, [[100 * math.cos(e), 100 * math.sin(e)]], 1.5, 0.1)
    r_ref = min(gains.heading.kp * e, gains.max_yaw_rate_rad_s)
    diff = gains.yaw_rate.kp * r_ref                     # fresh integrator, r = 0
    assert right[0] - left[0] == pytest.approx(diff, rel=1e-12)
    assert right[0] == pytest.approx(P.max_thrust_n)     # the sum was clipped, not the turn


@settings(max_examples=150, deadline=None, derandomize=True)
@given(
    heading=st.floats(-math.pi, math.pi),
    bearing=st.floats(-math.pi, math.pi),
    surge=st.floats(-0.5, 1.6),
    yaw_rate=st.floats(-2.0, 2.0),
    speed=st.floats(0.0, 1.5),
    priority=st.sampled_from([0.0, 1.0, 2.0]),
)
def test_thrusts_stay_within_limits(heading, bearing, surge, yaw_rate, speed, priority):
    gains = AutopilotGains(yaw_priority_exponent=priority)
    state = VesselState.initial(np.zeros((1, 2)), heading, surge_mps=surge, yaw_rate_rad_s=yaw_rate)
    left, right = Autopilot(P, gains, 1).command(
        state, [[50 * math.cos(bearing), 50 * math.sin(bearing)]], speed, 0.25)
    for t in (left[0], right[0]):
        assert -P.max_reverse_thrust_n - 1e-9 <= t <= P.max_thrust_n + 1e-9
    # the differential part is the yaw-rate PID's saturated output, untouched by the sum clip
    r_ref = np.clip(gains.heading.kp * (
        (bearing - heading + math.pi) % (2 * math.pi) - math.pi), -1.0, 1.0)
    diff = np.clip(gains.yaw_rate.kp * (r_ref - yaw_rate), -90.0, 90.0)
    if abs(abs(bearing - heading) - math.pi) > 1e-6:    # away from the ±π branch cut
        assert right[0] - left[0] == pytest.approx(diff, abs=1e-9)


def test_anti_windup_no_speed_overshoot_after_a_half_turn():
    state = VesselState.initial(np.zeros((1, 2)), math.pi)          # waypoint right behind
    trace, _ = simulate(state, Autopilot(P, n=1), [[500.0, 0.0]], 1.0, 0.1, 60.0)
    speeds = np.array([s.surge_mps[0] for s in trace])
    assert speeds.max() < 1.05
    assert speeds[-1] == pytest.approx(1.0, abs=1e-3)


def test_command_never_mutates_inputs():
    state = VesselState.initial(np.zeros((2, 2)), [0.0, 1.0])
    waypoints, speeds = np.array([[10.0, 10.0], [-20.0, 5.0]]), np.array([1.0, 0.5])
    copies = waypoints.copy(), speeds.copy(), state.positions.copy(), state.headings_rad.copy()
    Autopilot(P, n=2).command(state, waypoints, speeds, 0.1)
    for a, b in zip((waypoints, speeds, state.positions, state.headings_rad), copies):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    "args, match",
    [
        (([[1.0, 2.0]], 1.0, 0.1), r"waypoints must have shape \(2, 2\)"),
        (([[1.0, 2.0]] * 2, 1.6, 0.1), r"\[0, 1\.5\] m/s"),
        (([[1.0, 2.0]] * 2, -0.1, 0.1), "speeds_mps"),
        (([[1.0, 2.0]] * 2, [1.0, 1.0, 1.0], 0.1), "speeds_mps"),
        (([[np.nan, 2.0]] * 2, 1.0, 0.1), "NaN"),
        (([[1.0, 2.0]] * 2, 1.0, 0.0), "dt_s"),
    ],
)
def test_bad_command_input_raises(args, match):
    state = VesselState.initial(np.zeros((2, 2)))
    with pytest.raises(ModelError, match=match):
        Autopilot(P, n=2).command(state, *args)


def test_bad_construction_raises():
    with pytest.raises(ModelError, match="n must be"):
        Autopilot(P, n=0)
    with pytest.raises(ModelError, match="3 boats"):
        Autopilot(P, n=3).command(VesselState.initial(np.zeros((2, 2))), np.zeros((2, 2)), 1.0, 0.1)
    with pytest.raises(ModelError, match="kp"):
        PidGains(kp=-1.0)
    with pytest.raises(ModelError, match="arrival_radius_m"):
        AutopilotGains(arrival_radius_m=0.0)


# --- the scalar autopilot against the vectorised one it replaced ----------------------------
class ReferenceAutopilot:
    """The numpy autopilot of the first implementation, kept here only as an independent check
    (no input validation: the inputs come from the test)."""

    def __init__(self, params, gains, n):
        self.params, self.gains = params, gains
        t_max, t_rev = params.max_thrust_n, params.max_reverse_thrust_n
        self.diff_limit = t_max + t_rev
        self.limits = (gains.heading.integral_limit or gains.max_yaw_rate_rad_s,
                       gains.yaw_rate.integral_limit or self.diff_limit,
                       gains.speed.integral_limit or 2 * t_max)
        self.i_h, self.i_r, self.i_u, self.d_r, self.d_u = (np.zeros(n) for _ in range(5))
        self.prev_r = self.prev_u = None

    @staticmethod
    def integrate(state, increment, requested, applied, limit):
        grow = increment * ((requested - applied) * increment <= 0.0)
        return np.minimum(np.maximum(state + grow, -limit), limit)

    def command(self, state, waypoints, speeds, dt, active):
        g, p = self.gains, self.params
        gh, gr, gu = g.heading, g.yaw_rate, g.speed
        psi, r, u = state.headings_rad, state.yaw_rate_rad_s, state.surge_mps
        dx = waypoints[:, 0] - state.positions[:, 0]
        dy = waypoints[:, 1] - state.positions[:, 1]
        on = (np.hypot(dx, dy) >= g.arrival_radius_m) & active
        e_h = np.arctan2(dy, dx) - psi
        e_h = np.pi - np.remainder(np.pi - e_h, 2.0 * np.pi)
        raw = gh.kp * e_h + self.i_h - gh.kd * r
        r_ref = np.clip(raw, -g.max_yaw_rate_rad_s, g.max_yaw_rate_rad_s)
        if gh.ki:
            self.i_h = self.integrate(self.i_h, gh.ki * dt * e_h, raw, r_ref, self.limits[0])
        e_r = r_ref - r
        raw = gr.kp * e_r + self.i_r
        if gr.kd:
            if self.prev_r is not None:
                self.d_r = (gr.derivative_filter_s * self.d_r + (r - self.prev_r)) / (
                    gr.derivative_filter_s + dt)
            raw = raw - gr.kd * self.d_r
        diff = np.clip(raw, -self.diff_limit, self.diff_limit)
        if gr.ki:
            self.i_r = self.integrate(self.i_r, gr.ki * dt * e_r, raw, diff, self.limits[1])
        e_u = speeds - u
        raw = gu.kp * e_u + self.i_u + p.drag_constant_kg_per_m * (speeds * speeds)
        if gu.kd:
            if self.prev_u is not None:
                self.d_u = (gu.derivative_filter_s * self.d_u + (u - self.prev_u)) / (
                    gu.derivative_filter_s + dt)
            raw = raw - gu.kd * self.d_u
        half_diff, c_req = 0.5 * diff, 0.5 * raw
        weight = np.maximum(np.cos(e_h), 0.0) ** g.yaw_priority_exponent
        room = np.abs(half_diff)
        common = np.clip(weight * c_req, room - p.max_reverse_thrust_n, p.max_thrust_n - room)
        if gu.ki:
            self.i_u = self.integrate(self.i_u, gu.ki * dt * e_u, c_req, common, self.limits[2])
        common, half_diff = np.where(on, common, 0.0), np.where(on, half_diff, 0.0)
        for arr in (self.i_h, self.i_r, self.i_u, self.d_r, self.d_u):
            arr[~on] = 0.0
        self.prev_r, self.prev_u = r, u
        return common - half_diff, common + half_diff


FULL_PID = AutopilotGains(
    heading=PidGains(kp=0.8, ki=0.05, kd=0.1),
    yaw_rate=PidGains(kp=27.0, ki=30.0, kd=1.0, derivative_filter_s=0.05),
    speed=PidGains(kp=20.0, ki=20.0, kd=1.0, derivative_filter_s=0.05, integral_limit=15.0),
    yaw_priority_exponent=2.0,
)


# 40 boats: a large fleet's array path (above VECTOR_MIN_BOATS); four: the float path
@pytest.mark.parametrize("n", [4, 40])
@pytest.mark.parametrize("gains", [DEFAULT_GAINS, FULL_PID], ids=["default", "full-pid"])
def test_command_gives_the_trajectories_of_the_vectorised_reference(gains, n):
    # boats chasing waypoints that jump every 8 s, some held, some arriving (5 m radius)
    rng = np.random.default_rng(7)
    dt, samples = 0.25, 60
    start = VesselState.initial(rng.uniform(-30.0, 30.0, (n, 2)), rng.uniform(-math.pi, math.pi, n))
    fast, ref_state = start, start
    autopilot, reference = Autopilot(P, gains, n), ReferenceAutopilot(P, gains, n)
    worst_m = worst_n = 0.0
    arrivals = 0
    for _ in range(samples):
        waypoints = fast.positions + rng.uniform(-40.0, 40.0, (n, 2)) * rng.choice([0.1, 1.0], (n, 1))
        speeds = rng.uniform(0.0, 1.5, n)
        active = rng.random(n) > 0.15
        for _ in range(32):
            left, right = autopilot.command(fast, waypoints, speeds, dt, active=active)
            ref_left, ref_right = reference.command(ref_state, waypoints, speeds, dt, active)
            worst_n = max(worst_n, float(np.max(np.abs(np.r_[left - ref_left, right - ref_right]))))
            arrivals += int(np.sum(active & ~autopilot.last_active))
            fast = step(fast, left, right, dt)
            ref_state = step(ref_state, ref_left, ref_right, dt)
            worst_m = max(worst_m, float(np.max(np.abs(fast.positions - ref_state.positions))))
    assert arrivals > 0                                # the arrival radius was exercised
    assert worst_m <= 1e-9
    assert worst_n <= 1e-9


def test_reset_of_some_boats_by_index_and_mask():
    state = VesselState.initial(np.zeros((3, 2)), 0.0, surge_mps=0.3)
    far = np.tile([100.0, 40.0], (3, 1))
    wound, fresh = Autopilot(P, n=3), Autopilot(P, n=3)
    for _ in range(20):
        wound.command(state, far, 1.0, 0.1)
    wound.reset(1)
    wound.reset(np.array([False, False, True]))
    left, right = wound.command(state, far, 1.0, 0.1)   # default gains: no derivative memory
    ref_left, ref_right = fresh.command(state, far, 1.0, 0.1)
    np.testing.assert_array_equal(left[1:], ref_left[1:])
    np.testing.assert_array_equal(right[1:], ref_right[1:])
    assert left[0] != ref_left[0]                   # boat 0 kept its integrators


def test_flying_the_boats_does_not_import_python_control():
    # python-control (with scipy.signal) costs ~0.9 s of every simulate command's start-up;
    # only the loop analysis needs it
    code = ("import sys, numpy as np\n"
            "from mpc_track.models.autopilot import Autopilot\n"
            "from mpc_track.models.vessel import VesselState, step\n"
            "s = VesselState.initial(np.zeros((2, 2)))\n"
            "left, right = Autopilot(n=2).command(s, [[50.0, 0.0]] * 2, 1.0, 0.25)\n"
            "step(s, left, right, 0.25)\n"
            "print('control' in sys.modules, 'scipy.signal' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert done.stdout.split() == ["False", "False"]


# --- loop analysis ------------------------------------------------------------------------
@pytest.mark.parametrize("dt", [0.0, 0.1, ANALYSIS_SAMPLE_TIME_S])
def test_margins_meet_the_design_bounds(dt):
    margins = stability_margins(P, DEFAULT_GAINS, sample_time_s=dt)
    assert set(margins) == {"yaw_rate", "heading", "speed"}
    for m in margins.values():
        assert m.phase_margin_deg >= MIN_PHASE_MARGIN_DEG, m
        assert m.gain_margin_db >= MIN_GAIN_MARGIN_DB, m        # inf passes
        assert math.isfinite(m.settling_time_s) and m.settling_time_s < 6.0, m
        assert m.overshoot_pct < 25.0, m


def test_yaw_rate_margin_matches_closed_form():
    # PI zero on the yaw pole ⇒ L(s) = l K_p e^{−sT/2} / (I s): crossover ω_c = l K_p / I and
    # phase margin 90° − ω_c T/2 (the hold delay)
    wc = P.lever_arm_m * DEFAULT_GAINS.yaw_rate.kp / P.yaw_inertia_kgm2
    for dt in (0.0, 0.1, 0.25):
        gm, pm, _, wcp = control.margin(yaw_rate_loop(sample_time_s=dt).open_loop)
        assert wcp == pytest.approx(wc, rel=1e-6)
        assert pm == pytest.approx(90.0 - math.degrees(wc * dt / 2), abs=0.05)


def test_speed_loop_is_linearised_with_the_drag_slope():
    # d(½ρCA u²)/du at u₀ = ρ CA u₀, so the plant's DC gain is 1/(ρ CA u₀)
    loop = speed_loop(speed_mps=1.0, sample_time_s=0.0)
    plant = control.minreal(loop.open_loop / control.tf([DEFAULT_GAINS.speed.kp,
                                                         DEFAULT_GAINS.speed.ki], [1, 0]),
                            verbose=False)
    assert control.dcgain(plant) == pytest.approx(1 / (1000.0 * P.drag_area_m2), rel=1e-9)


@pytest.mark.parametrize("dt", [0.05, 0.1])
@pytest.mark.parametrize("cruise", [0.0, 1.0])
def test_linear_heading_step_matches_nonlinear_simulation(dt, cruise):
    step_rad = math.radians(10.0)
    state = VesselState.initial(np.zeros((1, 2)), 0.0, surge_mps=cruise)
    far = [[1e4 * math.cos(step_rad), 1e4 * math.sin(step_rad)]]    # bearing ≈ constant
    trace, _ = simulate(state, Autopilot(P, n=1), far, cruise, dt, 15.0)
    psi = np.array([s.headings_rad[0] for s in trace])
    t = dt * np.arange(len(trace))
    closed = heading_loop(sample_time_s=dt).closed_loop
    linear = control.step_response(closed, t).outputs * step_rad
    assert np.max(np.abs(psi - linear)) < 0.05 * step_rad
    info_lin = control.step_info(closed)
    info_sim = control.step_info(psi, t, final_output=step_rad)
    assert info_sim["SettlingTime"] == pytest.approx(info_lin["SettlingTime"], rel=0.15)
    assert psi[-1] == pytest.approx(step_rad, rel=1e-3)


@pytest.mark.parametrize("dt", [0.05, 0.1])
def test_linear_speed_step_matches_nonlinear_simulation(dt):
    # The surge time constant at 1 m/s is only M/(ρCA u₀) ≈ 0.19 s, comparable to dt, so the
    # half-sample hold delay is a rough model over the first samples; after 1 s the linear
    # model must agree closely.
    u0, du = 1.0, 0.05
    state = VesselState.initial(np.zeros((1, 2)), 0.0, surge_mps=u0)
    trace, _ = simulate(state, Autopilot(P, n=1), [[1e4, 0.0]], u0 + du, dt, 30.0)
    u = np.array([s.surge_mps[0] for s in trace]) - u0
    t = dt * np.arange(len(trace))
    linear = control.step_response(speed_loop(speed_mps=u0, sample_time_s=dt).closed_loop,
                                   t).outputs * du
    error = np.abs(u - linear)
    assert error.max() < 0.3 * du
    assert error[t >= 1.0].max() < 0.01 * du
    assert u[-1] == pytest.approx(du, rel=1e-3)


def test_full_pid_gains_still_reach_the_waypoint_and_are_analysable():
    # exercise the integral and derivative paths the default gains leave at zero
    gains = AutopilotGains(
        heading=PidGains(kp=0.8, ki=0.05, kd=0.1),
        yaw_rate=PidGains(kp=27.0, ki=30.0, kd=1.0, derivative_filter_s=0.05),
        speed=PidGains(kp=20.0, ki=20.0, kd=1.0, derivative_filter_s=0.05),
    )
    headings = np.array([math.pi, math.pi / 2, 0.0])
    state = VesselState.initial(np.zeros((3, 2)), headings)
    trace, _ = simulate(state, Autopilot(P, gains, 3), np.tile([80.0, 0.0], (3, 1)), 1.0, 0.1,
                        110.0)
    assert np.all(np.linalg.norm(trace[-1].positions - [80.0, 0.0], axis=1) < 5.0)
    for m in stability_margins(P, gains, sample_time_s=0.1).values():
        assert m.phase_margin_deg >= MIN_PHASE_MARGIN_DEG and m.gain_margin_db >= MIN_GAIN_MARGIN_DB
