"""Regenerate docs/results.md and the README's generated blocks from the committed records.

Why: a figure a reader cannot regenerate, or whose machine and versions are unknown, is a claim,
not a result. Every benchmark in tools/ writes a `codec.bench.records` record; this reads the records in
``docs/records/*.json`` and writes

* ``docs/results.md``: every table, each under the command that produced it and the machine, library
  versions, commit and date it ran on (each tool renders its own table: ``markdown(record)`` beside
  the code that knows the figures);
* the README's generated blocks, in place, between ``<!-- results:NAME -->`` and
  ``<!-- /results:NAME -->`` markers (`README_BLOCKS`).

Run ``python3 -m tools.results`` (regenerate from the records), ``--check`` (exit 1 when the README
or docs/results.md differ from what the records generate: a hand-edited figure fails), ``--run``
(rerun every default benchmark, each writing its record into docs/records/, then regenerate; about
25 minutes on a shared 2-core machine) or ``--run NAME ...`` (only those; ``--list`` names them).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from codec.bench.records import ROOT, read_records

RECORDS = ROOT / "docs" / "records"
RESULTS = ROOT / "docs" / "results.md"
README = ROOT / "README.md"
LOGS = ROOT / "out" / "results"


@dataclass(frozen=True)
class Bench:
    """One benchmark run: its record's file stem, the tool module (which runs it and renders it), the
    arguments, a title and one line on what it measures, and figure files to copy into docs/ after it."""

    name: str
    module: str
    args: tuple[str, ...]
    title: str
    about: str
    copies: tuple[tuple[str, str], ...] = ()
    default: bool = True
    images: tuple[str, ...] = ()

    def shown(self) -> list[str]:
        """The figures (paths under docs/) that docs/results.md shows under this benchmark's tables."""
        return [*self.images, *(target for _, target in self.copies)]


