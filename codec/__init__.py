"""The SADM codec, in layers that read top-down (each imports only from the layers below it):

* `codec.cli`: the ``sadm`` command line, one module per command group; nothing else imports it.
* `codec.bench` (``sadm bench``, the rate-distortion benchmark) and `codec.live` (live calls).
* the core, here: the parameter layout (`parameters`), the model both ends hold (`wire`), the
  `encoder` and `decoder`, encoder-side search (`refine`), `synthesis` and `metrics`; with
  `errors`, `progress` and `video`, which every layer may use. One module of the core sits above
  `codec.live`: `session` (frame-by-frame coding for embedding) runs the live frame analyser and
  encoder.
* `codec.model`: the face model (landmarks, shape, texture, SADM regression, composition, the
  model file), "what does this face look like".

`bitstream` (a separate package that imports nothing from here) answers "how do these numbers
become bytes and back". tests/test_layers.py checks the layering on the sources.
"""

from importlib import metadata as _metadata

try:  # one version number: pyproject.toml's, as installed
    __version__ = _metadata.version("sadm")
except _metadata.PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "unknown (not installed)"
