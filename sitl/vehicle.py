"""One simulated vehicle: clock → sensors → autopilot → physics, composed once.

This is the simulator without any MAVLink: tests and benchmarks drive it directly, and
``sitl.sim`` wraps it with the MAVLink endpoints and the ARVA peripheral. Everything advances
on the integer tick clock; every random draw comes from the generators handed in.
"""

import math
import struct
from dataclasses import dataclass, field

import numpy as np

from avalanche import TerrainPlane
from sitl import kernel_status
from sitl.airframe import SEA_LEVEL_DENSITY_KG_M3, Airframe, air_density_kg_m3
from sitl.autopilot import control as ctl
from sitl.autopilot.control import RateState, euler_from_quat, quat_from_euler, thrust_axis
from sitl.autopilot.core import Autopilot, Estimate
from sitl.autopilot.modes import Severity
from sitl.autopilot.params import ParamStore
from sitl.battery import BatteryState, battery_step
from sitl.clock import SimClock
from sitl.estimator import Estimator, NavErrors
from sitl.physics import RigidBodyState, make_step, step_constants
from sitl.sensors import GaussMarkov3, gauss_markov_step, mean_wind_ned
from sitl.world import EstimatorNoise, GpsNoise, Wind

_kernel = kernel_status.load()[0]
COMPILED = _kernel is not None
"""Whether this install runs the compiled 400 Hz loop (``sitl/_kernel.c``)."""
COMPILED_LAWS = (
    ctl.OuterLaws(
        _kernel.shape_reference,
        _kernel.shape_to_input,
        _kernel.position_control,
        _kernel.thrust_vector_to_attitude,
    )
    if _kernel is not None
    else None
)
"""The outer loop's controllers, compiled (None where the extension is not built)."""

PHYSICS_RATE_HZ = 400
OUTER_RATE_HZ = 50
SENSOR_RATE_HZ = 10
GPS_FIX_AFTER_S = 2.0
"""Sim time from boot until GPS fix and EKF position, as on a real vehicle's start."""
ON_GROUND_TOLERANCE_M = 0.02
CRASH_IMPACT_M_S = 3.0
"""Meeting the snow faster than this, downwards or along it, breaks the landing gear or a
propeller and tips the vehicle onto its side: a wreck that no motor moves again. (ArduPilot's
own SITL stops any impact dead; a 2 kg quadrotor's skids take a few m/s, its LAND 0.5.)"""
HIT_GROUND_TEXT_EVERY_S = 1.0
"""ArduPilot's SITL says "SIM Hit ground" at most once a second of contacts."""


@dataclass(frozen=True)
class NoiseModel:
    """Estimation errors and weather (SI; sigmas are 1-σ)."""

    nav: NavErrors = field(default_factory=NavErrors)
    wind_speed_m_s: float = 0.0
    wind_from_deg: float = 0.0
    gust_m_s: float = 0.0
    gust_tau_s: float = 2.0

    @classmethod
    def of(cls, wind: Wind, gps: GpsNoise, estimator: EstimatorNoise) -> "NoiseModel":
        """The errors and weather a world's (or a realism profile's) sections describe."""
        return cls(
            nav=NavErrors.of(gps, estimator),
            wind_speed_m_s=wind.speed_m_s,
            wind_from_deg=wind.from_deg,
            gust_m_s=wind.gust_m_s,
            gust_tau_s=wind.gust_tau_s,
        )