BENCHES: tuple[Bench, ...] = (
    Bench("demo", "tools.demo_record", (), "`sadm demo`",
          "What `sadm demo` prints: train on carphone 0:72, rebuild and code the held-out frames 72:120.",
          (("sadm-demo/side_by_side.png", "docs/figures/demo_side_by_side.png"),)),
    Bench("rd_bench", "tools.rd_bench",
          ("carphone", "--train", "0:72", "--test", "72:120", "--out", "out/bench", "--force", "--regressors", "all"),
          "Rate-distortion benchmark (`sadm bench`)",
          "SADM against texture updating, raw texture by JPEG/WebP and x264/x265/SVT-AV1/VP9 at their floors "
          "and above, on the same held-out frames and pixels.",
          (("out/bench/rd_face.png", "docs/figures/rd_face.png"),
           ("out/bench/rd_full.png", "docs/figures/rd_full.png"),
           ("out/bench/side_by_side.png", "docs/figures/side_by_side.png"))),
    Bench("spread", "tools.spread", (), "How far the demo's figures move with the machine's arithmetic",
          "`sadm demo` under four configurations that differ between machines: this one, OpenCV without its "
          "SIMD paths, another OpenBLAS kernel, one BLAS thread."),
    Bench("sadm_gain", "tools.sadm_gain", (), "SADM's gain over the mean texture, per regressor",
          "Face PSNR of every regressor and SADM input on two held-out splits, from the landmarks fitted to "
          "the model (`sadm synth`'s default)."),
    Bench("sadm_gain_tracked", "tools.sadm_gain", ("--landmarks", "tracked"),
          "SADM's gain over the mean texture, from dlib's landmarks as tracked",
          "The same rows from dlib's points as they are (`sadm synth --landmarks tracked`)."),
    Bench("refine_bench", "tools.refine_bench", ("--png", "docs/figures/refine_side_by_side.png"),
          "Encoder-side refinement (`sadm encode --refine`)",
          "Tracked against refined parameters: unquantised and coded face PSNR, flicker and encoder time.",
          images=("docs/figures/refine_side_by_side.png",)),
    Bench("appearance_rd", "tools.appearance_rd", ("--rates", "2", "4", "8", "16"),
          "The appearance layer (`sadm encode --rate`)",
          "Face PSNR against rate with the appearance layer (corrections and AV1 innovations the model "
          "learns) beside SADM alone, on held-out frames of carphone and single_face.",
          images=("docs/figures/appearance_rd.png", "docs/figures/appearance_frames.png")),
    Bench("temporal_study", "tools.temporal_study", (),
          "A temporal appearance layer, measured before building it",
          "SADM's texture residual coded as a low-delay AV1 video in the shape-normalised texture space "
          "(every frame, every 2nd, every 4th), beside SADM alone, on held-out frames of carphone and single_face."),
    Bench("camera_motion_bench", "tools.camera_motion_bench", (),
          "The whole picture (`sadm encode --camera-motion`, `--surround`)",
          "Full-frame, head and face PSNR and kbit/s without the whole-picture layers, with the background layer "
          "(the plate moved with the camera) and with the surround layer at each setting of its ladder, on held-out "
          "frames of carphone and single_face.",
          images=("docs/figures/camera_motion.png", "docs/figures/whole_picture.mp4")),
    Bench("refresh_bench", "tools.refresh_bench", ("--png", "docs/figures/refresh.png"),
          "The background refresh (`sadm encode --camera-motion --refresh`, issue 17 part 3)",
          "Full-frame, head and face PSNR and kbit/s with the camera motion, without and with its refresh, on "
          "single_face's held-out frames with a walk-by, a light change and an object that appears (made from "
          "real frames) and on the unmodified held-out frames of single_face and carphone.",
          images=("docs/figures/refresh.png",)),
    Bench("scene_cut_bench", "tools.scene_cut_bench", (), "The conventional layer (`sadm encode`, issue 18)",
          "Carphone cut to bikes and bigbuckbunny, and carphone with a patch over the mouth: frames per layer, "
          "the conventional frames against the same codec alone at the same rate, the model's frames with and "
          "without the layer, frames after a cut that still show the old scene."),
    Bench("occlusion_bench", "tools.occlusion_bench", ("--png", "docs/figures/occlusion.png"),
          "Occlusion by region (`sadm encode`, issue 18 part 3)",
          "Carphone with a flat and a moving textured patch over the mouth: whole-frame conventional coding, "
          "the occluder's region coded over the model's face, the model alone and the appearance layer; face, "
          "full-frame and occluder PSNR and kbit/s; held-out frames without an occluder that must not trigger it.",
          images=("docs/figures/occlusion.png",)),
    Bench("live_conventional", "tools.live_conventional", (), "The conventional layer in live calls (issue 18)",
          "Carphone cut to bikes and bigbuckbunny streamed live: the sender's per-frame cost of the decision and "
          "of the VP9 coder at 176x144 and 640x360, the faceless frames live (TCP, UDP with loss) against the "
          "file encoder at the same codec quality."),
    Bench("enrol_bench", "tools.enrol_bench", (), "Enrolment in the call (issue 16 part 3)",
          "A sender with no model, in real time on 127.0.0.1, carphone and single_face standing in for the camera: "
          "training time, the model's transfer, the enrolment's rate and frames, the switch to the model."),
    Bench("quant_sweep", "tools.quant_sweep", (), "Quantiser sweep: bits/frame and loss against `sadm synth`",
          "Every byte of the stream counted, per quality, on two held-out splits."),
    Bench("bitstream_bench", "tools.bitstream_bench", (), "Bitstream on synthetic data",
          "Bits/frame split and entropy-coder speed on a synthetic pose + shape track."),
    Bench("compact_bench", "tools.compact_bench", (), "The compact model",
          "Size and fidelity of the compact wire form of the model against the float `.npz`."),
    Bench("canonical_size", "tools.canonical_size", (), "The canonical texture frame's size",
          "Held-out face PSNR and compact model bytes per canonical inter-ocular distance, at 176x144, 640x360 "
          "and 1280x720 (upscaled), against the camera-scale model of before issue 16."),
    Bench("paper_tables", "tools.paper_tables", (), "The paper's experiments (Tables 1 and 2)",
          "From dlib's landmarks as tracked, 5 shape / 15 texture components; protocol A trains and tests on "
          "the same frames, as the paper; B is an honest split.",
          (("out/paper_tables/fig3_per_frame_psnr.png", "docs/figures/fig3_per_frame_psnr.png"),)),
    Bench("synth_bench", "tools.synth_bench", (), "Synthesis and tracking speed",
          "Frames/s of one rendered frame per regressor and background, and of landmark tracking, on one core."),
    Bench("speed_bench", "tools.speed_bench", (), "Speed at 176x144, 640x360 and 1280x720 (issue 16)",
          "Frames/s on one thread of tracking, the model-based fit and refinement (the search and the Gauss-Newton "
          "fitter, with the held-out face PSNR each gives), the live sender's analysis, encoding and decoding "
          "(with and without the camera-motion layer) at three frame sizes, against the bars and against 176x144."),
    Bench("train_bench", "tools.train_bench", (), "Training time and memory (issue 16)",
          "Seconds (wall and CPU) of landmark tracking and training on carphone 0:72 and on 10 s of 640x360 "
          "(single_face played forwards and backwards), the peak memory, and the plate's median against the "
          "former nanmedian in the same process."),
    Bench("live_bench", "tools.live_bench", (), "The whole live call at three sizes (issue 16)",
          "`sadm stream send` and `sadm stream receive` as two processes on 127.0.0.1, 10 s of held-out video in "
          "real time at 176x144, 640x360 and 1280x720 (upscaled): the sender's CPU per frame beyond start-up, the "
          "rate it kept, and the capture-to-display latency beyond the grouping delay."),
    Bench("live_bench_motion", "tools.live_bench", ("--camera-motion",),
          "The camera-motion layer in live calls (issue 17)",
          "`tools.live_bench` with each call run twice, without and with `sadm stream send --camera-motion`: what "
          "the layer's fits (on a worker thread) cost the sender's CPU and latency, and its rate on the wire."),
    Bench("live_learn_bench", "tools.live_learn_bench", (), "The model keeps learning during a live call (issue 16)",
          "The appearance layer in a live call over TCP on 127.0.0.1 with the live tracker, carphone and "
          "single_face held out and played back and forth: face PSNR without the layer, with `--appearance` and "
          "under `--rate`, the rate by layer, the learned state's size and the layer's CPU on the sender."),
    Bench("landmark_bench", "tools.landmark_bench", (), "Landmark tracker: speed, jitter, lag",
          "The tracker against detecting every frame, and the optional One-Euro smoothing's jitter and lag."),
    Bench("loss_bench", "tools.loss_bench", (), "Packet loss over UDP",
          "Carphone streamed over UDP on 127.0.0.1 with datagrams dropped at random, 20 seeds per rate."),
    Bench("key_overhead", "tools.key_overhead", (), "What `--key` costs a live call",
          "Carphone 0:120 streamed on 127.0.0.1 in the clear and sealed (ChaCha20-Poly1305), over TCP and UDP."),
    Bench("live_jump", "tools.live_jump", (), "A forged frame jump against the live receiver (issue 19)",
          "A valid stream whose second packet jumps to frame 30000, sent to a `sadm stream receive -o` process."),
    Bench("live_fuzz", "tools.live_fuzz", ("--inputs", "10000"), "Fuzzing the live receiver",
          "Mutated streams over TCP and UDP on 127.0.0.1; a good session checked every 200 inputs."),
    Bench("conventional_probe", "tools.conventional_probe", (), "Conventional codecs on carphone",
          "Each low-delay codec's floor and its quality near 8, 16 and 32 kbit/s, full frame and face crop."),
)
BY_NAME = {bench.name: bench for bench in BENCHES}


