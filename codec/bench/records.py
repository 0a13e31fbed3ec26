"""One record format for every figure a benchmark prints (those in tools/, and `sadm bench`).

Why: a figure in the README is only worth what a reader can check, so every benchmark writes what it
printed as data, with what it takes to reproduce it and to judge how far it may move elsewhere: the
command as a user types it, the library versions, the CPU and its SIMD level, the BLAS in use and
its threads, the git commit and the date. `tools.results` turns the committed records
(``docs/records/*.json``) into ``docs/results.md`` and the README's generated blocks.

A record is one JSON object::

    {"format": "sadm-record/1", "tool": "sadm_gain", "command": "python3 -m tools.sadm_gain",
     "figures": {...}, "text": "... (optional: what the tool printed)",
     "machine": {"cpu": ..., "simd": "avx2", "cores": 2, "blas": [...], "openblas_coretype": null},
     "versions": {"python": ..., "numpy": ..., ...}, "git": {"commit": ..., "dirty": false},
     "date": "2026-12-17T16:50:00Z"}

Figures are plain JSON (numbers, strings, lists, nested dicts); NumPy values are converted and a
non-finite float is stored as null, since JSON has no infinity.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import math
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Iterator, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

FORMAT = "sadm-record/1"
ROOT = Path(__file__).resolve().parents[2]
#: Library -> the distributions that may provide it (the first installed one is reported).
LIBRARIES: dict[str, tuple[str, ...]] = {
    "numpy": ("numpy",),
    "scipy": ("scipy",),
    "scikit-learn": ("scikit-learn",),
    "opencv": ("opencv-contrib-python-headless", "opencv-python-headless", "opencv-contrib-python",
               "opencv-python"),
    "dlib": ("dlib-bin", "dlib"),
    "av": ("av",),
    "constriction": ("constriction",),
    "construct": ("construct",),
}
#: What "uncommitted changes" means for a record: changes to the code that produces figures.
CODE_PATHS = ("codec", "bitstream", "tools", "pyproject.toml")
#: Options a tool takes to write its record: left out of the command the record reproduces.
RECORD_OPTIONS = ("--record", "--json")


def library_versions() -> dict[str, str | None]:
    """Python's and each library's installed version (None when it is not installed)."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name, distributions in LIBRARIES.items():
        versions[name] = None
        for distribution in distributions:
            with contextlib.suppress(metadata.PackageNotFoundError):
                versions[name] = metadata.version(distribution)
                break
    return versions


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU's model name from /proc/cpuinfo (or what the platform says where there is none)."""
    text = _cpuinfo() if cpuinfo is None else cpuinfo
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("model name", "Processor", "cpu model"):
            return value.strip()
    return platform.processor() or platform.machine()


def simd_level(cpuinfo: str | None = None) -> str:
    """The widest x86 vector extension the CPU flags show: "avx512", "avx2", "avx", "sse4_2" or "unknown".

    It decides which kernels OpenBLAS and OpenCV pick, and so the last bits of every float figure.
    """
    text = _cpuinfo() if cpuinfo is None else cpuinfo
    flags: set[str] = set()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            flags = set(value.split())
            break
    for level, flag in (("avx512", "avx512f"), ("avx2", "avx2"), ("avx", "avx"), ("sse4_2", "sse4_2")):
        if flag in flags:
            return level
    return "unknown"


def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return ""


def blas_info() -> list[dict[str, Any]]:
    """The BLAS and OpenMP libraries NumPy and SciPy loaded (threadpoolctl): API, kernel
    architecture, threads, version."""
    import numpy  # noqa: F401  (load the BLAS before asking which one is loaded)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    keys = ("user_api", "internal_api", "architecture", "num_threads", "version")
    return [{**{key: pool.get(key) for key in keys}, "loaded_by": _loaded_by(pool.get("filepath") or "")}
            for pool in threadpool_info()]


def _loaded_by(filepath: str) -> str:
    """The package folder a shared library came with (e.g. "numpy.libs"), to tell the BLAS copies apart."""
    parts = Path(filepath).parts
    for marker in ("site-packages", "dist-packages"):
        if marker in parts and parts.index(marker) + 1 < len(parts) - 1:
            return parts[parts.index(marker) + 1]
    return Path(filepath).parent.name


def machine() -> dict[str, Any]:
    """What the figures ran on: CPU model, SIMD level, cores, BLAS, OPENBLAS_CORETYPE."""
    return {"cpu": cpu_model(), "simd": simd_level(), "cores": os.cpu_count(), "machine": platform.machine(),
            "system": platform.system(), "blas": blas_info(),
            "openblas_coretype": os.environ.get("OPENBLAS_CORETYPE")}


