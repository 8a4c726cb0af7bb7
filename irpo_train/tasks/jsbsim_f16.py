"""The JSBSim F-16 flight dynamics model: every JSBSim call of irpo-data lives in this module.

:class:`F16` wraps one ``jsbsim.FGFDMExec``: it loads ``f16`` from the data root that ships with
the ``jsbsim`` wheel, runs the FDM at 120 Hz, starts it trimmed in straight and level flight, sets
the four normalised commands and reads the state in SI units and degrees.

Facts this module relies on (jsbsim 1.3.3, measured on this project's machines):

- Trim recipe: ``ic/h-sl-ft``, ``ic/vt-fps``, ``ic/psi-true-deg``, ``ic/gamma-deg`` = 0,
  ``propulsion/set-running`` = -1, ``gear/gear-cmd-norm`` = 0, ``run_ic()``, then
  ``simulation/do_simple_trim`` = 1 (``simulation/trim-completed`` = 1; at 5000 m and 200 m/s
  α ≈ 1.9°, throttle ≈ 0.28). The trim leaves the elevator trim in ``fcs/pitch-trim-cmd-norm``
  (≈ -0.075), which is kept, so an elevator command of 0 holds the trimmed flight path.
- The fly-by-wire controls: aileron is a roll-rate command (~150°/s per unit); elevator is mostly a
  pitch-rate command, negative = pull, clipped to [-1, 0.44]; ``fcs/throttle-pos-norm`` is twice
  ``fcs/throttle-cmd-norm``: a command of 0.5 is full military power, above it afterburner.
- ``flight-path/psi-gt-rad`` is in [0, 2π); :meth:`F16.state` wraps it to χ in [-180, 180).

A fresh ``FGFDMExec`` is built on every :meth:`F16.reset` (40 ms or more here: 13 ms to load the
model, 27 ms to trim), so an episode never depends on the episodes flown before it.

Each reset looks the property nodes of the commands and of the state up once; every step then
sets and reads them through the nodes (``FGPropertyNode.set_double_value`` and
``get_double_value``), not through ``fdm["name"]``, which finds the node by its path each time.
The values are the same: both set and read the one node.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jsbsim

FT = 0.3048
"""Metres per foot."""

FDM_HZ = 120
"""Rate of the flight dynamics model (``set_dt(1 / FDM_HZ)``)."""


class FDMError(RuntimeError):
    """The FDM stopped (``run()`` returned False), failed to trim or gave a non-finite state."""


@dataclass(frozen=True)
class FlightState:
    """One reading of the aircraft state.

    Angles in degrees: ``phi`` roll, ``theta`` pitch, ``psi`` heading (all Euler angles, ``phi`` and
    ``psi`` in [-180, 180)), ``mu`` flight-path angle (climb positive), ``chi`` ground-track azimuth
    in [-180, 180) (0 = north, 90 = east). ``v`` true airspeed (m/s), ``p`` body roll rate (rad/s),
    ``h`` altitude above sea level (m), ``v_ned`` inertial velocity (north, east, down) in m/s.
    """

    phi: float
    theta: float
    psi: float
    v: float
    mu: float
    chi: float
    p: float
    h: float
    v_ned: tuple[float, float, float]

    def is_finite(self) -> bool:
        values = (self.phi, self.theta, self.psi, self.v, self.mu, self.chi, self.p, self.h)
        return all(map(math.isfinite, values + self.v_ned))


Reading = tuple[float, ...]
"""A :class:`FlightState`'s values as one flat tuple, ``v_ned`` spread: (φ, θ, ψ, v, μ, χ, p, h,
v_north, v_east, v_down). :meth:`F16.advance` returns it, so that the env's step builds no
dataclass."""


def flight_state(reading: Reading) -> FlightState:
    """The :class:`FlightState` of a :data:`Reading`."""
    return FlightState(*reading[:8], reading[8:])


def wrap_deg(angle: float) -> float:
    """An angle in degrees wrapped to [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


def clip(x: float, low: float, high: float) -> float:
    """``float(np.clip(x, low, high))`` for one number and scalar bounds, without numpy's cost on
    scalars (about 15 µs a call): NaN stays NaN, and a value equal to a bound stays itself (-0.0
    within [0, 1] too), as numpy's."""
    x = float(x)
    if x != x:
        return x
    x = x if x >= low else low
    return x if x <= high else high


COMMANDS = ("fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm",
            "fcs/throttle-cmd-norm")
"""The four command properties :meth:`F16.set_controls` sets, in its arguments' order."""
STATE = ("attitude/phi-deg", "attitude/theta-deg", "attitude/psi-deg", "velocities/vt-fps",
         "flight-path/gamma-deg", "flight-path/psi-gt-rad", "velocities/p-rad_sec",
         "position/h-sl-meters", "velocities/v-north-fps", "velocities/v-east-fps",
         "velocities/v-down-fps")
"""The properties :meth:`F16.state` reads, in the order it reads them."""


NOT_RESET = "F16.reset() must be called before flying"


class F16:
    """One JSBSim F-16, trimmed on :meth:`reset`, stepped at ``FDM_HZ``.

    ``f16 = F16(); f16.reset(h=5000, v=200); f16.set_controls(0, 0, 0, 0.3); f16.run(12)``
    """

    def __init__(self, root_dir: str | None = None) -> None:
        self._root_dir = root_dir
        self._fdm: jsbsim.FGFDMExec | None = None
        self._set_commands: tuple = ()
        self._read_state: tuple = ()
        # JSBSim prints a banner and per-model messages at the default debug level; 0 is silent.
        jsbsim.FGJSBBase().debug_lvl = 0

    @property
    def fdm(self) -> jsbsim.FGFDMExec:
        if self._fdm is None:
            raise RuntimeError(NOT_RESET)
        return self._fdm

    def reset(self, h: float = 5000.0, v: float = 200.0, psi: float = 0.0) -> FlightState:
        """Load a fresh F-16 at altitude ``h`` (m), airspeed ``v`` (m/s) and heading ``psi`` (deg),
        level flight, engine running, gear up, and trim it. Raises :class:`FDMError` if the trim
        does not complete."""
        fdm = jsbsim.FGFDMExec(self._root_dir)
        fdm.set_debug_level(0)
        if not fdm.load_model("f16"):
            raise FDMError("JSBSim could not load the f16 model")
        fdm.set_dt(1.0 / FDM_HZ)
        fdm["ic/h-sl-ft"] = h / FT
        fdm["ic/vt-fps"] = v / FT
        fdm["ic/psi-true-deg"] = psi
        fdm["ic/gamma-deg"] = 0.0
        fdm["propulsion/set-running"] = -1
        fdm["gear/gear-cmd-norm"] = 0.0
        if not fdm.run_ic():
            raise FDMError("JSBSim run_ic() failed")
        try:
            fdm["simulation/do_simple_trim"] = 1
        except jsbsim.TrimFailureError as e:  # pragma: no cover - the trim converges at 5000 m
            raise FDMError(f"F-16 trim failed at h={h} m, v={v} m/s: {e}") from e
        if fdm["simulation/trim-completed"] != 1:
            raise FDMError(f"F-16 trim did not complete at h={h} m, v={v} m/s")
        nodes = fdm.get_property_manager()
        self._set_commands = tuple(nodes.get_node(p).set_double_value for p in COMMANDS)
        self._read_state = tuple(nodes.get_node(p).get_double_value for p in STATE)
        self._fdm = fdm
        return self.state()

    def trim_throttle(self) -> float:
        """The throttle command the trim found (``fcs/throttle-cmd-norm``, in [0, 1])."""
        return float(self.fdm["fcs/throttle-cmd-norm"])

    def set_controls(self, aileron: float, elevator: float, rudder: float, throttle: float) -> None:
        """Normalised commands: aileron, elevator, rudder in [-1, 1] (elevator negative = pull;
        the FCS clips it to [-1, 0.44]), throttle in [0, 1] (0.5 = military power, 1 = full
        afterburner). The trim's ``fcs/pitch-trim-cmd-norm`` is left as it is."""
        if self._fdm is None:
            raise RuntimeError(NOT_RESET)
        set_aileron, set_elevator, set_rudder, set_throttle = self._set_commands
        set_aileron(clip(aileron, -1.0, 1.0))
        set_elevator(clip(elevator, -1.0, 1.0))
        set_rudder(clip(rudder, -1.0, 1.0))
        set_throttle(clip(throttle, 0.0, 1.0))

    def run(self, n: int) -> FlightState:
        """Advance the FDM ``n`` steps of 1/120 s and return the state; :class:`FDMError` if JSBSim
        stops or the state stops being finite."""
        return flight_state(self.advance(n))

    def advance(self, n: int) -> Reading:
        """:meth:`run`, returning the state as a :data:`Reading`."""
        run = self.fdm.run
        for _ in range(n):
            if not run():
                raise FDMError("JSBSim run() returned False")
        reading = self.read()
        if not all(map(math.isfinite, reading)):
            raise FDMError("the FDM state is not finite")
        return reading

    def state(self) -> FlightState:
        """The current state (see :class:`FlightState` for units)."""
        return flight_state(self.read())

    def read(self) -> Reading:
        """The current state as a :data:`Reading`."""
        if self._fdm is None:
            raise RuntimeError(NOT_RESET)
        phi, theta, psi, vt, mu, psi_gt, p, h, v_n, v_e, v_d = [read() for read in self._read_state]
        return (wrap_deg(phi), theta, wrap_deg(psi), vt * FT, mu, wrap_deg(math.degrees(psi_gt)),
                p, h, v_n * FT, v_e * FT, v_d * FT)

    def sim_time(self) -> float:
        """Seconds flown since the last reset."""
        return float(self.fdm["simulation/sim-time-sec"])