# ----------------------------------------------------------------------------------------------
# Rendering


def _renderer(record: dict) -> Callable[[dict], str]:
    return importlib.import_module(f"tools.{record['tool']}").markdown


def provenance(record: dict) -> str:
    """Where a record's figures come from: machine, BLAS, versions, commit, date (one line)."""
    m = record["machine"]
    blas = sorted({f"{p.get('internal_api')} {p.get('version')} ({p.get('architecture')}, {p.get('num_threads')} "
                   f"threads{', ' + p['loaded_by'] if p.get('loaded_by') else ''})"
                   for p in m.get("blas", []) if p.get("user_api") == "blas"})
    core = f", OPENBLAS_CORETYPE={m['openblas_coretype']}" if m.get("openblas_coretype") else ""
    versions = ", ".join(f"{k} {v}" for k, v in record["versions"].items() if v)
    git = record.get("git")
    commit = f"commit {git['commit'][:10]}{' with uncommitted changes' if git['dirty'] else ''}" if git else "no git"
    return (f"{m['cpu']} ({m['simd']}, {m['cores']} cores), BLAS {'; '.join(blas) or 'unknown'}{core}; "
            f"{versions}; {commit}; {record['date'][:10]}")


def results_markdown(records: dict[str, dict]) -> str:
    """docs/results.md: every record's tables under its command and provenance."""
    known = [b for b in BENCHES if b.name in records]
    others = [name for name in records if name not in BY_NAME]
    lines = ["# Results", "",
             "Generated by `python3 -m tools.results` from the records in `docs/records/` (do not edit by hand: "
             "`python3 -m tools.results --check` fails on any difference). Regenerate every figure with "
             "`python3 -m tools.results --run`, or one benchmark with `--run NAME` (names below). Each section "
             "names the command that produced it and the machine, libraries, commit and date it ran on; figures "
             "from another machine may differ (see the README's \"Figures on other machines\").", "",
             "Unless labelled: carphone (176x144, 29.97 frames/s), models trained on frames 0:72 and tested on "
             "72:120, which they never saw; face PSNR is luma over the convex hull of the 68 landmarks found on "
             "the original frame, head = that hull scaled 1.6x; PSNR is the mean of per-frame values.", ""]
    lines += [f"* [{b.title.replace('`', '')}](#{b.name}) (`{b.name}`)" for b in known]
    lines += [f"* [{name}](#{name})" for name in others]
    missing = [b.name for b in BENCHES if b.name not in records]
    if missing:
        lines += ["", "No record yet: " + ", ".join(f"`{name}`" for name in missing) + "."]
    for name in [b.name for b in known] + others:
        record = records[name]
        bench = BY_NAME.get(name)
        lines += ["", f'<a id="{name}"></a>', f"## {bench.title if bench else name}", ""]
        if bench:
            lines += [bench.about, ""]
        lines += [f"Command: `{record['command']}`  ", f"Ran on: {provenance(record)}.", "",
                  _renderer(record)(record).rstrip("\n")]
        for image in bench.shown() if bench else []:
            name, target = Path(image).stem.replace('_', ' '), Path(image).relative_to('docs')
            lines += ["", f"[{name} (video)]({target})" if target.suffix == ".mp4" else f"![{name}]({target})"]
    return "\n".join(lines) + "\n"


