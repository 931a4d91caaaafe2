"""``python -m benchmarks``: every figure the README quotes, measured on this machine."""

import json

from benchmarks import bench_campaign, bench_mission, bench_planning, bench_vehicle


def main() -> None:
    results = {
        "vehicle": bench_vehicle.run(),
        "planning": bench_planning.run(),
        "mission": bench_mission.run(),
        "campaign": bench_campaign.run(),
    }
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
