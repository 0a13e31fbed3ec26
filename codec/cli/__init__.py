"""The ``sadm`` command line, one module per command group, on top of every other part of `codec`.

`main` is the entry (``sadm = "codec.cli.main:main"``; ``python -m codec.cli`` runs it too, by
`__main__`): the parser, the one-line ``sadm: error: ...`` handling, and ``train``, ``synth`` and
``demo`` (whose run is `demo`). `coding` adds ``encode``, ``decode`` and ``info``; `stream` adds
``stream send``, ``stream receive`` and ``stream keygen``; `bench` adds ``bench`` (the benchmark
itself is `codec.bench`). `argtypes`: the value types their options share.

Nothing in `codec` outside this package imports it (tests/test_layers.py checks it), and it
imports nothing from ``tools/``. Nothing is re-exported here.
"""
