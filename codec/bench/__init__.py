"""`sadm bench`: rate-distortion benchmark of SADM against texture updating and conventional codecs.

Why: the question a user asks is "how many bits does this save, at what quality, against what I
would use otherwise?". One command answers it on one clip, honestly: a person-specific model is
trained on the ``--train`` frames, and the ``--test`` frames (never seen in training unless
``--allow-overlap``) are coded by every method at several operating points and scored on exactly
the same frames and pixels.

Methods (curve names in the outputs):

* ``sadm``: `sadm encode` (pose + b_s per frame, the texture predicted by SADM) at ``--qualities``;
  with ``--regressors`` also ``sadm-<regressor>`` (the same model with SADM refitted).
* ``sadm-refined``: the same, from the parameters the encoder refines (`sadm encode --refine`:
  `codec.refine`, the search for the pose and b_s that the decoder renders closest to each frame);
  its encode time includes the search.
* ``texture``: texture updating by parameters, `sadm encode --texture` (b_g sent every frame).
* ``pixel-jpeg``, ``pixel-webp``: raw texture updating by pixels (`codec.bench.pixel_texture`): the
  shape-normalised face texture sent every frame as a JPEG / WebP image, plus the pose + b_s stream
  (at ``--shape-quality``), at ``--image-qualities``.
* ``x264``, ``x265``, ``av1`` (SVT-AV1), ``vp9`` on the full frame, and ``<codec>-crop`` on a
  fixed window around the face (`codec.bench.conventional.face_crop_box` of the test landmarks): low
  delay, one pass, IPPP, no lookahead, tuned for PSNR, slow presets (`codec.bench.conventional` says
  which options). First the codec's floor (`lowest_reachable_rate`: the fewest bytes its coarsest
  settings give), then targets of floor x ``--rate-steps`` met by CRF search (the best one-pass
  constant-quality run at or under the target; the codecs' own ABR misses badly at these rates).

Measures per point (all in the outputs):

* rate from the actual bytes: kbit/s (1000 bit/s) over the test clip's duration and bits/frame.
  Ours: every byte of the files written (``streams/``), model excluded; beside it the model (its
  wire form, what ``--embed-model`` would send) amortised over the test clip and over a 10-minute
  call. Conventional: the codec payload (`codec.bench.conventional`: NAL units / OBUs / frames without
  per-frame framing). ``kbps_steady``: the rate without the one-time start-up cost (our stream
  headers; a conventional codec's first, key frame) - context for short clips, not the headline.
* luma PSNR (dB) over the face (convex hull of the landmarks found on the ORIGINAL frame), the head
  (1.6x hull), the full frame, and colour PSNR (Y, Cb, Cr MSE weighted 6:1:1), averaged over the test
  frames where a face was found. Crop runs only code the window: their full-frame, head and colour
  PSNR are not defined (empty).
* encode and decode time per frame (ms, wall clock). Ours: encode includes landmark tracking and
  analysis, decode includes rendering; conventional: the chosen run only (not the CRF search's
  other runs), single-threaded. With ``--jobs`` > 1 the runs share the machine.

Outputs in ``--out``: results.csv, results.json, rd_face.png, rd_full.png, per_frame.png,
table.md, side_by_side.png, model.npz and streams/. BD-rate and BD-PSNR of SADM against every other
curve (face PSNR; `codec.bench.bdrate`, PCHIP) where the curves overlap, saying so where they do not.

Also runnable as ``python3 -m tools.rd_bench VIDEO --train A:B --test C:D --out DIR``.

The package, one job a module: `methods` (the curves and their defaults), `run` (the whole run
and its output folder), `running` (coding the test frames with our methods and, in worker
processes, the conventional codecs), `scoring` (rates, PSNR, BD and the bar), `plotting` and
`report` (figures, tables, the printed summary); `conventional` runs the conventional codecs,
`pixel_texture` the pixel baseline, `bdrate` computes BD-rate and BD-PSNR, `records` writes the
JSON record every benchmark shares. The ``sadm bench`` command line is `codec.cli.bench`. Part of
the product, so it imports nothing from ``tools/``; `tools.rd_bench` is the same command under
``python3 -m``.
"""

