"""The ``sadm bench`` command line: its options, their parsing, and the command that reproduces a run."""

from __future__ import annotations

import argparse
import math

from codec.bench.methods import (
    ALIASES,
    DEFAULT_APPEARANCE_RATES,
    DEFAULT_IMAGE_QUALITIES,
    DEFAULT_QUALITIES,
    DEFAULT_RATE_STEPS,
    DEFAULT_SURROUND_QUALITIES,
    METHODS,
    OVERLAP_LABEL,
)
from codec.bench.run import command_line, run_bench
from codec.bench.scoring import jsonable
from codec.cli.argtypes import whole_number
from codec.encoder import DEFAULT_QUALITY


def _int_list(low: int, high: int):
    def parse(text: str) -> list[int]:
        try:
            values = [int(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected whole numbers separated by commas") from None
        if not values or any(not low <= v <= high for v in values):
            raise argparse.ArgumentTypeError(f"{text!r}: each value must be in {low}..{high}")
        return sorted(set(values))
    return parse


def _steps(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected numbers separated by commas") from None
    if any(not (v > 1.0 and math.isfinite(v)) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: each multiple of the floor must be > 1")
    return sorted(set(values))


def _rates(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected rates in kbit/s separated by commas") from None
    if not values or any(not (0.1 <= v <= 10000.0) for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: each rate must be in 0.1..10000 kbit/s")
    return sorted(set(values))


def _methods(text: str) -> list[str]:
    chosen: list[str] = []
    for name in (v.strip() for v in text.split(",") if v.strip()):
        expanded = ALIASES.get(name, (name,) if name in METHODS else None)
        if expanded is None:
            raise argparse.ArgumentTypeError(
                f"unknown method {name!r}; choose from {', '.join(METHODS)} or {', '.join(ALIASES)}")
        chosen += [m for m in expanded if m not in chosen]
    if not chosen:
        raise argparse.ArgumentTypeError("no method given")
    return chosen


def _regressors(text: str) -> list[str]:
    from codec.model.sadm import REGRESSORS

    known = (*REGRESSORS, "ensemble")
    names = list(known) if text == "all" else [v.strip() for v in text.split(",") if v.strip()]
    bad = [n for n in names if n not in known]
    if bad:
        raise argparse.ArgumentTypeError(f"unknown regressor {bad[0]!r}; choose from {', '.join(known)} or all")
    return names

_jobs = whole_number(1)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from codec.model.sadm import CHOICES, DEFAULT_REGRESSOR

    parser.add_argument("video", help="clip (.mp4, .y4m, PNG folder), or 'carphone' for the bundled clip")
    parser.add_argument("--train", required=True, help="half-open frame range A:B to train the model on")
    parser.add_argument("--test", required=True, help="half-open frame range C:D to code and score")
    parser.add_argument("--out", required=True, help="output folder (refused if it exists, unless --force)")
    parser.add_argument("--methods", type=_methods, default=list(METHODS),
                        help=f"comma list of {', '.join(METHODS)}, or {', '.join(ALIASES)} (default all)")
    parser.add_argument("--qualities", type=_int_list(0, 100), default=list(DEFAULT_QUALITIES),
                        help="sadm/texture qualities 0..100 (default " + ",".join(map(str, DEFAULT_QUALITIES)) + ")")
    parser.add_argument("--image-qualities", type=_int_list(1, 100), default=list(DEFAULT_IMAGE_QUALITIES),
                        help="JPEG/WebP qualities of the pixel methods (default "
                             + ",".join(map(str, DEFAULT_IMAGE_QUALITIES)) + ")")
    parser.add_argument("--shape-quality", type=int, default=DEFAULT_QUALITY, choices=range(0, 101),
                        metavar="0..100", help="quality of the pose + b_s stream beside the pixel methods' images "
                                               f"(default {DEFAULT_QUALITY}, the codec's default)")
    parser.add_argument("--rate-steps", type=_steps, default=list(DEFAULT_RATE_STEPS),
                        help="conventional targets as multiples of each codec's floor (default "
                             + ",".join(f"{v:g}" for v in DEFAULT_RATE_STEPS) + ")")
    parser.add_argument("--appearance-rates", type=_rates, default=list(DEFAULT_APPEARANCE_RATES),
                        help="target rates (kbit/s, all in, model excluded) of the appearance layer's curve "
                             "(default " + ",".join(f"{v:g}" for v in DEFAULT_APPEARANCE_RATES) + ")")
    parser.add_argument("--surround-qualities", type=_int_list(0, 100), default=list(DEFAULT_SURROUND_QUALITIES),
                        help="--quality values of the surround layer's curve, each coding at its setting of the "
                             "layer's ladder (default "
                             + ",".join(str(v) for v in DEFAULT_SURROUND_QUALITIES) + ")")
    parser.add_argument("--regressor", choices=CHOICES, default=DEFAULT_REGRESSOR,
                        help=f"SADM regressor to train (default {DEFAULT_REGRESSOR})")
    parser.add_argument("--texture-components", type=_jobs, default=None,
                        help="texture components of the model (default 30; fewer than the training frames)")
    parser.add_argument("--regressors", type=_regressors, default=[],
                        help="also a sadm-<name> curve per listed regressor (comma list or 'all')")
    parser.add_argument("--jobs", type=_jobs, default=None,
                        help="parallel processes for the conventional codecs (default: the usable cores)")
    parser.add_argument("--force", action="store_true", help="replace an existing output folder of a previous bench")
    parser.add_argument("--allow-overlap", action="store_true",
                        help=f"allow test frames that are also training frames (reported as '{OVERLAP_LABEL}')")
    from codec.bench import records

    records.add_record_option(parser)


def add_commands(sub) -> None:
    """Register ``sadm bench`` on the main parser's sub-command set."""
    bench = sub.add_parser("bench", help="rate-distortion benchmark: SADM vs texture updating vs x264/x265/AV1/VP9")
    add_arguments(bench)
    bench.set_defaults(handler=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    result = run_bench(args)
    print(result["summary"])
    if args.record:
        from codec.bench import records

        figures = {k: v for k, v in jsonable(result).items() if k != "summary"}
        figures["points"] = [{k: v for k, v in p.items() if k != "per_frame"} for p in figures["points"]]
        records.save(args.record, "rd_bench", figures, [], prefix=command_line(args))
    return 0
