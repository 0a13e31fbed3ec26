"""`sadm demo`'s figures and printed text as a record (`codec.bench.records`).

Why: the README shows what `sadm demo` prints; this runs the demo exactly as `sadm demo` does
(`codec.cli.demo.demo`, same outputs in ``--out``, default ``sadm-demo`` as the command's) and writes
its figures and the text it printed, so the README's block is generated from a record rather than
pasted. The product (`codec`) never imports `tools`; this module imports the product.

Run ``python3 -m tools.demo_record [--out DIR] --record FILE``.
"""

from __future__ import annotations

import argparse
import sys

from codec.bench import records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.demo_record", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="sadm-demo", help="folder for the demo's outputs (default sadm-demo)")
    records.add_record_option(parser)
    args = parser.parse_args(argv)
    from codec.cli.demo import demo
    from codec.errors import SadmError

    try:
        result = demo(args.out)
    except SadmError as exc:
        sys.stderr.write(f"sadm: error: {exc}\n")
        return 2
    argv = sys.argv[1:] if argv is None else argv
    records.save(args.record, "demo_record", result.figures, argv, prefix="sadm demo", text=result.text)
    return 0


def markdown(record: dict) -> str:
    """What `sadm demo` printed, as a code block."""
    return "```\n" + record["text"] + "```\n"


if __name__ == "__main__":
    sys.exit(main())
