"""Keep tests/expected/figures.json in step with the committed benchmark records.

Why: the end-to-end tests assert bounds on a few figures (`tests/expected/figures.json`), and each
bound is only honest if it leaves a margin below (or above) what the code measures. The figures the
benchmarks also measure are copied into that file from their records in ``docs/records/``, with the
commit and machine they came from, so a reader sees the margin and a stale copy is caught:

* ``python3 -m tools.expected --write`` copies them from the records (after ``tools.results --run``);
* ``python3 -m tools.expected --check`` exits 1 when the file's copies differ from the records or a
  bound no longer holds for the recorded figure (a test runs it).

Figures no benchmark records (the tracker's restart gap, the landmark fit's recovery ratio) keep
the values their tests measured, written by hand in the file.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

from codec.bench.records import ROOT, read_records

EXPECTED = ROOT / "tests" / "expected" / "figures.json"
RECORDS = ROOT / "docs" / "records"


def _sadm_gain(records: dict) -> list[float]:
    splits = records["sadm_gain"]["figures"]["splits"]
    return [round(s["ensemble (default)"] - s["mean texture"], 2) for s in splits.values()][:1]


def _quant_sweep(field: str) -> Callable[[dict], list[float]]:
    def values(records: dict) -> list[float]:
        f = records["quant_sweep"]["figures"]
        return [round(row[field], 2) for row in f["rows"]
                if row["quality"] == f["default_quality"] and row["rounding"] == 0.5]
    return values


#: figure name -> (the record it comes from, the values it gives: one per split).
FROM_RECORDS: dict[str, tuple[str, Callable[[dict], list[float]]]] = {
    "demo.sadm_gain_db": ("demo", lambda r: [round(r["demo"]["figures"]["gain_db"], 2)]),
    "sadm_gain.ensemble_gain_db": ("sadm_gain", _sadm_gain),
    "bitstream.default_bits_per_frame": ("quant_sweep", _quant_sweep("total_bits")),
    "bitstream.default_loss_db": ("quant_sweep", _quant_sweep("loss_db")),
}


def recorded(records: dict) -> dict[str, dict]:
    """What the records give for each figure: values, record, commit, machine."""
    out = {}
    for name, (source, values) in FROM_RECORDS.items():
        record = records[source]
        git = record.get("git") or {}
        machine = record["machine"]
        out[name] = {"values": values(records), "record": f"docs/records/{source}.json",
                     "commit": (git.get("commit") or "")[:10],
                     "machine": f"{machine['cpu']} ({machine['simd']}, {machine['cores']} cores)"}
    return out


def problems(expected: dict, records: dict) -> list[str]:
    """Why the file is out of step with the records (empty: it is not)."""
    found = []
    for name, copy in recorded(records).items():
        entry = expected.get(name)
        if entry is None:
            found.append(f"{name}: missing from {EXPECTED.name}")
            continue
        if entry.get("from_record") != copy:
            found.append(f"{name}: the file says {entry.get('from_record')}, the records give {copy}")
        for value in copy["values"]:
            if "at_least" in entry and not value > entry["at_least"]:
                found.append(f"{name}: recorded {value} is not above the bound {entry['at_least']}")
            if "below" in entry and not value < entry["below"]:
                found.append(f"{name}: recorded {value} is not below the bound {entry['below']}")
    return found


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.expected", description=__doc__.splitlines()[0])
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--check", action="store_true", help="exit 1 if the file is out of step with the records")
    mode.add_argument("--write", action="store_true", help="copy the recorded figures into the file")
    args = parser.parse_args(argv)
    expected = json.loads(EXPECTED.read_text(encoding="utf-8"))
    records = read_records(RECORDS)
    if args.write:
        for name, copy in recorded(records).items():
            expected.setdefault(name, {})["from_record"] = copy
        EXPECTED.write_text(json.dumps(expected, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {EXPECTED.relative_to(ROOT)}")
    found = problems(expected, records)
    for line in found:
        print(f"tools.expected: {line}", file=sys.stderr)
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main())