class Vehicle:
    """The simulated quadrotor with its autopilot, advanced one physics tick at a time."""

    def __init__(
        self,
        *,
        terrain: TerrainPlane,
        home_alt_m: float,
        rng: np.random.Generator,
        noise: NoiseModel | None = None,
        params: ParamStore | None = None,
        airframe: Airframe | None = None,
        compiled: bool = True,
    ) -> None:
        self.airframe = airframe or Airframe()
        self.params = params or ParamStore()
        self.noise = noise or NoiseModel()
        self.clock = SimClock(PHYSICS_RATE_HZ)
        dt = self.clock.dt_s
        self.home_alt_m = home_alt_m
        self._step = make_step(self.airframe, dt, home_alt_m)
        self._kernel = _kernel if compiled else None
        """The compiled loop, or None: the Python's ``inner`` and ``step``, tick by tick."""
        self._step_constants = _packed(step_constants(self.airframe, dt, home_alt_m))
        self._kernel_inner: object = None
        self._inner_constants = b""
        self.outer_every = self.clock.divisor(OUTER_RATE_HZ, "autopilot rate")
        self.sensor_every = self.clock.divisor(SENSOR_RATE_HZ, "sensor rate")
        # Terrain under the vehicle in NED down: d = c0 - gn·n - ge·e (the plane is linear).
        self._ground_c0 = home_alt_m - terrain.alt0_m
        self._ground_gn = terrain.grad_n
        self._ground_ge = terrain.grad_e
        self._ground = (self._ground_c0, self._ground_gn, self._ground_ge)
        self.state = RigidBodyState.at_rest((0.0, 0.0, self.ground_down_m(0.0, 0.0)))
        self.autopilot = Autopilot(
            self.params,
            self.airframe,
            physics_dt_s=dt,
            outer_dt_s=dt * self.outer_every,
            rangefinder_m=self.rangefinder_m,
            laws=COMPILED_LAWS if compiled and COMPILED_LAWS is not None else ctl.PYTHON_LAWS,
        )
        self.battery = BatteryState()
        rng_gps, self._rng_wind, rng_nav = rng.spawn(3)
        self.estimator = Estimator(self.noise.nav, rng_gps, rng_nav)
        self._inner_target = self.autopilot.att_target
        self.gust = GaussMarkov3()
        p = self.params
        for name, value in (
            ("SIM_WIND_SPD", self.noise.wind_speed_m_s),
            ("SIM_WIND_DIR", self.noise.wind_from_deg % 360.0),
            ("SIM_WIND_TURB", self.noise.gust_m_s),
        ):
            p.set(name, value)
        self.wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._update_wind(0.0)
        self.wrecked = False
        """The vehicle hit the snow too hard (``CRASH_IMPACT_M_S``): it lies on its side."""
        self._last_contact_s = -math.inf
        self.estimate = self._estimate()

    def rangefinder_m(self) -> float | None:
        """What a downward rangefinder reads now: the distance along the body's down axis to
        the terrain plane (exact: snow is a good laser target), or None when there is none
        (RNGFND1_TYPE 0), or it points at nothing (tilted past the horizon)."""
        if not self.params["RNGFND1_TYPE"]:
            return None
        s = self.state
        # Along the body's down axis z, the ray p + t·z meets d = c0 - gn·n - ge·e where the
        # vertical gap closes: at t = gap / (zz + gn·zx + ge·zy).
        zx, zy, zz = thrust_axis(s.quat)
        gap = self.ground_down_m(s.pos_n_m, s.pos_e_m) - s.pos_d_m  # vertical, metres
        closing = zz + self._ground_gn * zx + self._ground_ge * zy  # down-rate of the gap per m
        if closing <= 1e-6:
            return None
        return max(0.0, gap / closing)

    def ground_down_m(self, north_m: float, east_m: float) -> float:
        """NED down of the terrain under a point."""
        return self._ground_c0 - self._ground_gn * north_m - self._ground_ge * east_m

    @property
    def time_s(self) -> float:
        return self.clock.time_s

    def _update_wind(self, dt_s: float) -> None:
        p = self.params
        sigma = p["SIM_WIND_TURB"]
        self.gust = gauss_markov_step(
            self.gust, (sigma, sigma, 0.3 * sigma), self.noise.gust_tau_s, dt_s, self._rng_wind
        )
        wn, we, wd = mean_wind_ned(p["SIM_WIND_SPD"], p["SIM_WIND_DIR"])
        self.wind_ned_m_s = (wn + self.gust.x, we + self.gust.y, wd + self.gust.z)

    def _estimate(self) -> Estimate:
        s = self.state
        est = self.estimator
        qw, qx, qy, qz = q = est.attitude(s)
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        # Ground contact is what the land detector feels (motors, accelerometers): the truth.
        on_ground = s.pos_d_m >= self.ground_down_m(s.pos_n_m, s.pos_e_m) - ON_GROUND_TOLERANCE_M
        return Estimate(
            pos_ned_m=est.position(s),
            vel_ned_m_s=est.velocity_of(s),
            yaw_rad=yaw,
            on_ground=on_ground and abs(s.vel_d_m_s) < 0.1,
            position_ok=self.clock.time_s >= GPS_FIX_AFTER_S,
            quat=q,
        )

    def tick(self) -> None:
        """Advance one physics tick (1/400 s)."""
        self.advance(1)

    def advance(self, ticks: int) -> None:
        """Advance ``ticks`` physics ticks: the outer loop where one is due, the inner loop
        and the physics every tick."""
        clock = self.clock
        end = clock.tick + ticks
        every = self.outer_every
        while clock.tick < end:
            k = clock.tick
            if k % every == 0:
                self._outer()
            self._inner(min(end, k - k % every + every) - k)

    def _outer(self) -> None:
        """The 50 Hz part of a tick: the estimate, the weather and the battery at the sensor
        rate, then the autopilot's outer loops and the attitude target they give."""
        clock = self.clock
        if clock.tick % self.sensor_every == 0:
            dt = clock.dt_s * self.sensor_every
            self.estimator.step(dt, clock.time_s, self.state.pos_ned_m)
            self._update_wind(dt)
            alt = self.home_alt_m - self.state.pos_d_m
            af = self.airframe
            self.battery = battery_step(
                self.battery,
                self.state.thrusts_n(af, af.thrust_scale(alt, self.battery.voltage_v)),
                self.params["BATT_CAPACITY"],
                dt,
                air_density_kg_m3(alt),
            )
            # The barometer's density ratio (ArduCopter's get_air_density_ratio), from the
            # altitude the EKF believes.
            baro_alt = self.home_alt_m - self.estimate.pos_ned_m[2]
            self.autopilot.air_density_ratio = air_density_kg_m3(baro_alt) / SEA_LEVEL_DENSITY_KG_M3
        self.estimate = self._estimate()
        self.autopilot.update(clock.time_s, self.estimate, self.battery)
        self._inner_target = self.estimator.to_true(self.autopilot.att_target)

    def _inner(self, ticks: int) -> None:
        """``ticks`` ticks of the inner loop and the physics, with no outer update between
        them: compiled where this install has the kernel, else (and for a wreck) in Python."""
        kernel = self._kernel
        ap = self.autopilot
        clock = self.clock
        while ticks > 0:
            if kernel is None or self.wrecked:
                self._inner_tick()
                ticks -= 1
                continue
            if ap.inner is not self._kernel_inner:  # the gains were rebuilt
                self._kernel_inner = ap.inner
                self._inner_constants = _packed(ap.inner_constants)
            done, state, ap.rate_state, before = kernel.run(
                ticks,
                self.state,
                self._inner_target,
                ap.rate_state,
                ap.armed,
                self.wind_ned_m_s,
                self._ground,
                self.battery.voltage_v,
                ap.motor_comp.gain,
                self._step_constants,
                self._inner_constants,
                RigidBodyState,
                RateState,
            )
            ticks -= done
            if before is not None:  # the last tick met the ground: as _inner_tick does
                clock.tick += done - 1
                state = self._contact(before, state)
                clock.tick += 1
            else:
                clock.tick += done
            self.state = state
            if before is None and ticks > 0:  # above the tropopause: the Python's density
                self._inner_tick()
                ticks -= 1

    def _inner_tick(self) -> None:
        """One tick of the inner loop and the physics, in Python: the reference that the
        compiled kernel transcribes."""
        clock = self.clock
        s = self.state
        ap = self.autopilot
        cmd, ap.rate_state = ap.inner(s, self._inner_target, ap.rate_state, ap.armed)
        if self.wrecked:
            clock.tick += 1
            return
        ground = self._ground_c0 - self._ground_gn * s[0] - self._ground_ge * s[1]
        new = self._step(s, cmd, self.wind_ned_m_s, ground, self.battery.voltage_v)
        if new[2] >= ground > s[2]:
            new = self._contact(s, new)
        self.state = new
        clock.tick += 1

    def _contact(self, before: RigidBodyState, after: RigidBodyState) -> RigidBodyState:
        """The vehicle meets the snow: announced as ArduPilot's SITL does; too fast, a wreck."""
        now = self.clock.time_s
        down = before.vel_d_m_s
        if now - self._last_contact_s > HIT_GROUND_TEXT_EVERY_S:
            self.autopilot.say(Severity.INFO, f"SIM Hit ground at {down:.4f} m/s")
        self._last_contact_s = now
        along = math.hypot(before.vel_n_m_s, before.vel_e_m_s)
        if down <= CRASH_IMPACT_M_S and along <= CRASH_IMPACT_M_S:
            return after
        self.wrecked = True
        # On its side: rolled 90° about its own forward axis, heading kept; rotors stopped.
        qw, qx, qy, qz = quat_from_euler(0.5 * math.pi, 0.0, euler_from_quat(after.quat)[2])
        return after._replace(
            vel_n_m_s=0.0,
            vel_e_m_s=0.0,
            vel_d_m_s=0.0,
            qw=qw,
            qx=qx,
            qy=qy,
            qz=qz,
            rate_p_rad_s=0.0,
            rate_q_rad_s=0.0,
            rate_r_rad_s=0.0,
            rotor1=0.0,
            rotor2=0.0,
            rotor3=0.0,
            rotor4=0.0,
        )

    def run_for(self, seconds: float) -> None:
        self.advance(self.clock.ticks(seconds))


def _packed(constants: tuple[float, ...]) -> bytes:
    """Constants as the kernel reads them: native doubles, in their NamedTuple's order."""
    return struct.pack(f"{len(constants)}d", *constants)
