"""How far `sadm demo`'s headline figures move with the machine's arithmetic, measured on one machine.

Why: a figure in the README is a property of the code only if another CPU gets it too (issue 13:
a fresh AMD EPYC printed a SADM gain of +0.62 dB where an Intel Xeon printed +0.82). The ways in
which machines differ, each reproduced here in a fresh process running `sadm demo`:

* ``default`` - this machine as it is;
* ``opencv-scalar`` - OpenCV with its SIMD paths off (``cv2.setUseOptimized(False)``), which is how
  its AVX2 and AVX-512 builds round differently, seen from one CPU;
* ``blas-<kernel>`` - another OpenBLAS kernel (``OPENBLAS_CORETYPE``: Sandybridge, or Haswell on a
  machine that already runs Sandybridge's);
* ``blas-1-thread`` - one BLAS and OpenMP thread instead of the machine's count.

Prints each figure per configuration and its spread (largest minus smallest), and writes the
figures as a `codec.bench.records` record to ``--record FILE``. Run ``python3 -m tools.spread`` (four demos,
1-3 minutes each on 2 cores).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile

from codec.bench import records

#: (name, regular expression on the demo's output); each captures one number.
FIGURES: tuple[tuple[str, str], ...] = (
    ("sadm_face_db", r"^\s+sadm\s+(\d+\.\d+)"),
    ("mean_texture_face_db", r"^\s+mean_texture\s+(\d+\.\d+)"),
    ("sadm_gain_db", r"SADM gain over the mean texture: ([+-]\d+\.\d+) dB"),
    ("tracked_gain_db", r"landmarks as tracked .* gain ([+-]\d+\.\d+) dB"),
    ("train_equals_test_face_db", r"train = test .* SADM face (\d+\.\d+) dB"),
    ("model_bytes", r"model (\d+) bytes"),
    ("stream_bytes", r"quality \d+\): (\d+) bytes"),
    ("decoded_face_db", r"quality \d+\): .* decoded face PSNR (\d+\.\d+) dB"),
    ("refined_face_db", r"encoder-side refinement .* decoded face PSNR (\d+\.\d+) dB"),
)

_SCALAR_OPENCV = ("import cv2, sys; cv2.setUseOptimized(False); from codec.cli.main import main; "
                  "sys.exit(main(sys.argv[1:]))")
_PLAIN = "import sys; from codec.cli.main import main; sys.exit(main(sys.argv[1:]))"


def blas_kernel() -> str | None:
    """The OpenBLAS kernel this process runs (threadpoolctl's 'architecture'), or None."""
    from threadpoolctl import threadpool_info

    for info in threadpool_info():
        if info.get("internal_api") == "openblas":
            return info.get("architecture")
    return None


def configurations() -> list[tuple[str, str, dict[str, str]]]:
    """(name, python code to run, environment changes) for each configuration measured."""
    kernel = blas_kernel()
    other = "Haswell" if (kernel or "").lower() == "sandybridge" else "Sandybridge"
    return [
        ("default", _PLAIN, {}),
        ("opencv-scalar", _SCALAR_OPENCV, {}),
        (f"blas-{other.lower()}", _PLAIN, {"OPENBLAS_CORETYPE": other}),
        ("blas-1-thread", _PLAIN, {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}),
    ]


def parse_figures(text: str) -> dict[str, float]:
    """The headline figures in a demo's printed output (missing ones are left out)."""
    found = {}
    for name, pattern in FIGURES:
        match = re.search(pattern, text, re.MULTILINE)
        if match:
            found[name] = float(match.group(1))
    return found


def run_demo(code: str, env_changes: dict[str, str], out: str) -> dict[str, float]:
    env = dict(os.environ, **env_changes)
    result = subprocess.run([sys.executable, "-c", code, "demo", "--out", out], capture_output=True, text=True,
                            env=env, check=False)
    if result.returncode != 0:
        last = (result.stderr.strip().splitlines() or ["no message"])[-1]
        raise SystemExit(f"spread: sadm demo ({' '.join(env_changes) or 'as is'}) failed: {last}")
    return parse_figures(result.stdout)


def spreads(runs: dict[str, dict[str, float]]) -> dict[str, float]:
    """Largest minus smallest value of each figure over the configurations."""
    names = [name for name, _ in FIGURES if all(name in r for r in runs.values())]
    return {name: max(r[name] for r in runs.values()) - min(r[name] for r in runs.values()) for name in names}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.spread", description=__doc__.splitlines()[0])
    records.add_record_option(parser, json_alias=True)
    args = parser.parse_args(argv)
    runs: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as scratch:
        for name, code, env in configurations():
            print(f"running sadm demo: {name} ...", file=sys.stderr, flush=True)
            runs[name] = run_demo(code, env, os.path.join(scratch, name))
    spread = spreads(runs)
    names = list(runs)
    print(f"{'figure':28s}" + "".join(f"{n:>18s}" for n in names) + f"{'spread':>10s}")
    for figure in spread:
        print(f"{figure:28s}" + "".join(f"{runs[n][figure]:18.2f}" for n in names) + f"{spread[figure]:10.2f}")
    records.save(args.record, "spread", {"runs": runs, "spread": spread, "blas_kernel": blas_kernel()}, argv)
    return 0


def markdown(record: dict) -> str:
    """The record as a table: each headline figure per configuration, and its spread."""
    f = record["figures"]
    names = list(f["runs"])
    lines = ["| figure | " + " | ".join(names) + " | spread |", "|---|" + "---|" * (len(names) + 1)]
    for figure, spread in f["spread"].items():
        digits = 0 if figure.endswith("bytes") else 2
        cells = " | ".join(f"{f['runs'][n][figure]:.{digits}f}" for n in names)
        lines.append(f"| {figure} | {cells} | {spread:.{digits}f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
