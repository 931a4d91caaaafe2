"""``python -m companion``: search an avalanche for transceivers, over MAVLink.

    python -m companion fly  --connect ENDPOINT [--search S.yaml]
    python -m companion sim  [--search S.yaml] [--world W.yaml] [--seed N]
                             [--fast | --speedup K] [--out-dir D]
    python -m companion replay FLIGHT.tlog [--to ENDPOINT] [--speed X]
    python -m companion report FLIGHT.tlog [--out-dir D] [--search S.yaml] [--truth T.json]
    python -m companion campaign --runs N [--workers W | --scheduler tcp://HOST:8786] [--seed S]

Errors in flags and files are one line naming the field and the reason, exit code 2. A
flight's exit code is its outcome's (``companion.outcome.EXIT_CODES``): 0 only for ALL_FOUND
and AREA_COVERED. SIGINT or SIGTERM during a flight sends the vehicle home (RTL), waits for it
to disarm and writes the report with outcome INTERRUPTED; a second one stops the waiting.
"""

import os
import signal
import sys


def _interrupted_early(signum: int, frame: object) -> None:
    """A Ctrl-C or a SIGTERM while the modules are still being imported (main() handles the
    later ones): nothing has started yet, so it ends quietly, as main() does, with 130."""
    print("companion: interrupted", file=sys.stderr)
    sys.exit(130)


# Run as the program (not imported by another, which keeps its own signals); a signal a shell
# left ignored stays ignored. A SIGTERM in start-up had killed it with no word and 143, where
# Ctrl-C gave 130 and "interrupted".
if __name__ == "__main__" or os.path.basename(sys.argv[0]) == "avalanche-companion":
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _interrupted_early)
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _interrupted_early)

# The imports below come after the handler (E402 ignored for this file in pyproject.toml).
import argparse
import contextlib
import dataclasses
import logging
import math
import pathlib
import socket
import subprocess
import time
from collections.abc import Iterator, Sequence
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any, NoReturn

from avalanche import AvalancheError, cliargs, signing
from avalanche.version import version_text

if TYPE_CHECKING:
    from companion.mission import Mission
    from companion.resume import MissionState
    from companion.runner import Resumed, RunResult
    from companion.tlog import TlogWriter

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        print(f"companion: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return value


def _companion_compid(text: str) -> int:
    value = cliargs.mavlink_id(text)
    if value in (1, 158):
        raise argparse.ArgumentTypeError(f"{value} is the vehicle's (1 autopilot, 158 receiver)")
    return value


def _link_fault_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "link faults between the two programs, in simulation time (the SITL applies them)"
    )
    g.add_argument("--link-loss", metavar="P", help="drop each datagram with probability P")
    g.add_argument(
        "--link-latency", metavar="S", help="delay each datagram S seconds (+/- S/2), in order"
    )
    g.add_argument("--link-outage", metavar="T0:DUR", help="drop everything from T0 for DUR s")
    g.add_argument(
        "--link-duplicate", metavar="P", help="deliver each datagram twice with probability P"
    )


def _identity_args(p: argparse.ArgumentParser, target: bool = False) -> None:
    if target:
        p.add_argument(
            "--target-system",
            type=cliargs.mavlink_id,
            default=1,
            metavar="N",
            help="the vehicle's MAVLink system id (SYSID_THISMAV, default 1)",
        )
    p.add_argument(
        "--sysid",
        type=cliargs.mavlink_id,
        metavar="N",
        help="the companion's MAVLink system id (default: the vehicle's)",
    )
    p.add_argument(
        "--compid",
        type=_companion_compid,
        default=191,
        metavar="N",
        help="the companion's component id (default 191, MAV_COMP_ID_ONBOARD_COMPUTER)",
    )


