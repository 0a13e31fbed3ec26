"""Tests of `tools/`: the results generated from the committed records, and the paper tables."""
