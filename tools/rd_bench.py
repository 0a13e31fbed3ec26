"""``python3 -m tools.rd_bench VIDEO --train A:B --test C:D --out DIR`` is ``sadm bench ...``.

The benchmark is part of the product (`codec.bench`: ``sadm bench`` must not reach into tools/);
this module is its ``python3 -m`` entry, the name `tools.results` runs it by, and keeps the names
older code imported from here.
"""

from __future__ import annotations

import sys

from codec.bench.methods import ALIASES, CONVENTIONAL, METHODS, OURS, OVERLAP_LABEL, REFINED
from codec.bench.plotting import plot_per_frame, plot_rd, side_by_side_still
from codec.bench.report import headline, markdown, summary, table_markdown, write_csv
from codec.bench.run import assemble, command_line, default_jobs, run_bench, write_outputs
from codec.bench.running import ConventionalRunner, Progress, conventional_point, run_ours
from codec.bench.scoring import Point, bar_check, bd_table, curves, rate_measures, score_frames, texture_payoff
from codec.cli.bench import add_arguments, add_commands, cmd_bench

__all__ = [
    "ALIASES", "CONVENTIONAL", "METHODS", "OURS", "OVERLAP_LABEL", "REFINED", "ConventionalRunner", "Point",
    "Progress", "add_arguments", "add_commands", "assemble", "bar_check", "bd_table", "cmd_bench", "command_line",
    "conventional_point", "curves", "default_jobs", "headline", "main", "markdown", "plot_per_frame", "plot_rd",
    "rate_measures", "run_bench", "run_ours", "score_frames", "side_by_side_still", "summary", "table_markdown",
    "texture_payoff", "write_csv", "write_outputs",
]


def main(argv: list[str] | None = None) -> int:
    """``python3 -m tools.rd_bench ...`` is ``sadm bench ...``."""
    from codec.cli.main import main as sadm_main

    return sadm_main(["bench", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    raise SystemExit(main())
