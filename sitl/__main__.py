"""``python -m sitl``: the bundled ArduCopter-like SITL with its ARVA peripheral.

    python -m sitl [--world W.yaml] [--out ENDPOINT]... [--speedup K] [--seed N] [--sysid N]
                   [--sign-key FILE] [--link-loss P] [--link-latency S] [--link-outage T0:DUR]
                   [--link-duplicate P]

It sends to a ground station on UDP 14550 and to a companion on UDP 14540 unless ``--out`` is
given, and listens for their replies on the same sockets.
"""

import argparse
import logging
import math
import pathlib
import signal
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import NoReturn

import numpy as np

from avalanche import AvalancheError, cliargs, signing
from avalanche.version import version_text
from sitl import kernel_status, navlog
from sitl.linkfaults import LinkFaults, parse_outage
from sitl.mavlink_io import parse_endpoint
from sitl.sim import LOCKSTEP_PATIENCE_S, SimOptions, Simulation
from sitl.world import build_world, load_world_config, write_truth

DEFAULT_OUTS = ("udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540")
EXIT_USAGE = 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"sitl: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m sitl",
        description="The bundled ArduCopter-like SITL, its ARVA receiver a MAVLink peripheral.",
    )
    p.add_argument("--world", type=pathlib.Path, help="world file (default configs/world.yaml)")
    p.add_argument(
        "--out",
        action="append",
        metavar="ENDPOINT",
        help="MAVLink endpoint, repeatable (default: udpout:127.0.0.1:14550 and :14540)",
    )
    p.add_argument(
        "--speedup", type=float, default=1.0, help="sim seconds per wall second (default 1)"
    )
    p.add_argument(
        "--seed", type=cliargs.seed, default=1, help="seed of every random draw (default 1)"
    )
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="advance only as a companion answers each frame's TIMESYNC (deterministic runs)",
    )
    p.add_argument(
        "--lockstep-rate",
        type=float,
        default=50.0,
        metavar="HZ",
        help="with --lockstep: wait for the companion this often (its control rate; divides 50)",
    )
    p.add_argument(
        "--lockstep-patience",
        type=cliargs.positive_seconds,
        default=LOCKSTEP_PATIENCE_S,
        metavar="S",
        help="with --lockstep: give up after S wall seconds without an answer (default "
        f"{LOCKSTEP_PATIENCE_S:g}; a busy machine can starve a live companion that long)",
    )
    p.add_argument(
        "--duration", type=float, default=math.inf, help="stop after this much sim time, s"
    )
    p.add_argument(
        "--log-dir", type=pathlib.Path, help="where truth.json goes (default runs/sitl-<time>)"
    )
    p.add_argument(
        "--sign-key",
        type=pathlib.Path,
        metavar="FILE",
        help="sign every message and accept only signed ones; FILE holds the passphrase",
    )
    add_link_fault_arguments(p)
    p.add_argument(
        "--check",
        action="store_true",
        help="check the world file (and build the world of --seed), then exit: 0 or 2",
    )
    p.add_argument("-v", "--verbose", action="store_true", help="log the autopilot's messages")
    p.add_argument("--version", action="version", version=version_text("avalanche-sitl"))
    return p


def add_link_fault_arguments(p: argparse.ArgumentParser) -> None:
    """The link-fault options (``companion sim`` takes the same and passes them on)."""
    g = p.add_argument_group("link faults, in simulation time (see sitl/linkfaults.py)")
    g.add_argument(
        "--link-loss", type=float, default=0.0, metavar="P", help="drop each datagram with P"
    )
    g.add_argument(
        "--link-latency",
        type=float,
        default=0.0,
        metavar="S",
        help="delay each datagram S seconds, +/- S/2, in order",
    )
    g.add_argument(
        "--link-outage", metavar="T0:DUR", help="drop everything from T0 for DUR seconds"
    )
    g.add_argument(
        "--link-duplicate",
        type=float,
        default=0.0,
        metavar="P",
        help="deliver each datagram twice with P",
    )


def link_faults(args: argparse.Namespace) -> LinkFaults:
    """The faults the options ask for; LinkFaultError (one line) if out of range."""
    return LinkFaults(
        loss=args.link_loss,
        latency_s=args.link_latency,
        outage=parse_outage(args.link_outage) if args.link_outage is not None else None,
        duplicate=args.link_duplicate,
    )


