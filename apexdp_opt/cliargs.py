"""Command-line plumbing shared by `apexdp` (apexdp_opt.cli) and the experiments' scripts: a parser
whose errors are one line and exit 2, argument types that name the bad value, the sweep and
lap-model flags, and one runner that turns bad input into `prog: error: ...` and exit status 2
instead of a traceback."""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

from .errors import ApexError
from .assets import load_assets
from .model import CarConfig, LapModel
from .runstore import RUN_FILE
from .tasks import DEFAULT_CASE_TIMEOUT_S

# Exit statuses: bad input; a case or solve that failed; interrupted (the finished cases are kept)
EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED = 2, 1, 130
# flags that say how to run, not what: the only ones --resume takes (the rest come from run.json)
HOW_FLAGS = ("--resume", "--jobs", "--scheduler", "--quiet", "--case-timeout")


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit status 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


def run_guarded(prog: str, body: Callable[[], int]) -> int:
    """body()'s exit status; bad input (ApexError, an unwritable output) prints `prog: error: ...`
    and gives 2; output piped into a reader that closed it (e.g. `head`) ends quietly with 1; a
    problem too large for this machine's memory is one line and 1 (the structured method at 10^7
    points asked for 2.7 GiB more beyond 19.7 GB: measured), not a traceback."""
    try:
        return body()
    except ApexError as exc:
        sys.stderr.write(f"{prog}: error: {exc}\n")
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_FAILED
    except OSError as exc:  # an output that cannot be written after all
        sys.stderr.write(f"{prog}: error: {exc.filename or ''}: {exc.strerror or exc}\n")
        return EXIT_BAD_INPUT
    except MemoryError as exc:
        sys.stderr.write(f"{prog}: out of memory: {exc}\n")
        return EXIT_FAILED


def sweep_status(interrupted: bool, failed: bool) -> int:
    """A sweep's exit status: 130 interrupted, 1 when a case failed, else 0."""
    return EXIT_INTERRUPTED if interrupted else EXIT_FAILED if failed else 0


def number(low: float = -math.inf, high: float = math.inf, low_open: bool = False) -> Callable[[str], float]:
    """argparse type: a finite float in [low, high] (or (low, high]); the error names the value,
    and argparse names the flag."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or value < low or value > high or (low_open and value == low):
            bound = f"{'>' if low_open else '>='} {low:g}" + (f" and <= {high:g}" if math.isfinite(high) else "")
            raise argparse.ArgumentTypeError(f"must be a finite number {bound}, got {text!r}")
        return value
    return parse


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return value


def csv_list(valid: Sequence[str]) -> Callable[[str], list[str]]:
    def parse(text: str) -> list[str]:
        items = [t.strip() for t in text.split(",") if t.strip()]
        bad = [t for t in items if t not in valid]
        if bad or not items:
            raise argparse.ArgumentTypeError(f"unknown {bad or text!r}; valid: {','.join(valid)}")
        return items
    return parse


def add_lap_args(p: argparse.ArgumentParser, power_zero_is_none: bool = False) -> None:
    """--drag-coeff and --power-kw of the lap model, defaults from LapModel."""
    lap = LapModel()
    power_kw = None if lap.power_w is None else lap.power_w / 1e3
    p.add_argument("--drag-coeff", type=number(0.0), default=lap.drag_coeff_kg_per_m,
                   help=f"lap problem: drag k_d [kg/m] (default {lap.drag_coeff_kg_per_m:g})")
    p.add_argument("--power-kw", type=number(0.0, low_open=not power_zero_is_none), default=power_kw,
                   help=f"lap problem: power [kW] (default {power_kw:g}" + ("; 0: the car's own)" if power_zero_is_none
                                                                             else ")"))


# The studies' car unless told otherwise: the Porsche 911 GT3 on slicks with its largest spoiler.
STUDY_CAR = ("Porsche 911 GT3", "Slick", "RS")


def add_line_args(p: argparse.ArgumentParser) -> None:
    """The line flags of `apexdp line` and experiments/lines.py (MODEL.md §11), the lap model's too."""
    from .line.api import DEFAULT_SPACING_M, OBJECTIVES
    from .line.band import DEFAULT_MARGIN_M
    from .line.objectives import LINE_METHODS

    p.add_argument("--objective", choices=OBJECTIVES, default="curvature", help="the line's objective (default curvature)")
    p.add_argument("--method", choices=LINE_METHODS, default=LINE_METHODS[0],
                   help=f"the convex line method (default {LINE_METHODS[0]})")
    p.add_argument("--margin-m", type=number(0.0), default=DEFAULT_MARGIN_M,
                   help=f"safety margin kept from each road edge beyond half the car's width [m] (default {DEFAULT_MARGIN_M:g})")
    p.add_argument("--spacing-m", type=number(0.0, low_open=True), default=DEFAULT_SPACING_M,
                   help=f"grid step of the line and of its certified lap [m] (default {DEFAULT_SPACING_M:g})")
    p.add_argument("--route", choices=("nlp", "sequential", "both"), default="nlp",
                   help="--objective time: route (b) IPOPT (nlp, default), route (a) sequential convex steps, or both")
    p.add_argument("--max-steps", type=positive_int, help="--objective time: step limit of route (a)")
    p.add_argument("--out", type=Path, help="write the line (the database's raceline CSV + offset_m, speed_mps) "
                                            "and a JSON beside it with the certified interval")
    p.add_argument("--figure", type=Path, help="draw the band, the line coloured by speed and a zoom on its slowest "
                                               "corner (png, svg or pdf)")
    add_lap_args(p)


