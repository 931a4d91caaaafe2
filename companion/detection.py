"""Where a buried transmitter is sure to be heard: the detection model behind coverage.

The receiver reports a transmitter only while its coarse (two horizontal antennas) distance
estimate is within ``range_m`` (seed eq. 2, 6), and the mission leaves the pattern for it
once the full-field distance is within ``approach_range_m``. Both estimates overstate the true
range r by how much of the field the antennas see, for a transmitter of unit moment m̂ seen
along r̂ from the receiver (seed eq. 5–7):

    g = ‖3 (m̂·r̂) r̂ − m̂‖  (all three antennas),  g_h = its horizontal part (two antennas)
    d_full = r · (κ / g)^(1/3),  d_coarse = r · (κ / g_h)^(1/3)

g lies in [1, 2], so d_full is within −8 %/+16 % of r; g_h can be 0 (the field vertical at
the receiver), so a single reading can miss any transmitter. Along a *pass*, though, r̂ turns
and the field with it. This module asks, for a straight pass at height H above a transmitter
and lateral offset ρ: for the worst orientation m̂, is there a stretch of the pass, at least
as long as the vehicle flies between two pulses of the slowest transmitter the standard allows,
on which both estimates (grown by a noise margin) are inside their ranges? A pulse then falls
inside that stretch whatever the pulse phase, so the transmitter is heard inside the approach
range. The largest such ρ is the *detection radius*: twice it is the line spacing that
guarantees detection, and coverage counts a point of the area as covered only within it of
the track the vehicle reported.

The orientations are a Fibonacci lattice on the hemisphere (the field is even in m̂) of about
7° spacing; the noise margin (10 % in distance, several σ of the receiver's 5 % strength
noise) also covers the lattice's resolution. This is the transceiver standard's physics, not
the simulator's code: the simulator's receiver has its own noise and constants.
"""

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

KAPPA_EQ = 1.542
"""The receiver's distance constant (the mean of √(1 + 3cos²θ); seed eq. 6–7)."""
MAX_PULSE_PERIOD_S = 1.3
"""The slowest pulse period EN 300 718 allows (1000 ± 300 ms): at most this between readings."""
DISTANCE_MARGIN = 1.1
"""Distance estimates are taken 10 % longer than the model's (noise, κ spread, lattice)."""
_ORIENTATIONS = 400
_STEP_M = 0.5
_RESOLUTION_M = 0.1


def _hemisphere(n: int) -> FloatArray:
    """``n`` unit vectors spread evenly over the upper hemisphere (a Fibonacci lattice)."""
    i = np.arange(n) + 0.5
    z = i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _longest_run_m(ok: npt.NDArray[np.bool_], step_m: float) -> npt.NDArray[np.float64]:
    """Per row, the length of the longest run of True, metres (samples ``step_m`` apart)."""
    rows, cols = ok.shape
    padded = np.zeros((rows, cols + 2), dtype=np.int8)
    padded[:, 1:-1] = ok
    edge = np.diff(padded, axis=1)  # +1 where a run starts, -1 just after it ends
    row, start = np.nonzero(edge == 1)
    _, end = np.nonzero(edge == -1)  # row-major: the ends pair with the starts
    best = np.zeros(rows, dtype=np.int64)
    np.maximum.at(best, row, end - start)
    return np.asarray(best * step_m, dtype=float)