class TerminalProgress:
    """A one-line progress bar on a terminal; one line per phase elsewhere."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()
        self.shows_coverage = self.tty
        """Only the bar shows it: the phase lines do not."""
        self.last_phase: object = None
        self.last_draw = 0.0

    def update(self, mission: "Mission", now_s: float) -> None:
        wall = time.monotonic()
        phase_changed = mission.phase is not self.last_phase
        if not self.tty:
            if phase_changed:
                self.last_phase = mission.phase
                print(f"[{now_s:7.1f} s] {mission.phase.value}", file=sys.stderr, flush=True)
            return
        if not phase_changed and not mission.done and wall - self.last_draw < 0.1:
            return  # at most ten lines a second; the last one always
        self.last_phase = mission.phase
        self.last_draw = wall
        frac = mission.coverage_progress
        width = 30
        filled = round(frac * width)
        bar = "█" * filled + "░" * (width - filled)
        found = len(mission.victims)
        sys.stderr.write(
            f"\r{mission.phase.value:<12} {bar} {100 * frac:3.0f}% covered | victims {found}/"
            f"{mission.config.expected_victims} | t {now_s:6.1f} s "
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()


class StopRequests:
    """Counts SIGINT and SIGTERM while a flight runs, instead of dying in mid-air."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self) -> int:
        return self.count

    def _handle(self, signum: int, frame: object) -> None:
        self.count += 1
        name = signal.Signals(signum).name
        if self.count == 1:
            # It may land after the flight (while the report is written): said for both.
            print(
                f"\ncompanion: {name}: stopping; a vehicle still flying is sent home (RTL) and "
                "waited for until it disarms (again to stop waiting)",
                file=sys.stderr,
                flush=True,
            )

    @contextlib.contextmanager
    def installed(self) -> Iterator["StopRequests"]:
        previous = {s: signal.signal(s, self._handle) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield self
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


def _folder(text: str) -> pathlib.Path:
    """An output folder's path; an empty one is refused (pathlib would make it ``.``: the
    outputs would land in the working directory, and the SITL's in a ``sitl/`` there)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path: give a folder, e.g. runs/mine")
    return pathlib.Path(text)


def _not_a_file(path: pathlib.Path) -> str | None:
    """Why ``path`` cannot be read as a config file (None: it is a regular file)."""
    if path.is_file():
        return None
    if path.is_dir():
        return "a directory, not a file"
    return "not a regular file" if path.exists() else "no such file"


def _run_dir(out_dir: pathlib.Path | None) -> pathlib.Path:
    if out_dir is not None:
        return out_dir
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
    return pathlib.Path("runs") / stamp


class OutDirError(AvalancheError):
    """The run folder cannot be made or written."""


FLIGHT_MARKS = (
    "flight.tlog",
    "flight-resume-*.tlog",
    "mission_state.json",
    "campaign.json",
    "runs.jsonl",
    "seed-*",
)
"""What only a run folder holds (of ``sim``, ``fly`` or ``campaign``, even one killed before
its report): another run must not write over it."""
RUN_MARKS = ("report.json", *FLIGHT_MARKS)
"""... and its report: a run's folder to anything but a rebuild (which may redo its own)."""


def _unused(out: pathlib.Path, marks: Sequence[str], advice: str) -> pathlib.Path:
    """``out``, refused (OutDirError) if it already holds one of ``marks`` (glob patterns):
    another run's results are never written over."""
    for pattern in marks:
        held = next(iter(sorted(out.glob(pattern))), None)
        if held is not None:
            raise OutDirError(f"--out-dir: {out} already holds a run ({held.name}): {advice}")
    return out


def _writable(out: pathlib.Path) -> pathlib.Path:
    """Make the run folder and try a file in it, before anything starts (a folder that cannot
    be written would otherwise be found after the flight)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise OutDirError(f"--out-dir: {out}: {exc.strerror or exc}") from None
    return out


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m companion", description="Avalanche-victim search over MAVLink.")
    p.add_argument("-v", "--verbose", action="store_true", help="log every mission transition")
    p.add_argument("--version", action="version", version=version_text("avalanche-companion"))
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fly = sub.add_parser("fly", help="fly the search with any MAVLink vehicle (SITL or real)")
    fly.add_argument(
        "--connect", required=True, metavar="ENDPOINT", help="e.g. udpin:127.0.0.1:14540"
    )
    fly.add_argument(
        "--search", type=pathlib.Path, help="search config (default configs/search.yaml)"
    )
    fly.add_argument("--out-dir", type=_folder, help="run folder (default runs/<timestamp>)")
    fly.add_argument(
        "--truth", type=pathlib.Path, help="ground truth to evaluate against (simulations)"
    )
    fly.add_argument(
        "--sign-key", type=pathlib.Path, metavar="FILE", help="sign MAVLink (passphrase file)"
    )
    fly.add_argument(
        "--resume",
        type=pathlib.Path,
        metavar="RUN_DIR",
        help="continue the search of an earlier fly in RUN_DIR (the vehicle still airborne)",
    )
    fly.add_argument(
        "--wait",
        type=_positive,
        default=60.0,
        metavar="S",
        help="seconds to wait for the vehicle's first heartbeat (default 60)",
    )

    _identity_args(fly, target=True)

    sim = sub.add_parser("sim", help="fly the search against the bundled SITL, started here")
    sim.add_argument(
        "--search", type=pathlib.Path, help="search config (default configs/search.yaml)"
    )
    sim.add_argument(
        "--world", type=pathlib.Path, help="world for the SITL (default configs/world.yaml)"
    )
    sim.add_argument("--seed", type=cliargs.seed, default=1, help="the run's seed (default 1)")
    pace = sim.add_mutually_exclusive_group()
    pace.add_argument(
        "--fast", action="store_true", help="deterministic lockstep, as fast as possible (default)"
    )
    pace.add_argument(
        "--speedup", type=_positive, help="paced K× real time, streamed to a GCS on UDP 14550"
    )
    sim.add_argument(
        "--gcs",
        metavar="ENDPOINT",
        help="with --speedup: where the SITL streams to a ground station (default UDP 14550)",
    )
    sim.add_argument("--out-dir", type=_folder, help="run folder (default runs/<timestamp>)")
    sim.add_argument(
        "--sign-key", type=pathlib.Path, metavar="FILE", help="sign MAVLink (passphrase file)"
    )
    _link_fault_options(sim)

    _identity_args(sim)

    rpt = sub.add_parser("report", help="rebuild a flight's report and plots from its tlog")
    rpt.add_argument("tlog", type=pathlib.Path)
    rpt.add_argument(
        "--search",
        type=pathlib.Path,
        help="the flight's search config (default configs/search.yaml)",
    )
    rpt.add_argument(
        "--truth", type=pathlib.Path, help="ground truth (default: sitl/truth.json beside the log)"
    )
    rpt.add_argument(
        "--out-dir", type=_folder, help="where to write (default: <log folder>/rebuilt)"
    )

    camp = sub.add_parser("campaign", help="many seeded simulated missions, summarised")
    camp.add_argument("--runs", type=int, required=True, help="how many missions")
    where = camp.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local worker processes (default: one per core)")
    where.add_argument("--scheduler", metavar="tcp://HOST:8786", help="a Dask scheduler to run on")
    camp.add_argument(
        "--seed", type=cliargs.seed, default=1, help="seed of the first run (default 1)"
    )
    camp.add_argument(
        "--search", type=pathlib.Path, help="search config (default configs/search.yaml)"
    )
    camp.add_argument("--world", type=pathlib.Path, help="world (default configs/world.yaml)")
    _link_fault_options(camp)
    camp.add_argument("--out-dir", type=_folder, help="campaign folder (default runs/<timestamp>)")

    rep = sub.add_parser("replay", help="re-stream a tlog to ground tools")
    rep.add_argument("tlog", type=pathlib.Path, help="a flight.tlog (of any MAVLink tool)")
    rep.add_argument(
        "--to",
        default="udpout:127.0.0.1:14550",
        metavar="ENDPOINT",
        help="where to send it: udpout:HOST:PORT (default udpout:127.0.0.1:14550, a GCS)",
    )
    rep.add_argument("--speed", type=_positive, default=1.0, help="replay speed factor (default 1)")
    return p


def _open_standard_streams() -> None:
    """A closed stdin, stdout or stderr (``2>&-``) becomes /dev/null.

    Otherwise Python has no ``sys.stderr`` (the progress bar and every message fail on it), and
    the next file or socket opened takes the closed descriptor: the SITL, started with the
    companion's stderr, would write its log into the vehicle's socket or the tlog."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            os.open(os.devnull, os.O_RDWR)  # the lowest free descriptor: this one
    if sys.stdout is None:
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - for the program's whole life
    if sys.stderr is None:
        sys.stderr = open(os.devnull, "w")  # noqa: SIM115


def main(argv: Sequence[str] | None = None) -> int:
    _open_standard_streams()
    verbose = False
    try:  # a signal from the moment the handlers change is a KeyboardInterrupt, caught here
        if signal.getsignal(signal.SIGINT) is _interrupted_early:
            signal.signal(signal.SIGINT, signal.default_int_handler)  # handled from here on
        if signal.getsignal(signal.SIGTERM) is _interrupted_early:
            signal.signal(signal.SIGTERM, _terminated)  # as a Ctrl-C, until a flight's own
        args = build_parser().parse_args(argv)
        verbose = args.verbose
        logging.basicConfig(
            level=logging.INFO if verbose else logging.WARNING,
            format="%(levelname)s %(name)s: %(message)s",
        )
        if args.command == "sim":
            return _sim(args)
        if args.command == "fly":
            return _fly(args)
        if args.command == "replay":
            return _replay(args)
        if args.command == "campaign":
            return _campaign(args)
        if args.command == "report":
            return _report(args)
    except AvalancheError as exc:
        print(f"companion: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("companion: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if verbose:
            raise
        print(
            f"companion: internal error: {exc!r} (run with -v for the traceback)", file=sys.stderr
        )
        return 1
    return EXIT_USAGE


def _endpoint_error(text: str) -> str | None:
    """What is wrong with a ``KIND:HOST:PORT`` endpoint for the SITL, or None."""
    kind, _, rest = text.partition(":")
    host, _, port_text = rest.rpartition(":")
    if kind not in ("udpout", "udpin", "tcp", "tcpin") or not host:
        return f"{text!r} is not udpout:HOST:PORT (or udpin:, tcp:, tcpin:)"
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        return f"{text!r}: port {port_text!r} outside 1..65535"
    try:
        socket.gethostbyname(host)
    except OSError:
        return f"{text!r}: no such host {host!r}"
    if kind == "tcp":
        # The SITL connects to a ground station's TCP server: one must be listening, or the
        # SITL stops at start-up. Asked here, before anything is started.
        try:
            socket.create_connection((host, int(port_text)), timeout=2.0).close()
        except OSError as e:
            return f"{text!r}: no ground station listens there ({e.strerror or e})"
    if kind in ("udpin", "tcpin"):
        # The SITL listens there: an address of another machine, or a port in use, would stop
        # it at start-up, and the flight end LINK_LOST.
        sock_type = socket.SOCK_DGRAM if kind == "udpin" else socket.SOCK_STREAM
        try:
            with socket.socket(socket.AF_INET, sock_type) as s:
                s.bind((host, int(port_text)))
        except OSError as e:
            return f"{text!r}: cannot listen there ({e.strerror or e})"
    if kind == "udpout":
        # The SITL sends from the one interface that leads there (a connect sends nothing):
        # with no route, or to a broadcast address, it would stop at start-up, and the flight
        # end LINK_LOST.
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.connect((host, int(port_text)))
        except OSError as e:
            return f"{text!r}: cannot send there ({e.strerror or e})"
    return None


WORLD_CHECK_TIMEOUT_S = 60.0
GCS_ENDPOINT = "udpout:127.0.0.1:14550"
"""Where a paced ``sim`` streams to a ground station unless ``--gcs`` says otherwise."""


LINK_FAULT_OPTIONS = ("--link-loss", "--link-latency", "--link-outage", "--link-duplicate")


def _link_fault_args(args: argparse.Namespace) -> tuple[str, ...]:
    """The link-fault options given, as the SITL takes them."""
    out: list[str] = []
    for option in LINK_FAULT_OPTIONS:
        value = getattr(args, option[2:].replace("-", "_"))
        if value is not None:
            out += [option, value]
    return tuple(out)


def _sitl_check_error(world: pathlib.Path | None, seed: int, faults: tuple[str, ...]) -> str | None:
    """What the SITL finds wrong with a world file or the link faults (the SITL's to judge).

    Asked before anything starts, so that a bad world is one line and exit 2, not a flight
    that ends LINK_LOST with a run folder of empty outputs.
    """
    cmd = [sys.executable, "-m", "sitl", "--check", "--seed", str(seed), *faults]
    if world is not None:
        cmd += ["--world", str(world)]
    try:
        res = subprocess.run(
            cmd, capture_output=True, text=True, timeout=WORLD_CHECK_TIMEOUT_S, check=False
        )
    except subprocess.TimeoutExpired:
        return f"{world}: not checked within {WORLD_CHECK_TIMEOUT_S:.0f} s"
    if res.returncode == 0:
        return None
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    text = lines[-1] if lines else f"the SITL refused it (exit {res.returncode})"
    return text.removeprefix("sitl: error: ")[:300]


def _sitl_accepts(world: pathlib.Path | None, seed: int, faults: tuple[str, ...]) -> bool:
    """Whether the SITL takes the world and the link faults; if not, says why (one line)."""
    why = None if world is None else _not_a_file(world)
    if why is not None:
        print(f"companion: error: --world: {world}: {why}", file=sys.stderr)
        return False
    if world is None and not faults:
        return True
    why = _sitl_check_error(world, seed, faults)
    if why is None:
        return True
    if world is not None and not why.startswith(("--link-", "argument --link-")):
        why = f"--world: {why if why.startswith(str(world)) else f'{world}: {why}'}"
    print(f"companion: error: {why}", file=sys.stderr)
    return False


def _sim(args: argparse.Namespace) -> int:
    from companion.config import load_search_config

    config = load_search_config(args.search)
    faults = _link_fault_args(args)
    if not _sitl_accepts(args.world, args.seed, faults):
        return EXIT_USAGE
    if args.sign_key is not None:
        signing.load_key(args.sign_key)  # refuse a bad key file before starting anything
    if args.gcs is not None and args.speedup is None:
        # A lockstep run streams to no ground station (nothing could follow it at its pace).
        print("companion: error: --gcs: only with --speedup K", file=sys.stderr)
        return EXIT_USAGE
    gcs = args.gcs or GCS_ENDPOINT
    why = _endpoint_error(gcs)
    if why is not None:
        print(f"companion: error: --gcs: {why}", file=sys.stderr)
        return EXIT_USAGE
    # The flight's modules (trajectory, plots) take a second to import: only once the input
    # is known good, so that errors are quick.
    from companion.lockstep import SimRequest, simulate

    out = _writable(_unused(_run_dir(args.out_dir), RUN_MARKS, "give another folder"))
    with StopRequests().installed() as stops:
        result = simulate(
            SimRequest(
                config=config,
                out_dir=out,
                seed=args.seed,
                world_path=args.world,
                fast=args.speedup is None,
                speedup=args.speedup or 1.0,
                gcs=gcs,
                sign_key_path=args.sign_key,
                sysid=args.sysid,
                compid=args.compid,
                link_faults=faults,
            ),
            progress=TerminalProgress(),
            stop_check=stops,
        )
    return _print_result(result, out)


def _print_result(result: "RunResult", out: pathlib.Path) -> int:
    from companion.report import table

    _print_stdout(table(result.report), out)
    if result.mission.error:
        print(f"mission: {result.mission.error}", file=sys.stderr)
    if result.write_error:
        print(f"companion: error: {result.write_error}", file=sys.stderr)
    else:
        _print_stdout(f"outputs in {out}", out)
    return result.exit_code


def _print_stdout(text: str, out: pathlib.Path) -> None:
    """Print a flight's result. If stdout is closed (a pipe no longer read) or full, the
    outputs are on disk all the same, so the mission's exit code stands: say so on stderr and
    print nothing more to stdout."""
    try:
        print(text, flush=True)
    except OSError as exc:
        print(
            f"companion: cannot print to stdout ({exc.strerror or exc}); the report is in {out}",
            file=sys.stderr,
        )
        # Python's advice for a closed pipe: point stdout at /dev/null, or flushing it again
        # at exit raises once more.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def _fly(args: argparse.Namespace) -> int:
    from companion.config import load_search_config
    from companion.resume import STATE_FILE, load_state, resume_refusal
    from companion.vehicle import LinkError, VehicleLink

    config = load_search_config(args.search)
    key = signing.load_key(args.sign_key) if args.sign_key is not None else None
    if args.resume is not None and args.out_dir is not None:
        print(
            "companion: error: --resume writes into its run folder: no --out-dir", file=sys.stderr
        )
        return EXIT_USAGE
    state = load_state(args.resume) if args.resume is not None else None
    why = None if state is None else resume_refusal(args.resume, state, config)
    if why is not None:
        print(f"companion: error: {why}", file=sys.stderr)
        return EXIT_USAGE
    # A bad endpoint fails here, before a run folder and an empty log are left behind.
    try:
        link = VehicleLink(
            args.connect,
            signing_key=key,
            sysid=args.sysid,
            compid=args.compid,
            target_system=args.target_system,
        )
    except LinkError as exc:
        print(f"companion: error: --connect: {exc}", file=sys.stderr)
        return EXIT_USAGE
    from companion.runner import finish, run_mission

    out = args.resume or _run_dir(args.out_dir)
    try:
        if args.resume is None:
            _unused(out, RUN_MARKS, f"give another folder, or continue it with --resume {out}")
        _writable(out)
        resumed, tlog = _flight_log(out, state)
    except BaseException:
        link.close()
        raise
    link.tlog = tlog
    try:
        with StopRequests().installed() as stops:
            mission = run_mission(
                config,
                link,
                progress=TerminalProgress(),
                connect_timeout_s=args.wait,
                stop_check=stops,
                state_path=out / STATE_FILE,
                resume=resumed,
            )
    finally:
        link.close()
        tlog.close()
    result = finish(mission, out, seed=None, truth_path=args.truth)
    return _print_result(result, out)


def _flight_log(
    out: pathlib.Path, state: "MissionState | None"
) -> "tuple[Resumed | None, TlogWriter]":
    """The flight's tlog in ``out``, and for a resumed search what it flew before: its track
    from the earlier logs (the new log is ``flight-resume-N.tlog`` beside them, and the
    earlier report is kept as ``report-before-resume-N.json``)."""
    from companion.rebuild import flown_track, search_logs, take_over_number
    from companion.runner import Resumed
    from companion.tlog import TlogWriter

    logs = search_logs(out)
    resumed = None
    if state is not None and not (out / "flight.tlog").is_file():
        logging.getLogger("companion").warning(
            "%s: no flight.tlog: the track flown before the take-over is not counted (its "
            "area is searched again, not claimed)",
            out,
        )
    if state is not None:
        track, listening, origin, named = flown_track(logs, state.search_id)
        if not state.search_id and named:
            # A state from before searches were named: the search is the one its logs name.
            state = dataclasses.replace(state, search_id=named)
        resumed = Resumed(state, track, listening, origin)
    # After the highest take-over so far (not the count: a deleted log must not make the next
    # take-over write over a later one).
    n = max((k for p in logs if (k := take_over_number(p)) is not None), default=0) + 1
    name = f"flight-resume-{n}.tlog" if state is not None else "flight.tlog"
    if state is not None and (out / "report.json").is_file():
        # The flight resumed writes its own report: the earlier one is kept beside it.
        (out / "report.json").replace(out / f"report-before-resume-{n}.json")
    out.mkdir(parents=True, exist_ok=True)
    return resumed, TlogWriter(out / name, start_unix_us=int(time.time() * 1e6))


def _report(args: argparse.Namespace) -> int:
    from companion.config import load_search_config

    config = load_search_config(args.search)
    truth = args.truth
    if truth is None and (args.tlog.parent / "sitl" / "truth.json").is_file():
        truth = args.tlog.parent / "sitl" / "truth.json"
    why = None if truth is None else _not_a_file(truth)
    if why is not None:
        print(f"companion: error: --truth: {truth}: {why}", file=sys.stderr)
        return EXIT_USAGE
    from companion.outcome import EXIT_CODES, Outcome
    from companion.rebuild import logs_up_to, rebuild
    from companion.report import table, write_outputs

    out = args.out_dir or args.tlog.parent / "rebuilt"
    # The rebuilt report must not replace a flight's own (a rebuild's, it may).
    _unused(out, FLIGHT_MARKS, "give another folder (the default is <log folder>/rebuilt)")
    logs = logs_up_to(args.tlog)
    report, plot, home = rebuild(logs, config, truth)
    if len(logs) > 1:
        # A take-over's log continues a search: its victims found before are in the others.
        print(f"the search taken over, from its logs: {', '.join(p.name for p in logs)}")
    _writable(out)
    write_outputs(out, report, home, plot)
    print(table(report))
    print(f"outputs in {out}")
    return EXIT_CODES[Outcome(report.outcome)]  # as the flight's own exit


def _terminated(signum: int, frame: object) -> NoReturn:
    raise KeyboardInterrupt


def _campaign(args: argparse.Namespace) -> int:
    from companion.config import load_search_config

    if args.workers is not None and args.workers < 1:
        print(f"companion: error: --workers: {args.workers} must be at least 1", file=sys.stderr)
        return EXIT_USAGE
    if args.scheduler is not None and not args.scheduler.startswith(
        ("tcp://", "tls://", "inproc://")
    ):
        print(
            f"companion: error: --scheduler: {args.scheduler!r} is not tcp://HOST:PORT",
            file=sys.stderr,
        )
        return EXIT_USAGE
    config = load_search_config(args.search)
    faults = _link_fault_args(args)
    if not _sitl_accepts(args.world, args.seed, faults):
        return EXIT_USAGE
    from companion.campaign import MAX_RUNS, run_campaign, table

    if not 1 <= args.runs <= MAX_RUNS:
        print(f"companion: error: --runs: {args.runs} outside 1..{MAX_RUNS}", file=sys.stderr)
        return EXIT_USAGE

    out = _writable(_unused(_run_dir(args.out_dir), RUN_MARKS, "give another folder"))

    def progress(r: dict[str, Any], done: int, total: int) -> None:
        l1 = [v["error_m"]["l1"] for v in r.get("victims", []) if v.get("error_m")]
        err = f", mean L1 {sum(l1) / len(l1):.2f} m" if l1 else ""
        print(
            f"[{done}/{total}] seed {r['seed']}: {r['outcome']} {r.get('found', 0)}/"
            f"{r.get('expected_victims', '?')}{err} ({r.get('wall_s', 0)} s)",
            flush=True,
        )

    signal.signal(signal.SIGTERM, _terminated)  # as a Ctrl-C: the runs done are summarised
    summary = run_campaign(
        config,
        runs=args.runs,
        seed=args.seed,
        out_dir=out,
        world_path=args.world.resolve() if args.world else None,
        link_faults=faults,
        workers=args.workers,
        scheduler=args.scheduler,
        on_result=progress,
    )
    print(table(summary))
    print(f"summary in {out / 'campaign.json'}")
    if summary.get("interrupted"):
        print(
            f"companion: interrupted: the summary is of the {summary['runs']} of "
            f"{summary['runs_asked']} runs done",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    return 0


def _replay(args: argparse.Namespace) -> int:
    import socket

    from companion.tlog import replay

    kind, _, rest = args.to.partition(":")
    host, _, port_text = rest.rpartition(":")
    if kind != "udpout" or not host or not port_text.isdigit():
        print(f"companion: error: --to: {args.to!r} is not udpout:HOST:PORT", file=sys.stderr)
        return EXIT_USAGE
    port = int(port_text)
    try:
        if not 0 < port < 65536:
            raise ValueError(f"port {port} is not in 1..65535")
        addr = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)[0][4]
    except (OSError, ValueError) as exc:
        reason = exc.args[-1] if exc.args else exc
        print(f"companion: error: --to: {args.to!r}: {reason}", file=sys.stderr)
        return EXIT_USAGE
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:

        def send(raw: bytes) -> None:
            sock.sendto(raw, addr)

        n = replay(args.tlog, send, speed=args.speed)
    print(f"replayed {n} messages to {args.to}")
    return 0


def main_exit() -> None:
    """The console entry point (``avalanche-companion``): ``main`` with its exit code."""
    sys.exit(main())


if __name__ == "__main__":
    sys.exit(main())
