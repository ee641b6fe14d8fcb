"""``cdpr-bench gui``: the operator's window (PySide6 + pyqtgraph, imported only here, lazily)."""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
from pathlib import Path

from app.cli.backend_options import add_backend_arguments, bench_choice, speed_flag
from app.cli.catalog_option import add_catalog_option
from app.cli.option_types import seed_number
from app.errors import EXIT_FAILED, EXIT_OK, UsageError
from app.outputs import check_new_file

REPOSITORY = Path(__file__).resolve().parents[3]
"""The checkout this module belongs to (its protocols/ folder is the default list)."""

INSTALL = "pip install -e '.[gui]'"
DEFAULT_OUT = Path("out/gui")
SCREENSHOT_STATES = ("idle", "setup", "run", "results", "review", "history")
"""The states ``--screenshot`` pictures (``app.gui.main.PICTURES``)."""


def register(commands: argparse._SubParsersAction) -> None:
    p = commands.add_parser(
        "gui",
        help="the operator's window: protocols, live bench, release tests, results, review",
        description=(
            "The operator's window. With a backend: choose a protocol, connect, watch the "
            "channels and the pretension, run the repetitions live, read the results (the same "
            "recordings, summary.json and report.md as 'run'). Without one: review recordings."
        ),
        epilog="example: cdpr-bench gui --simulated-hardware --speed 10",
    )
    add_backend_arguments(p, required=False)
    p.add_argument("--protocol", type=Path, default=None, metavar="FILE.toml",
                   help="protocol to select at start (default: tmd from the protocols folder)")
    p.add_argument("--protocols", type=Path, default=None, metavar="DIR",
                   help="folder of protocols listed in the window (default: protocols/)")
    p.add_argument("--open", type=Path, default=None, metavar="FILE.h5",
                   help="recording to review at start (complete, aborted, failed or "
                        "interrupted)")
    p.add_argument("--speed", default=None, metavar="realtime|max|FACTOR",
                   help="simulated bench: pace of the decay (default realtime; 10 with "
                        "--screenshot)")
    p.add_argument("--seed", type=seed_number, default=1,
                   help="simulated bench: noise seed, repetition k uses seed + k (default 1)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND@SECONDS",
                   help="simulated bench: inject a fault in every repetition (see 'record')")
    p.add_argument("--bench", type=Path, default=None, metavar="FILE.toml",
                   help="channel map (default: the repository's daq/bench.toml); the "
                        "calibration panel writes its results into this file")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="each run writes a new folder in DIR (default: the folder of the last "
                        "session, else out/gui)")
    add_catalog_option(p)
    p.add_argument("--log", type=Path, default=None, metavar="FILE",
                   help="log file of the window (default DIR/gui.log, rotated at 1 MB)")
    p.add_argument("--screenshot", type=Path, default=None, metavar="FILE.png",
                   help="save a picture of the window in one state (--screenshot-state), then "
                        "exit; remembers nothing")
    p.add_argument("--screenshot-state", choices=SCREENSHOT_STATES, default=None,
                   help="idle: just opened; setup: connected, live values; run: a simulated "
                        "repetition in the middle of its decay; results: after a whole "
                        "simulated protocol; review: the --open file; history: the --catalog "
                        "recordings (default: review with "
                        "--open, else run)")
    p.set_defaults(run=run)


def _protocols_dir(args: argparse.Namespace) -> Path:
    if args.protocols is not None:
        return args.protocols
    here = Path("protocols")
    return here if here.is_dir() else REPOSITORY / "protocols"


def run(args: argparse.Namespace) -> int:
    from app.protocol import ProtocolError, load_protocol
    from app.run_setup import check_choice
    from daq.calibration import load_bench
    from daq.errors import ConfigurationError
    from daq.simulated import Fault
    from daq.variability import parse_variability

    for module in ("PySide6", "pyqtgraph"):
        if importlib.util.find_spec(module) is None:
            raise UsageError(f"the window needs PySide6 and pyqtgraph ({module} is missing): "
                             f"{INSTALL}")
    state = _screenshot_state(args)
    if args.open is not None and not args.open.is_file():
        raise UsageError(f"--open {args.open}: no such file")
    speed = speed_flag(args.speed or {"run": "10", "results": "max"}.get(state, "realtime"))
    try:
        faults = tuple(Fault.parse(text) for text in args.fault)
        channels = load_bench(args.bench)
        if args.protocol is not None:
            load_protocol(args.protocol)
        if args.bench_variability is not None:
            parse_variability(args.bench_variability)
        requested = bench_choice(args, speed=speed, seed=args.seed, faults=faults)
        check_choice(requested, shunt_check=args.shunt_check)  # also with no backend (review)
    except (ValueError, ProtocolError, ConfigurationError) as err:  # RunSetupError too
        raise UsageError(str(err)) from err
    if math.isinf(speed) and state == "run":
        raise UsageError("--screenshot-state run needs a finite --speed (a factor such as 10)")
    headless = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if headless and not os.environ.get("QT_QPA_PLATFORM"):
        if args.screenshot is None:
            raise UsageError("no display: run it on the bench PC's desktop, or set "
                             "QT_QPA_PLATFORM=offscreen (or use --screenshot)")
        os.environ["QT_QPA_PLATFORM"] = "offscreen"

    from app.gui.main import run_window, screenshot
    from app.gui.settings import WindowSettings, user_settings_file
    from app.gui.window import GuiOptions

    settings_file = None if state else user_settings_file()
    out = args.out or WindowSettings(settings_file).out_root or DEFAULT_OUT
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise UsageError(f"--out {out}: cannot create it: {err}") from err
    options = GuiOptions(choice=None if args.backend is None else requested, channels=channels,
                         protocols_dir=_protocols_dir(args), out_root=out,
                         log_path=args.log or out / "gui.log",
                         protocol=args.protocol, open_file=args.open, bench_path=args.bench,
                         shunt_check=args.shunt_check,
                         bench_variability=args.bench_variability,
                         settings_file=settings_file, catalogue=args.catalog)
    if state:
        try:
            screenshot(options, args.screenshot, state)
        except (TimeoutError, RuntimeError, OSError) as err:
            print(f"cdpr-bench gui: {err} (log: {options.log_path})", file=sys.stderr)
            return EXIT_FAILED
        print(f"screenshot ({state}): {args.screenshot}")
        return EXIT_OK
    return run_window(options)


def _screenshot_state(args: argparse.Namespace) -> str:
    """The state ``--screenshot`` pictures ('' without --screenshot); the backend it needs
    (simulated, or none to review) is set on ``args``."""
    if args.screenshot is None:
        if args.screenshot_state is not None:
            raise UsageError("--screenshot-state names what --screenshot pictures: give "
                             "--screenshot FILE.png too")
        return ""
    if args.backend == "ni":
        raise UsageError("--screenshot runs the simulated bench: use --simulated-hardware")
    check_new_file(args.screenshot, "--screenshot", ("png",))
    state = args.screenshot_state or ("review" if args.open is not None else "run")
    if state == "review" and args.open is None:
        raise UsageError("--screenshot-state review pictures the review of a file: give "
                         "--open FILE.h5")
    if state != "review" and args.open is not None:
        raise UsageError(f"--open pictures the review of its file, not the {state} state: "
                         "drop --open or --screenshot-state")
    if state != "review":
        args.backend = "simulated"
    return state
