"""``irpo/Attitude-v0``: steer an F-16's velocity vector to a goal (paper App. C.3).

The aircraft starts trimmed in level flight at 5000 m and 200 m/s, heading north. A goal is a
velocity vector ``g = (v_g, mu_g, chi_g)``: true airspeed (m/s), flight-path angle (deg, climb
positive) and ground-track azimuth (deg, 0 = north, 90 = east), in the units of
``datasets/attitude.toml``. The agent acts at 10 Hz over JSBSim's 120 Hz FDM
(:mod:`irpo_train.tasks.jsbsim_f16`, where every JSBSim call lives).

Observation (a dict, float32):

- ``observation`` = (φ/180, θ/90, ψ/180, (v − 200)/100, μ/90, χ/180, p/π, (h − 5000)/1000) with
  roll φ, pitch θ, heading ψ, μ and χ in degrees, v in m/s, body roll rate p in rad/s and
  altitude h in m: zero at the start state, ±1 for a half turn, 100 m/s or 1 km.
- ``achieved_goal`` = (v, μ, χ) and ``desired_goal`` = (v_g, μ_g, χ_g), unscaled.

Action in [-1, 1]^4: aileron, elevator (negative = pull), rudder, throttle; the throttle maps to
JSBSim's ``fcs/throttle-cmd-norm`` = (a + 1)/2, so a = 0 is full military power and a = 1 full
afterburner (trim ≈ -0.44).

Reward (the authors' code, a form of paper Eq. 10 with w_v = w_d = 0.5)::

    r = -0.5 * (angle / 180) ** 0.5 - 0.5 * min(|v - v_g| / 100, 1) ** 0.5

with ``angle`` the angle in degrees between the current velocity vector and the goal's.
Success: over the last second (the last 10 agent steps, a full window), the mean of |v - v_g| is
below 10 m/s and the mean angle below 3°. An episode terminates on success, on a crash (altitude
below ``CRASH_ALTITUDE`` or the FDM failing) or on an extreme state (see :func:`extreme_state`);
``info["termination"]`` names which ("success", "crash", "extreme_state"; None while flying) and
``info["is_success"]`` is set on every step. ``irpo/Attitude-v0`` truncates at 400 steps.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from irpo_data.base.errors import InvalidData
from irpo_data.task.card import load_task
from irpo_data.task.rules import reward_from_errors, success_rule, velocity_angle
from irpo_train.tasks.jsbsim_f16 import (
    F16,
    FDM_HZ,
    FDMError,
    FlightState,
    Reading,
    wrap_deg,
)
from irpo_train.tasks.scalar_rules import (
    Direction,
    angle_to,
    goal_direction,
    reward_of,
)

AGENT_HZ = 10
FDM_STEPS = FDM_HZ // AGENT_HZ
START_ALTITUDE = 5000.0
START_SPEED = 200.0

SUCCESS_RULE = success_rule(load_task("attitude"))
"""The card's ``[success]`` (:mod:`irpo_data.task.rules`), which ``irpo-data relabel`` reads too."""
SUCCESS_WINDOW = SUCCESS_RULE.window
"""Agent steps averaged for success: one second."""
SUCCESS_SPEED_ERROR = SUCCESS_RULE.speed_tolerance
SUCCESS_ANGLE = SUCCESS_RULE.angle_tolerance

CRASH_ALTITUDE = 10.0
"""Metres above sea level (the terrain's height) below which the aircraft has crashed."""
SPEED_LIMITS = (50.0, 500.0)
ROLL_RATE_LIMIT = 2 * np.pi
ALTITUDE_LIMIT = 20000.0

# observation = (raw - OBS_OFFSET) / OBS_SCALE
OBS_OFFSET = np.array([0, 0, 0, START_SPEED, 0, 0, 0, START_ALTITUDE])
OBS_SCALE = np.array([180, 90, 180, 100, 90, 180, np.pi, 1000])
_RAW_LOW = np.array([-180, -90, -180, 0, -90, -180, -2 * ROLL_RATE_LIMIT, 0])
_RAW_HIGH = np.array([180, 90, 180, 2 * SPEED_LIMITS[1], 90, 180, 2 * ROLL_RATE_LIMIT,
                      2 * ALTITUDE_LIMIT])
