"""The simulation clock: an integer tick count at the physics rate.

Seconds are derived, never accumulated, so that a mission of any length lands on exactly the
same instants whatever the wall clock does. Every other rate (controllers, sensors, telemetry)
is an integer divisor of the physics rate.
"""

from dataclasses import dataclass

from sitl.errors import ConfigError


@dataclass
class SimClock:
    """Ticks since boot at ``rate_hz``."""

    rate_hz: int = 400
    tick: int = 0

    def __post_init__(self) -> None:
        if self.rate_hz <= 0:
            raise ConfigError("physics rate", f"{self.rate_hz} Hz must be positive")

    @property
    def dt_s(self) -> float:
        """One tick in seconds."""
        return 1.0 / self.rate_hz

    @property
    def time_s(self) -> float:
        """Simulation time since boot, seconds."""
        return self.tick / self.rate_hz

    @property
    def time_us(self) -> int:
        return self.tick * 1_000_000 // self.rate_hz

    @property
    def time_ms(self) -> int:
        return self.tick * 1000 // self.rate_hz

    def ticks(self, seconds: float) -> int:
        """The whole number of ticks nearest ``seconds`` (at least one)."""
        return max(1, round(seconds * self.rate_hz))

    def divisor(self, rate_hz: float, what: str) -> int:
        """Ticks per period of a rate that must divide the physics rate exactly."""
        if rate_hz <= 0:
            raise ConfigError(what, f"{rate_hz} Hz must be positive")
        n = round(self.rate_hz / rate_hz)
        if n < 1 or abs(self.rate_hz / n - rate_hz) > 1e-9 * rate_hz:
            raise ConfigError(
                what, f"{rate_hz} Hz does not divide the {self.rate_hz} Hz physics rate"
            )
        return n


MAX_LAG_S = 0.05
"""How far behind its wall-clock schedule a pacer may fall before it gives the debt up, wall
seconds, unless told otherwise (the simulator allows one frame: :meth:`Pacer.for_frames`)."""


@dataclass
class Pacer:
    """Paces simulation time against the wall clock at ``speedup``× — and never catches up.

    A simulation that fell behind (a busy machine, a stalled process) and then ran flat out to
    regain its schedule would hand its peers seconds of simulated time in a burst, while they
    are the ones starved of CPU: a companion's setpoints would then arrive late in simulated
    time, though the companion did nothing wrong. Behind by more than ``max_lag_s``, the pacer
    re-anchors its schedule at the present instead: the simulation runs slower than asked while
    the machine cannot keep up, and never faster.
    """

    speedup: float
    wall0_s: float
    sim0_s: float
    max_lag_s: float = MAX_LAG_S
    slowed: int = 0
    """How many times the schedule was given up."""

    @classmethod
    def for_frames(cls, speedup: float, frame_s: float, wall_s: float, sim_s: float) -> "Pacer":
        """A pacer that owes at most one frame: a wake-up later than that is given up.

        The debt of a late wake-up goes out as frames back to back, and a peer that needs a
        wall-clock moment to answer each frame sees simulated time jump by all of them at
        once. At 10x a frame of 20 ms is 2 ms of wall time, and this machine's idle wake-ups
        come up to 5-10 ms late now and then: allowed 50 ms of debt, a paced flight's
        setpoints had 9-25 gaps of more than 1.5 control periods; allowed one frame, 1-3.
        """
        return cls(speedup, wall_s, sim_s, max_lag_s=frame_s / speedup)

    def delay_s(self, wall_s: float, sim_s: float) -> float:
        """How long to wait before simulating past ``sim_s`` (0 when behind)."""
        due = self.wall0_s + (sim_s - self.sim0_s) / self.speedup
        delay = due - wall_s
        if delay < -self.max_lag_s:
            self.wall0_s, self.sim0_s = wall_s, sim_s
            self.slowed += 1
            return 0.0
        return max(0.0, delay)