def _demo_block(records: dict[str, dict]) -> str:
    record = records["demo"]
    return (_renderer(record)(record) + f"\nPrinted by `{record['command']}` on {provenance(record)}.\n")


def _headline_block(records: dict[str, dict]) -> str:
    from tools.rd_bench import headline

    record = records["rd_bench"]
    return (headline(record) + f"\nFrom `{record['command']}` on {provenance(record)}; the BD-rates, floors "
            "and every point are in [docs/results.md](docs/results.md#rd_bench).\n")


def _spread_block(records: dict[str, dict]) -> str:
    record = records["spread"]
    return _renderer(record)(record) + f"\nFrom `{record['command']}` on {provenance(record)}.\n"


#: README block name -> (the record it needs, its renderer).
README_BLOCKS: dict[str, tuple[str, Callable[[dict[str, dict]], str]]] = {
    "demo": ("demo", _demo_block),
    "headline": ("rd_bench", _headline_block),
    "spread": ("spread", _spread_block),
}
_BLOCK = re.compile(r"(<!-- results:(?P<name>[a-z_]+) -->\n)(?P<body>.*?)(<!-- /results:(?P=name) -->)", re.S)


def render_readme(text: str, records: dict[str, dict]) -> str:
    """``text`` with every generated block replaced by what the records give."""

    def block(match: re.Match) -> str:
        name = match["name"]
        if name not in README_BLOCKS:
            raise ValueError(f"README.md: unknown generated block {name!r}; known: {', '.join(README_BLOCKS)}")
        needs, render = README_BLOCKS[name]
        body = (render(records) if needs in records
                else f"(no record yet: run `python3 -m tools.results --run {needs}`)\n")
        return match[1] + body + match[4]

    return _BLOCK.sub(block, text)


