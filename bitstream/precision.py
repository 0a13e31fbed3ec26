"""The range coder's probability precision, shared by the coding tables and the escape code.

Its own module so that `tables` (which charges escapes their bits) and `escape` (whose class
model is built at this precision) both import it without importing each other.
"""

PRECISION = 24
"""Bits of probability precision of constriction's default categorical model (total 2**24)."""
