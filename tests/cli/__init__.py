"""Tests of `codec.cli`: the ``sadm`` command line, its one-line errors and the README synopses."""
