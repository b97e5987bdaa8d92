"""Run the infoctl benchmark: ``python scripts/bench.py [--quick] [--json FILE|-] [--plot FILE]``."""

import argparse
import json
import sys

from infoctl.bench import format_bench, plot_bench, run_bench


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json")
    ap.add_argument("--plot")
    ap.add_argument("--scenario", default="models/arm.toml")
    a = ap.parse_args()
    res = run_bench(a.quick, a.scenario)
    print(format_bench(res))
    if a.json == "-":
        json.dump(res, sys.stdout, indent=1)
    elif a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    if a.plot:
        plot_bench(res, a.plot)


if __name__ == "__main__":
    main()