def _worst_stretch_m(
    offset_m: float,
    height_m: float,
    range_m: float,
    approach_range_m: float,
    kappa: float,
    margin: float,
) -> float:
    """The shortest, over orientations, of the longest stretch of a pass heard in range."""
    half = 1.5 * range_m
    x = np.arange(-half, half + 0.5 * _STEP_M, _STEP_M)
    r = np.column_stack([x, np.full_like(x, offset_m), np.full_like(x, height_m)])
    dist = np.linalg.norm(r, axis=1)
    # margin · dist · (κ / g)^(1/3) ≤ R  ⇔  g ≥ κ (margin · dist / R)³: a threshold on g² per
    # sample instead of a cube root per sample and orientation.
    coarse = (kappa * (margin * dist / range_m) ** 3) ** 2
    full = (kappa * (margin * dist / approach_range_m) ** 3) ** 2
    # g ≤ 2 (g² = 1 + 3 (m̂·r̂)²): where a threshold exceeds 4 nothing is heard in any
    # orientation. Those samples are the pass's two ends; leaving them out changes no run.
    near = np.maximum(coarse, full) <= 4.0 * (1.0 + 1e-9)
    if not np.any(near):
        return 0.0
    dist, coarse, full = dist[near], coarse[near], full[near]
    rhat = r[near] / dist[:, None]
    m = _hemisphere(_ORIENTATIONS)
    c3 = 3.0 * (m @ rhat.T)  # (orientations, samples)
    fx = c3 * rhat[:, 0] - m[:, :1]
    fy = c3 * rhat[:, 1] - m[:, 1:2]
    fz = c3 * rhat[:, 2] - m[:, 2:]
    gh2 = fx * fx + fy * fy
    heard = (gh2 >= coarse) & (gh2 + fz * fz >= full)
    return float(_longest_run_m(heard, _STEP_M).min())


@functools.lru_cache(maxsize=256)
def _radius_m(
    height_m: float,
    range_m: float,
    approach_range_m: float,
    stretch_m: float,
    kappa: float,
    margin: float,
) -> float:
    def detects(offset: float) -> bool:
        return (
            _worst_stretch_m(offset, height_m, range_m, approach_range_m, kappa, margin)
            >= stretch_m
        )

    if not detects(0.0):
        return 0.0
    lo, hi = 0.0, approach_range_m
    while hi - lo > _RESOLUTION_M:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if detects(mid) else (lo, mid)
    return lo


@dataclass(frozen=True)
class DetectionModel:
    """The receiver's guaranteed detection, from the search configuration's numbers.

    ``range_m``: the receiver reports nothing beyond this coarse distance. ``approach_range_m``:
    the full-field distance at which the mission approaches. ``max_depth_m``: the deepest
    burial the team plans for. ``speed_m_s``: the fastest the vehicle passes (the pulse spacing
    along the track is this times :data:`MAX_PULSE_PERIOD_S`).
    """

    range_m: float
    approach_range_m: float
    max_depth_m: float
    speed_m_s: float
    kappa: float = KAPPA_EQ
    margin: float = DISTANCE_MARGIN

    @property
    def pulse_spacing_m(self) -> float:
        """The longest flown distance between two pulses of one transmitter, metres."""
        return self.speed_m_s * MAX_PULSE_PERIOD_S

    def radius_m(self, lowest_m: float, highest_m: float | None = None) -> float:
        """Detection radius for passes between these heights above the snow, metres.

        The smallest radius on the 0.5 m grid of heights that spans the band (the radius is
        not monotonic in height: close above the snow the field under the vehicle turns
        steep), so that the cache stays small and every height in the band is served.
        """
        highest = lowest_m if highest_m is None else highest_m
        lo = math.floor(max(0.0, lowest_m) * 2.0 + 1e-9)
        hi = max(lo, math.ceil(max(0.0, highest) * 2.0 - 1e-9))
        return min(
            _radius_m(
                k / 2.0 + self.max_depth_m,
                self.range_m,
                self.approach_range_m,
                self.pulse_spacing_m,
                self.kappa,
                self.margin,
            )
            for k in range(lo, hi + 1)
        )


def warm_up(model: DetectionModel, highest_m: float) -> None:
    """Compute (and cache, in this process) the radius of every height band up to
    ``highest_m``: run beside the loop on the ground, so that coverage in the air only looks
    them up."""
    for k in range(math.ceil(max(0.0, highest_m) * 2.0) + 1):
        model.radius_m(k / 2.0)
