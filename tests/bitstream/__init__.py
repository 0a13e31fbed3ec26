"""Tests of `bitstream`: quantisation, prediction, entropy coding, framing, the stream, the output bound."""
