"""``sim-ecu CONFIG [--set key=value ...]``: the simulated actuator ECU on the configured bus."""

from __future__ import annotations

import argparse
import json
import logging
import sys

from hil_runtime.cli import add_config_args, load_or_exit
from hil_runtime.errors import BusError
from hil_runtime.rt import StopFlag


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim-ecu", description="Simulated actuator ECU: plays the plant on the CAN bus.")
    add_config_args(ap)
    ap.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    ap.add_argument("--seed", type=int, default=None, help="plant RNG seed (default: ecu.seed)")
    ap.add_argument("--summary", metavar="FILE", help="write a JSON summary here on exit")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if args.duration is not None and not args.duration > 0:
        ap.error(f"--duration must be > 0, got {args.duration}")
    config = load_or_exit(args, need_plant=True)
    from .runner import run_ecu

    stop = StopFlag()
    stop.install()
    try:
        summary = run_ecu(config, duration_s=args.duration, stop=stop, seed=args.seed)
    except BusError as exc:
        print(f"sim-ecu: {exc}", file=sys.stderr)
        return 1
    if args.summary:
        with open(args.summary, "w") as fh:
            json.dump(summary, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