GOAL_LOW = np.array([0.0, -90.0, -180.0])
GOAL_HIGH = np.array([2 * SPEED_LIMITS[1], 90.0, 180.0])
_OBS_TERMS = tuple(a.astype(np.float64).tolist() for a in (_RAW_LOW, _RAW_HIGH, OBS_OFFSET,
                                                             OBS_SCALE))
_GOAL_LOW, _GOAL_HIGH = GOAL_LOW.tolist(), GOAL_HIGH.tolist()


def velocity_direction(mu: np.ndarray, chi: np.ndarray) -> np.ndarray:
    """Unit vectors (..., 3) in north-east-down axes of flight-path angles ``mu`` and azimuths
    ``chi`` (deg): ``(cos μ cos χ, cos μ sin χ, -sin μ)``."""
    mu, chi = np.radians(mu), np.radians(chi)
    return np.stack([np.cos(mu) * np.cos(chi), np.cos(mu) * np.sin(chi), -np.sin(mu)], -1)


def attitude_reward(achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
    """``r = -0.5 (angle/180)^0.5 - 0.5 min(|v - v_g|/100, 1)^0.5`` of (..., 3) arrays
    (v, μ, χ); a float for one pair, an array for a batch (HER-style)."""
    a, g = np.asarray(achieved_goal, np.float64), np.asarray(desired_goal, np.float64)
    angle = velocity_angle(a[..., 1], a[..., 2], g[..., 1], g[..., 2])
    return reward_from_errors(angle, a[..., 0] - g[..., 0])


def extreme_state(s: FlightState) -> bool:
    """True when the aircraft leaves the envelope the task is about: airspeed outside
    ``SPEED_LIMITS`` (m/s), |p| above ``ROLL_RATE_LIMIT`` (rad/s, a departure) or altitude above
    ``ALTITUDE_LIMIT`` (m)."""
    return _leaves_envelope(s.v, s.p, s.h)


def _leaves_envelope(v: float, p: float, h: float) -> bool:
    """:func:`extreme_state` of the airspeed, roll rate and altitude."""
    return not SPEED_LIMITS[0] <= v <= SPEED_LIMITS[1] or abs(p) > ROLL_RATE_LIMIT \
        or h > ALTITUDE_LIMIT


def raw_observation(s: FlightState) -> np.ndarray:
    """(φ, θ, ψ, v, μ, χ, p, h) in deg, deg, deg, m/s, deg, deg, rad/s, m."""
    return np.array([s.phi, s.theta, s.psi, s.v, s.mu, s.chi, s.p, s.h])


def scale_observation(raw: np.ndarray) -> np.ndarray:
    """``(raw - OBS_OFFSET) / OBS_SCALE``, clipped to the observation space, as float32."""
    raw = np.clip(raw, _RAW_LOW, _RAW_HIGH)
    return ((raw - OBS_OFFSET) / OBS_SCALE).astype(np.float32)


def unscale_observation(obs: np.ndarray) -> np.ndarray:
    """The inverse of :func:`scale_observation` (within its clipping)."""
    return np.asarray(obs, np.float64) * OBS_SCALE + OBS_OFFSET


class AttitudeEnv(gym.Env):
    """The F-16 velocity-vector task; see the module docstring for spaces, reward and ends.

    ``reset(options={"goal": (v_g, mu_g, chi_g)})`` flies to that goal (``"heading": deg``
    starts on another heading than north, for experiments: ``relabel`` relies on the dynamics
    not depending on it); without options the goal is a grid cell of
    ``datasets/attitude.toml`` drawn from the env's seeded generator.
    """

    metadata: dict[str, Any] = {"render_modes": [], "render_fps": AGENT_HZ}

    def __init__(self, start_altitude: float = START_ALTITUDE, start_speed: float = START_SPEED,
                 free_flight: bool = False) -> None:
        """``start_altitude`` (m) and ``start_speed`` (m/s) of the trimmed start: the task's are
        5000 m and 200 m/s; other values are for tests and experiments. ``free_flight``: never
        end on success (play data: only a crash or an extreme state ends the flight)."""
        self.start_altitude, self.start_speed = float(start_altitude), float(start_speed)
        self.free_flight = bool(free_flight)
        self.card = load_task("attitude")
        obs_low, obs_high = scale_observation(_RAW_LOW), scale_observation(_RAW_HIGH)
        goal = spaces.Box(GOAL_LOW.astype(np.float32), GOAL_HIGH.astype(np.float32),
                          dtype=np.float32)
        self.observation_space = spaces.Dict({
            "observation": spaces.Box(obs_low, obs_high, dtype=np.float32),
            "achieved_goal": goal,
            "desired_goal": goal,
        })
        self.action_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.f16 = F16()
        self.goal = np.array([START_SPEED, 0.0, 0.0])
        self._reading: Reading | None = None
        # the success window: |v - v_g| and the angle of the last SUCCESS_WINDOW steps
        self._speed_errors: deque[float] = deque(maxlen=SUCCESS_WINDOW)
        self._angles: deque[float] = deque(maxlen=SUCCESS_WINDOW)
        self._goal_key = b""
        self._goal_terms_: tuple[float, Direction, list] = (START_SPEED, (1.0, 0.0, 0.0), [])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and options.get("goal") is not None:
            goal = np.asarray(options["goal"], np.float64).reshape(-1)
            if goal.shape != (3,) or not np.isfinite(goal).all() or (goal < GOAL_LOW).any() \
                    or (goal > GOAL_HIGH).any():
                raise InvalidData(f"attitude goal must be finite (v m/s, mu deg, chi deg) within "
                                  f"{GOAL_LOW.tolist()}..{GOAL_HIGH.tolist()}, got {goal}")
        else:
            grid = self.card.grid
            goal = grid.centers(np.array([self.np_random.integers(grid.size)]))[0]
        self.goal = goal
        heading = float((options or {}).get("heading", 0.0))
        self.f16.reset(h=self.start_altitude, v=self.start_speed, psi=heading)
        self._reading = self.f16.read()
        self._speed_errors.clear()
        self._angles.clear()
        difficulty = self.card.difficulty(goal)
        info = {"is_success": False, "termination": None,
                "difficulty": float(difficulty[0]) if difficulty is not None else None}
        return self._obs(self._reading, self._goal_terms()[2]), info

    def step(self, action: np.ndarray
             ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if self._reading is None:
            raise RuntimeError("AttitudeEnv.reset() must be called before step()")
        # set_controls clips each command; clipping a[3] first would not change the throttle.
        # A float array's tolist() gives the floats np.asarray(action, np.float64) holds.
        if type(action) is np.ndarray and action.dtype.kind == "f":
            a = action.tolist()
        else:
            a = np.asarray(action, np.float64).tolist()
        self.f16.set_controls(a[0], a[1], a[2], (a[3] + 1.0) / 2.0)
        termination = None
        try:
            reading = self._reading = self.f16.advance(FDM_STEPS)
        except FDMError:
            termination = "crash"  # keeps the last finite state for the observation
            reading = self._reading
        _, _, _, v, mu, chi, p, h = reading[:8]
        goal_speed, direction, goal = self._goal_terms()
        angle = angle_to(mu, chi, direction)  # = velocity_angle(mu, chi, μ_g, χ_g)
        speed_error = abs(v - goal_speed)
        reward = reward_of(angle, speed_error)  # = attitude_reward(state, goal)
        speed_error = np.float64(speed_error)  # the type |v - goal[0]| has
        self._speed_errors.append(speed_error)
        self._angles.append(angle)
        if termination is None:
            if h < CRASH_ALTITUDE:
                termination = "crash"
            elif _leaves_envelope(v, p, h):
                termination = "extreme_state"
            elif not self.free_flight and self._success():
                termination = "success"
        info = {"is_success": termination == "success", "termination": termination,
                "speed_error": speed_error, "angle": angle}
        return self._obs(reading, goal), reward, termination is not None, False, info

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray,
                       info: Any = None) -> np.ndarray:
        """The step reward of (batches of) goals, as for HER: :func:`attitude_reward`."""
        return attitude_reward(achieved_goal, desired_goal)

    def _success(self) -> bool:
        if len(self._angles) < SUCCESS_WINDOW:
            return False
        dv = sum(self._speed_errors) / SUCCESS_WINDOW
        angle = sum(self._angles) / SUCCESS_WINDOW
        return dv < SUCCESS_SPEED_ERROR and angle < SUCCESS_ANGLE

    def _goal_terms(self) -> tuple[float, Direction, list]:
        """The goal's speed, direction (:func:`goal_direction`) and values as floats, computed
        again whenever ``self.goal`` holds other values."""
        key = self.goal.tobytes()
        if key != self._goal_key:
            values = self.goal.tolist()
            v_g, mu_g, chi_g = values
            self._goal_key = key
            self._goal_terms_ = (v_g, goal_direction(mu_g, chi_g), values)
        return self._goal_terms_

    def _obs(self, reading: Reading, goal: list) -> dict[str, np.ndarray]:
        """``scale_observation(raw_observation(s))``, ``np.clip([v, μ, χ], GOAL_LOW, GOAL_HIGH)``
        and the goal (``self.goal.astype(np.float32)``), of the state ``s`` of ``reading``, as
        float32: the same operations on Python floats (numpy's cost is per call on arrays this
        small, most of it in the first call after the FDM's steps, where the caches are cold),
        the three arrays made the same way."""
        scaled, achieved = [], []
        for x, low, high, offset, scale in zip(reading[:8], *_OBS_TERMS, strict=True):
            # np.clip by arrays of bounds, inline (11 times a step): NaN stays NaN, a value
            # equal to a bound gives the bound (-0.0 clipped to [0, ...] gives 0.0)
            if x == x:
                x = x if x > low else low
                x = x if x < high else high
            scaled.append((x - offset) / scale)
        for x, low, high in zip(reading[3:6], _GOAL_LOW, _GOAL_HIGH, strict=True):
            if x == x:
                x = x if x > low else low
                x = x if x < high else high
            achieved.append(x)
        return {"observation": np.array(scaled, np.float32),
                "achieved_goal": np.array(achieved, np.float32),
                "desired_goal": np.array(goal, np.float32)}


G0 = 9.80665
"""Standard gravity, m/s²."""


@dataclass(frozen=True)
class PIDGains:
    """Gains of :class:`AttitudePID` (deg, s, m/s, g). Defaults were tuned by hand on a seeded
    sample of the grid (``bench/demonstrators.py``)."""

    k_mu: float = 0.5          # flight-path rate command per degree of μ error, 1/s
    mu_rate_max: float = 10.0  # deg/s
    k_chi: float = 0.5         # turn-rate command per degree of χ error, 1/s
    chi_rate_max: float = 15.0  # deg/s
    phi_max: float = 80.0      # bank limit, deg
    lift_eps: float = 0.5      # floor of the vertical demand when choosing the bank, g
    n_min: float = -2.0        # load-factor command limits, g
    n_max: float = 7.0
    q_unit: float = 25.0       # pitch rate of a unit elevator command (feed-forward), deg/s
    kp_n: float = 0.05         # elevator per g of load-factor error
    ki_n: float = 0.1          # elevator per g·s
    k_phi: float = 2.0         # roll-rate command per degree of bank error, 1/s
    p_unit: float = 150.0      # roll rate of a unit aileron command, deg/s
    throttle_trim: float = 0.28
    k_throttle_climb: float = 1.0  # throttle feed-forward per unit sin μ_g
    kp_v: float = 0.02         # throttle per m/s of speed error
    ki_v: float = 0.002        # throttle per m
    k_energy: float = 0.5      # extra climb per m/s of excess speed beyond the dead zone, deg
    energy_dead_zone: float = 5.0  # m/s
    energy_bias_max: float = 20.0  # deg


class AttitudePID:
    """The attitude demonstrator D_E: a cascaded PID on the velocity vector, from observations.

    Outer loops turn the goal errors into rates of the velocity vector, with an energy trade
    (excess speed raises the flight-path command, a lack of it lowers it)::

        μ_c  = μ_g + clip(k_e · sign(Δv) · max(|Δv| − dz, 0), ±b),   Δv = v − v_g
        μ̇_c  = clip(k_μ (μ_c − μ), ±μ̇_max),   χ̇_c = clip(k_χ wrap(χ_g − χ), ±χ̇_max)

    The lift must supply the acceleration a = (v cos μ χ̇_c / g, cos μ + v μ̇_c / g) (horizontal,
    vertical, in g); the bank command points the lift at it and the load-factor command is its
    projection on the current lift direction::

        φ_c = clip(atan2(a_h, max(a_v, ε)), ±φ_max),   n_c = a_h sin φ + a_v cos φ

    Inner loops: aileron = k_φ (φ_c − φ) / p_unit (the F-16's aileron commands roll rate);
    elevator = −(q_ff / q_unit + k_pn e_n + k_in ∫e_n) with q_ff = g (n_c − cos μ cos φ) / v and
    e_n = n_c − n̂, where n̂ is estimated from the finite differences of μ and χ; throttle =
    trim + k_climb sin μ_g + PI(v_g − v) with anti-windup; rudder 0. No speed brake, no planning:
    the controller fails where the goal cannot be held in steady flight, such as slow steep dives
    (speed builds up until the ground) and fast steep climbs (speed bleeds off).
    """

    def __init__(self, gains: PIDGains | None = None) -> None:
        self.gains = gains or PIDGains()
        self.dt = 1.0 / AGENT_HZ
        self.reset()

    def reset(self) -> None:
        """Clear the integrators and the finite-difference memory (call at each episode start)."""
        self._prev: tuple[float, float] | None = None
        self._int_n = 0.0
        self._int_v = 0.0

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The action (aileron, elevator, rudder, throttle) in [-1, 1]^4, float32."""
        k, dt = self.gains, self.dt
        phi, _, _, v, mu, chi, _, _ = unscale_observation(obs["observation"])
        v_g, mu_g, chi_g = np.asarray(obs["desired_goal"], np.float64)
        mu_rate = 0.0 if self._prev is None else (mu - self._prev[0]) / dt
        chi_rate = 0.0 if self._prev is None else wrap_deg(chi - self._prev[1]) / dt
        self._prev = (mu, chi)
        c_mu = np.cos(np.radians(mu))
        c_phi, s_phi = np.cos(np.radians(phi)), np.sin(np.radians(phi))
        n_est = ((c_mu + v * np.radians(mu_rate) / G0) * c_phi
                 + v * c_mu * np.radians(chi_rate) / G0 * s_phi)

        dv = v - v_g
        bias = np.clip(k.k_energy * np.sign(dv) * max(abs(dv) - k.energy_dead_zone, 0.0),
                       -k.energy_bias_max, k.energy_bias_max)
        mu_c = np.clip(mu_g + bias, -88.0, 88.0)
        mu_rate_c = np.clip(k.k_mu * (mu_c - mu), -k.mu_rate_max, k.mu_rate_max)
        chi_rate_c = np.clip(k.k_chi * wrap_deg(chi_g - chi), -k.chi_rate_max, k.chi_rate_max)
        a_v = c_mu + v * np.radians(mu_rate_c) / G0
        a_h = v * c_mu * np.radians(chi_rate_c) / G0
        phi_c = np.clip(np.degrees(np.arctan2(a_h, max(a_v, k.lift_eps))), -k.phi_max, k.phi_max)
        n_c = np.clip(a_v * c_phi + a_h * s_phi, k.n_min, k.n_max)

        q_ff = np.degrees(G0 * (n_c - c_mu * c_phi) / max(v, SPEED_LIMITS[0]))
        e_n = n_c - n_est
        self._int_n = float(np.clip(self._int_n + e_n * dt, -5.0, 5.0))
        elevator = -(q_ff / k.q_unit + k.kp_n * e_n + k.ki_n * self._int_n)
        aileron = k.k_phi * wrap_deg(phi_c - phi) / k.p_unit

        e_v = v_g - v
        throttle = (k.throttle_trim + k.k_throttle_climb * np.sin(np.radians(mu_g))
                    + k.kp_v * e_v + k.ki_v * self._int_v)
        if 0.0 < throttle < 1.0 or throttle * e_v < 0:  # anti-windup: hold the integral when
            self._int_v += e_v * dt                      # saturated in the error's direction
        throttle = np.clip(throttle, 0.0, 1.0)
        action = np.array([aileron, elevator, 0.0, 2.0 * throttle - 1.0])
        return np.clip(action, -1.0, 1.0).astype(np.float32)



@dataclass(frozen=True)
class PlayScript:
    """How :class:`AttitudePlay` flies: what it commands, how long it holds a command once it has
    reached it (s), how long it tries to reach one, and the stick noise."""

    hold: tuple[float, float] = (3.0, 20.0)     # a reached command is held this long, uniform, s
    approach_timeout: float = 45.0              # a command not reached within this is given up, s
    cruise_probability: float = 0.35            # the next command is a return to cruise
    speed: tuple[float, float] = (130.0, 290.0)  # m/s
    climb: tuple[float, float] = (-35.0, 35.0)   # flight-path angle, deg
    turn: tuple[float, float] = (-150.0, 150.0)  # change of track from the current one, deg
    altitude_band: tuple[float, float] = (4200.0, 5800.0)  # outside it, climb back toward 5000 m
    stick_noise: float = 0.02                   # std of the noise on the three sticks
    noise_time: float = 0.5                     # its correlation time, s


@dataclass
class Hold:
    """One command of a flight: chosen at ``chosen`` (agent step), reached at ``reached`` (the
    card's success rule first held: the 1-s means of the speed error and of the angle to the
    commanded velocity vector within tolerance), then held for ``hold_steps`` steps within that
    rule, released at ``released``; a command not reached in time has ``reached`` None."""

    command: tuple[float, float, float]
    chosen: int
    hold_steps: int
    reached: int | None = None
    released: int | None = None
    held: int = 0
    """Steps since it was reached."""
    out: int = 0
    """Steps in a row outside the rule since it was reached."""
    lost: bool = False
    """Released before its time: out of the rule for longer than :data:`LOST_HOLD_STEPS`, or
    leaving the altitude band."""


LOST_HOLD_STEPS = 2 * AGENT_HZ
"""Steps in a row outside the success rule after which a held command counts as lost."""


class AttitudePlay:
    """A stand-in for human play data (paper §5.6, App. G.3.1): free flight that is aimed at no
    goal of the task, flown as a pilot flies. The PID (:class:`AttitudePID`) is given a
    velocity-vector command, flies to it, holds it for a drawn time once there (the card's
    success rule first met: seconds of holding, not of trying), then takes the next command: a
    share of them a return to cruise (200 m/s, level, on the current track), the rest a new
    speed, climb and turn. A command not reached within ``approach_timeout`` is given up. A
    command chosen outside ``altitude_band`` climbs or dives back toward it. Stick noise (an
    Ornstein–Uhlenbeck process on aileron, elevator and rudder) stands for a hand on the stick.
    ``holds`` lists every command with when it was reached and released (:class:`Hold`); a hold
    out of the rule for over two seconds, or leaving the band, is cut short.

    Seeded: ``AttitudePlay(seed)`` flies the same commands and noise every time. Record its
    flights with ``irpo-data rollout --actor play --episodes N --seconds S`` and turn them into
    demonstrations with ``irpo-data relabel``."""

    step_seconds = 1.0 / AGENT_HZ
    start_goal = (START_SPEED, 0.0, 0.0)
    """The goal the env is reset to: the start state itself (play is aimed at no goal)."""

    def __init__(self, seed: int = 0, script: PlayScript | None = None) -> None:
        self.script = script or PlayScript()
        self.seed = seed
        self.pid = AttitudePID()
        self.reset()

    @staticmethod
    def make_env() -> AttitudeEnv:
        """The env it flies in: the task's, without the success ending or the time limit."""
        return AttitudeEnv(free_flight=True)

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.pid.reset()
        self.command: np.ndarray | None = None
        self.noise = np.zeros(3)
        self.holds: list[Hold] = []
        self.step = 0
        self._window: deque = deque(maxlen=SUCCESS_WINDOW)

    @property
    def commands(self) -> list[tuple[float, ...]]:
        return [h.command for h in self.holds]

    def _next_command(self, v: float, mu: float, chi: float, h: float) -> np.ndarray:
        sc, rng = self.script, self.rng
        if rng.random() < sc.cruise_probability:
            command = np.array([START_SPEED, 0.0, chi])
        else:
            climb = rng.uniform(*sc.climb)
            if h < sc.altitude_band[0]:
                climb = abs(climb)
            elif h > sc.altitude_band[1]:
                climb = -abs(climb)
            command = np.array([rng.uniform(*sc.speed), climb,
                                wrap_deg(chi + rng.uniform(*sc.turn))])
        hold_steps = max(1, round(rng.uniform(*sc.hold) * AGENT_HZ))
        self.holds.append(Hold(tuple(float(x) for x in command), self.step, hold_steps))
        self._window.clear()
        return command

    def _within_rule(self, v: float, mu: float, chi: float) -> bool:
        """The card's success rule on the last second, toward the current command."""
        command = self.command
        angle = float(velocity_angle(mu, chi, command[1], command[2]))
        self._window.append((abs(v - command[0]), angle))
        if len(self._window) < SUCCESS_WINDOW:
            return False
        dv, da = np.mean(self._window, axis=0)
        return bool(dv < SUCCESS_SPEED_ERROR and da < SUCCESS_ANGLE)

    def _advance(self, v: float, mu: float, chi: float, h: float) -> None:
        """Reach, hold or give up the current command; take the next one when it is done."""
        if self.command is not None:
            hold, sc = self.holds[-1], self.script
            within = self._within_rule(v, mu, chi)
            if hold.reached is None and within:
                hold.reached = self.step
            if hold.reached is not None:
                hold.held += 1
                hold.out = 0 if within else hold.out + 1
                done = hold.held >= hold.hold_steps
                if hold.out > LOST_HOLD_STEPS:  # lost it: a pilot takes the next command
                    done, hold.lost = True, True
            else:
                done = (self.step - hold.chosen) >= sc.approach_timeout * AGENT_HZ
            low, high = sc.altitude_band
            if (h < low and self.command[1] < 0) or (h > high and self.command[1] > 0):
                done, hold.lost = True, hold.reached is not None  # back toward the band
            if done:
                hold.released = self.step
        if self.command is None or self.holds[-1].released is not None:
            self.command = self._next_command(v, mu, chi, h)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The action in [-1, 1]^4 (float32) toward the current command, with stick noise."""
        _, _, _, v, mu, chi, _, h = unscale_observation(obs["observation"])
        self._advance(*(float(x) for x in obs["achieved_goal"]), h)  # (v, μ, χ), as the env's
        self.step += 1
        action = self.pid({**obs, "desired_goal": self.command.astype(np.float32)})
        sc, dt = self.script, 1.0 / AGENT_HZ
        self.noise += (-self.noise * dt / sc.noise_time
                       + sc.stick_noise * np.sqrt(2 * dt / sc.noise_time)
                       * self.rng.standard_normal(3))
        action[:3] += self.noise.astype(np.float32)
        return np.clip(action, -1.0, 1.0).astype(np.float32)
