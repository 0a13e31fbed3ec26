"""Tests of `codec.bench`: ``sadm bench``, BD-rate, the conventional codecs, the pixel baseline, records."""