def _flag_error(args: argparse.Namespace) -> str | None:
    """What is wrong with the flags' values (one line), or None."""
    if not (args.speedup > 0):
        return f"--speedup: {args.speedup} must be positive"
    if not 1 <= args.sysid <= 255:
        return f"--sysid: {args.sysid} outside 1..255"
    if not (args.duration > 0):
        return f"--duration: {args.duration} must be positive"
    return None


def _simulation(args: argparse.Namespace) -> tuple[Simulation, pathlib.Path] | None:
    """The world and the simulation the flags ask for, and its log folder (the truth written
    there); None with ``--check`` (nothing opened, nothing written). AvalancheError or
    OSError (one line) on a bad file or value."""
    config = load_world_config(args.world)
    outs = tuple(parse_endpoint(o) for o in (args.out or DEFAULT_OUTS))
    key = signing.load_key(args.sign_key) if args.sign_key is not None else None
    faults = link_faults(args)
    world = build_world(
        config, np.random.default_rng(np.random.SeedSequence(args.seed).spawn(1)[0])
    )
    if args.check:
        return None
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    log_dir = args.log_dir or pathlib.Path("runs") / f"sitl-{stamp}"
    log_dir.mkdir(parents=True, exist_ok=True)
    write_truth(world, log_dir / "truth.json")
    options = SimOptions(
        outs=outs,
        seed=args.seed,
        speedup=args.speedup,
        lockstep=args.lockstep,
        lockstep_hz=args.lockstep_rate,
        lockstep_patience_s=args.lockstep_patience,
        sysid=args.sysid,
        nav_log=log_dir / navlog.FILE_NAME,
        signing_key=key,
        link_faults=faults,
    )
    return Simulation(world, options), log_dir


def _started(sim: Simulation, args: argparse.Namespace, log_dir: pathlib.Path) -> str:
    o = sim.options
    faults = o.link_faults
    return (
        f"sitl: vehicle {args.sysid} with {len(sim.world.transmitters)} transmitters, "
        f"links {', '.join(map(str, o.outs))}, speedup {args.speedup:g}"
        f"{', lockstep' if args.lockstep else ''}{', signed' if o.signing_key else ''}"
        f"{f', link faults: {faults}' if faults.active else ''}; "
        f"truth in {log_dir / 'truth.json'}"
    )


def _stopped(sim: Simulation, args: argparse.Namespace, wall_s: float) -> str:
    t = sim.vehicle.time_s
    pacer = sim.pacer
    slowed = (
        f", fell behind its {args.speedup:g}× schedule {pacer.slowed} times (ran slower there)"
        if pacer is not None and pacer.slowed
        else ""
    )
    foreign = sim.foreign_datagrams
    strangers = f", {foreign} from other addresses ignored" if foreign else ""
    fs = sim.fault_stats
    faulted = (
        f", link faults: {fs.lost} of {fs.sent} datagrams lost, {fs.duplicated} duplicated"
        if sim.options.link_faults.active
        else ""
    )
    return (
        f"sitl: stopped at {t:.1f} s sim time ({t / wall_s if wall_s > 0 else 0:.1f}× wall), "
        f"{sim.bad_datagrams} bad datagrams dropped{strangers}{faulted}{slowed}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s: %(message)s",
    )
    why = _flag_error(args)
    if why is not None:
        print(f"sitl: error: {why}", file=sys.stderr)
        return EXIT_USAGE
    stale = kernel_status.stale_build()
    if stale is not None:
        print(f"sitl: warning: {stale}", file=sys.stderr)
    try:
        built = _simulation(args)
    except (AvalancheError, OSError) as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if built is None:
        return 0  # --check
    sim, log_dir = built

    stop = False

    def _stop(signum: int, frame: object) -> None:
        nonlocal stop
        stop = True

    # Started with Ctrl-C ignored (by `companion sim`, which stops this SITL itself once the
    # vehicle is home: a terminal's Ctrl-C reaches the whole process group), it stays ignored,
    # as the shell's convention for a program that inherits an ignored SIGINT has it.
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    print(_started(sim, args, log_dir), flush=True)
    wall0 = time.monotonic()
    try:
        sim.run(args.duration, should_stop=lambda: stop)
    except AvalancheError as exc:
        print(f"sitl: error: {exc}", file=sys.stderr)
        return 1
    finally:
        sim.close()
    print(_stopped(sim, args, time.monotonic() - wall0), flush=True)
    return 0


def main_exit() -> None:
    """The console entry point (``avalanche-sitl``): ``main`` with its exit code."""
    sys.exit(main())


if __name__ == "__main__":
    sys.exit(main())
