"""``python -m benchmarks``: every figure the README quotes, measured on this machine."""

import json

from benchmarks import bench_mission, bench_planning, bench_vehicle


def main() -> None:
    results = {
        "vehicle": bench_vehicle.run(),
        "planning": bench_planning.run(),
        "mission": bench_mission.run(),
    }
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