def git_state(root: Path = ROOT) -> dict[str, Any] | None:
    """The commit the code ran at, and whether its code (`CODE_PATHS`) had uncommitted changes (None
    outside git). Documentation does not count: regenerating the docs must not mark a record dirty."""
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "--",
                                 *CODE_PATHS], capture_output=True, text=True, timeout=10, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": commit, "dirty": bool(status.strip())}


def command_line(argv: Sequence[str], prefix: str) -> str:
    """The command as a user types it: ``prefix`` and the arguments, without the record options."""
    kept: list[str] = []
    skip = False
    for arg in argv:
        if skip:
            skip = False
            continue
        if arg in RECORD_OPTIONS:
            skip = True
            continue
        if arg.split("=", 1)[0] in RECORD_OPTIONS:
            continue
        kept.append(arg)
    return " ".join([prefix, *(shlex.quote(a) for a in kept)])


def plain(value: Any) -> Any:
    """``value`` as plain JSON: NumPy scalars and arrays to numbers and lists, tuples to lists, keys to
    strings, non-finite floats to None."""
    if isinstance(value, dict):
        return {(f"{k:g}" if isinstance(k, float) else str(k)): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if hasattr(value, "tolist"):  # NumPy arrays and scalars
        return plain(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    raise TypeError(f"not a plain figure: {type(value).__name__}")


def make_record(name: str, figures: dict[str, Any], argv: Sequence[str], *, prefix: str | None = None,
                text: str | None = None) -> dict[str, Any]:
    """A record of ``figures`` from tool ``name`` run with arguments ``argv``.

    ``prefix``: how the tool is invoked (default ``python3 -m tools.<name>``); ``text``: what it printed,
    for records whose printed output is itself a figure (`sadm demo`).
    """
    record: dict[str, Any] = {
        "format": FORMAT, "tool": name,
        "command": command_line(argv, prefix or f"python3 -m tools.{name}"),
        "figures": plain(figures),
    }
    if text is not None:
        record["text"] = text
    record.update({
        "machine": machine(), "versions": library_versions(), "git": git_state(),
        "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    })
    return record


def write_record(path: str | os.PathLike, record: dict[str, Any]) -> None:
    """Write ``record`` as JSON at ``path``, complete or not at all (temporary name, then rename)."""
    check_record(record, str(path))
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    partial = target.with_name(target.name + ".partial")
    partial.write_text(json.dumps(record, indent=1, allow_nan=False, ensure_ascii=False) + "\n", encoding="utf-8")
    os.replace(partial, target)


def check_record(record: Any, where: str) -> dict[str, Any]:
    """``record`` if it is a record of this format; ValueError saying what and where otherwise."""
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        found = record.get("format") if isinstance(record, dict) else type(record).__name__
        raise ValueError(f"{where}: not a {FORMAT} record (format {found!r})")
    for key in ("tool", "command", "figures", "machine", "versions", "date"):
        if key not in record:
            raise ValueError(f"{where}: record has no {key!r}")
    return record


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    """One record file; ValueError if it is not JSON or not a record of this format."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    return check_record(data, str(path))


def read_records(folder: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Every ``*.json`` record in ``folder``, by file stem, in name order."""
    return {path.stem: read_record(path) for path in sorted(Path(folder).glob("*.json"))}


def add_record_option(parser: argparse.ArgumentParser, *, json_alias: bool = False) -> None:
    """``--record FILE`` (and, for tools that had one, ``--json FILE`` as its old name)."""
    flags = ("--record", "--json") if json_alias else ("--record",)
    parser.add_argument(*flags, dest="record", metavar="FILE",
                        help=f"also write the figures as a {FORMAT} JSON record to FILE")


def save(path: str | None, name: str, figures: dict[str, Any], argv: Sequence[str] | None, **kwargs: Any) -> None:
    """`write_record` of `make_record` at ``path`` if one was asked for (``argv`` None: sys.argv[1:])."""
    if path:
        write_record(path, make_record(name, figures, sys.argv[1:] if argv is None else argv, **kwargs))


class _Tee(io.TextIOBase):
    def __init__(self, stream):
        self.stream, self.buffer = stream, io.StringIO()

    def write(self, text: str) -> int:
        self.buffer.write(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


@contextlib.contextmanager
def tee_stdout() -> Iterator[io.StringIO]:
    """Print as usual and keep a copy: ``with tee_stdout() as printed: ...; printed.getvalue()``."""
    tee = _Tee(sys.stdout)
    with contextlib.redirect_stdout(tee):
        yield tee.buffer