def add_table_args(p: argparse.ArgumentParser) -> None:
    """A car as tables (MODEL.md §12): `apexdp tables`."""
    p.add_argument("--ggv", type=Path, required=True, help="g-g-v table: v_mps, ax_max_mps2, ay_max_mps2[, ax_brake_max_mps2]")
    p.add_argument("--ax-machines", type=Path, help="machine table: v_mps, ax_max_machines_mps2 (default: none)")
    p.add_argument("--ggv-exponent", type=number(1.0, 2.0), default=1.0,
                   help="p of the combined limit (|ax|/ax_max)^p + (|ay|/ay_max)^p <= 1 (1: diamond, default; 2: ellipse)")
    p.add_argument("--mass-kg", type=number(0.0, low_open=True), required=True)
    p.add_argument("--drag-coeff", type=number(0.0), default=0.0, help="k_d [kg/m] (drag force k_d v²)")
    p.add_argument("--v-max-kmh", type=number(0.0, low_open=True), required=True, help="top speed; the tables must reach it")
    p.add_argument("--friction-map", type=Path,
                   help="friction factor along the line: one column mu per point, or s_m, mu along the line")
    p.add_argument("--initial-speed-kmh", type=number(0.0), help="an open line starts at exactly this speed")


def add_car_args(p: argparse.ArgumentParser) -> None:
    """--car, --tires and --spoiler of a study, defaults STUDY_CAR."""
    car, tires, spoiler = STUDY_CAR
    p.add_argument("--car", default=car, help=f"car name (default {car})")
    p.add_argument("--tires", default=tires, help=f"tire option (default {tires})")
    p.add_argument("--spoiler", default=spoiler, help=f"spoiler option (default {spoiler})")


def add_convex_method_arg(p: argparse.ArgumentParser) -> None:
    """--method: the convex method whose certified optimum a study uses (default clarabel-direct)."""
    from .methods import CONVEX_METHODS

    p.add_argument("--method", choices=CONVEX_METHODS, default=CONVEX_METHODS[0],
                   help=f"the certified optimum's method (default {CONVEX_METHODS[0]})")


def config_of(args: argparse.Namespace) -> CarConfig:
    """The configuration --car, --tires and --spoiler name, from the built-in assets."""
    return load_assets().car(args.car).configure(args.tires, args.spoiler)


def positive_ints(text: str) -> list[int]:
    """argparse type: a comma-separated list of integers >= 1, e.g. 1,2,4,8."""
    return [positive_int(t.strip()) for t in text.split(",")]


def lap_model_of(args: argparse.Namespace) -> LapModel:
    """The LapModel of --drag-coeff and --power-kw (0 kW, where allowed: the car's own power)."""
    return LapModel(drag_coeff_kg_per_m=args.drag_coeff, power_w=args.power_kw * 1e3 if args.power_kw else None)


def add_sweep_args(p: argparse.ArgumentParser) -> None:
    """--jobs, --scheduler, --resume and --quiet, the same for compare.py and the studies."""
    p.add_argument("--jobs", type=_jobs, default="auto",
                   help="N > 1: an embedded Dask LocalCluster of N worker processes; 1: this process; auto "
                        "(default): one worker per core when the planned work pays for the cluster's start")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run the cases on this Dask scheduler (tcp://host:8786)")
    p.add_argument("--resume", type=Path, metavar="DIR",
                   help="finish the run in DIR: its arguments from DIR/run.json, only the cases not in DIR/cases.jsonl")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--case-timeout", type=float, default=DEFAULT_CASE_TIMEOUT_S, metavar="S",
                   help=f"budget per case [s] (default {DEFAULT_CASE_TIMEOUT_S:g}): solvers get its remainder as "
                        "their time limits; a case over it is recorded as status timeout and the sweep goes on")


def parse_sweep_args(p: argparse.ArgumentParser, argv: Sequence[str] | None,
                     how_flags: Sequence[str] = HOW_FLAGS) -> argparse.Namespace:
    """Parse `argv`; with --resume DIR, the run's own arguments from DIR/run.json and only the
    `how_flags` from the command line. Sets args.argv (what run.json keeps) and args.out = DIR."""
    given = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(given)
    args.argv = given
    if args.resume is not None:
        extra = [a.split("=")[0] for a in given if a.startswith("--") and a.split("=")[0] not in how_flags]
        if extra:
            p.error(f"--resume takes the run's arguments from {args.resume / RUN_FILE}; drop {', '.join(extra)}")
        try:
            stored = json.loads((args.resume / RUN_FILE).read_text(encoding="utf-8"))["argv"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            p.error(f"--resume {args.resume}: no readable {RUN_FILE} ({exc})")
        how = args
        args = p.parse_args(stored)
        args.argv, args.out = stored, how.resume
        for flag in how_flags:
            name = flag.lstrip("-").replace("-", "_")
            setattr(args, name, getattr(how, name))
    if args.jobs != "auto" and args.jobs < 1:
        p.error("--jobs needs N >= 1 or auto")
    if not (args.case_timeout > 0 and math.isfinite(args.case_timeout)):
        p.error(f"--case-timeout needs a finite number of seconds > 0, got {args.case_timeout:g}")
    if args.scheduler is not None and args.jobs not in (1, "auto"):
        p.error("--jobs starts an embedded cluster; with --scheduler the cluster's own workers run the cases")
    return args



def parse_study_args(p: argparse.ArgumentParser, argv: Sequence[str] | None) -> argparse.Namespace:
    """parse_sweep_args for a study over the racetrack database: --racetracks is required unless
    --resume takes it from the run's own arguments."""
    args = parse_sweep_args(p, argv)
    if args.racetracks is None:
        p.error("the following arguments are required: --racetracks")
    return args

def _jobs(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of worker processes or auto, got {text!r}") from None
