"""Where a victim's error comes from: the GNSS wander its readings carried, or the fit.

``python -m benchmarks.bench_calibration [--victims N]`` localises the scenes of
``tests/companion/test_calibration.py`` twice: once from readings stamped with the simulated
estimator's pose (what the companion gets), once from the same receiver readings stamped with
the true pose. The second error is the fit's own part; the difference is the part the
vehicle's position error put in. It prints, per axis (N, E, D), the spread of each part, the
stated 1 σ, and the share of errors inside it: the figures behind the README's calibration
paragraph.
"""

import argparse
import json

import numpy as np

from companion.localise import locate
from sitl.estimator import NavErrors
from sitl.world import REALISM
from tests.companion.scripted import search_config
from tests.companion.test_localise import scene


def run(victims: int, first_seed: int = 1000) -> dict[str, list[float]]:
    world = REALISM["realistic"]
    nav = NavErrors.of(world.gps, world.estimator)
    height_sigma = search_config().height_sigma_m
    total, fit, sigma = [], [], []
    for seed in range(first_seed, first_seed + victims):
        flown = scene(seed, world.arva, nav)
        ideal = scene(seed, world.arva)  # the same draws, the readings stamped with the truth
        estimate, _ = locate(flown.readings, world.gps.horizontal_m, height_sigma)
        exact, _ = locate(ideal.readings, world.gps.horizontal_m, height_sigma)
        total.append(np.array(estimate.pos_ned_m) - flown.truth_ned_m)
        fit.append(np.array(exact.pos_ned_m) - ideal.truth_ned_m)
        sigma.append(estimate.sigma_ned_m)
    err, own, stated = np.array(total), np.array(fit), np.array(sigma)

    def rounded(a: np.ndarray) -> list[float]:
        return [round(float(x), 3) for x in a]

    return {
        "error_sd_m": rounded(err.std(axis=0)),
        "navigation_part_sd_m": rounded((err - own).std(axis=0)),
        "fit_part_sd_m": rounded(own.std(axis=0)),
        "stated_sigma_mean_m": rounded(stated.mean(axis=0)),
        "inside_one_sigma": rounded(np.mean(np.abs(err) <= stated, axis=0)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--victims", type=int, default=200, help="scenes to localise (200)")
    args = parser.parse_args()
    if args.victims < 1:
        parser.error("--victims must be at least 1")
    print(json.dumps({"victims": args.victims, **run(args.victims)}, indent=2))


if __name__ == "__main__":
    main()