def outputs(records_dir: Path = RECORDS, readme: Path = README, results: Path = RESULTS) -> dict[Path, str]:
    """What the README and docs/results.md should hold, from the records."""
    records = read_records(records_dir)
    return {readme: render_readme(readme.read_text(encoding="utf-8"), records), results: results_markdown(records)}


def differences(expected: dict[Path, str]) -> list[str]:
    """The files whose contents differ from ``expected`` (with the first differing line)."""
    problems = []
    for path, text in expected.items():
        current = path.read_text(encoding="utf-8") if path.exists() else None
        if current != text:
            if current is None:
                problems.append(f"{path.name}: missing")
                continue
            old, new = current.splitlines(), text.splitlines()
            line = next((i for i, (a, b) in enumerate(zip(old, new, strict=False)) if a != b), min(len(old), len(new)))
            problems.append(f"{path.name}: line {line + 1} differs from what the records generate")
    return problems


# ----------------------------------------------------------------------------------------------
# Running the benchmarks


def run(benches: list[Bench]) -> dict[str, tuple[int, float]]:
    """Run each benchmark in turn (its output in out/results/NAME.log), writing its record into
    docs/records/ and copying its figures into docs/; name -> (exit status, seconds)."""
    LOGS.mkdir(parents=True, exist_ok=True)
    done = {}
    for bench in benches:
        record = RECORDS / f"{bench.name}.json"
        command = [sys.executable, "-m", bench.module, *bench.args, "--record", str(record.relative_to(ROOT))]
        print(f"{bench.name}: {' '.join(command[1:])} ...", flush=True)
        started = time.perf_counter()
        with open(LOGS / f"{bench.name}.log", "w") as log:
            status = subprocess.run(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                    env={**os.environ, "PYTHONPATH": os.pathsep.join(
                                        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])])}).returncode
        seconds = time.perf_counter() - started
        done[bench.name] = (status, seconds)
        if status == 0:
            for source, target in bench.copies:
                shutil.copyfile(ROOT / source, ROOT / target)
        print(f"{bench.name}: {'ok' if status == 0 else f'FAILED (exit {status}, see {LOGS / bench.name}.log)'} "
              f"in {seconds:.0f} s", flush=True)
    return done


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python3 -m tools.results", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true",
                        help="exit 1 if README.md or docs/results.md differ from what the records generate")
    parser.add_argument("--run", nargs="*", metavar="NAME",
                        help="rerun these benchmarks (none named: every default one) before regenerating")
    parser.add_argument("--list", action="store_true", help="name the benchmarks --run knows")
    args = parser.parse_args(argv)
    if args.list:
        for b in BENCHES:
            print(f"{b.name:20s} python3 -m {b.module} {' '.join(b.args)}".rstrip()
                  + ("" if b.default else "   (only when named)"))
        return 0
    if args.check and args.run is not None:
        parser.error("--check compares the committed files; it does not run benchmarks")
    failed = []
    if args.run is not None:
        unknown = [n for n in args.run if n not in BY_NAME]
        if unknown:
            parser.error(f"unknown benchmark {', '.join(unknown)}; choose from {', '.join(BY_NAME)}")
        chosen = [BY_NAME[n] for n in args.run] if args.run else [b for b in BENCHES if b.default]
        failed = [name for name, (status, _) in run(chosen).items() if status != 0]
    try:
        expected = outputs()
    except ValueError as exc:
        sys.stderr.write(f"tools.results: error: {exc}\n")
        return 2
    if args.check:
        problems = differences(expected)
        for problem in problems:
            sys.stderr.write(f"tools.results: {problem}; run python3 -m tools.results\n")
        return 1 if problems else 0
    for path, text in expected.items():
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path.relative_to(ROOT)}")
    if failed:
        sys.stderr.write(f"tools.results: failed: {', '.join(failed)} (their old records, if any, were kept)\n")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
