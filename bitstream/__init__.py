"""Quantisation, entropy coding and framing of parameter vectors.

This package knows vectors and bytes, never faces: it must not import anything from `codec`.
"""
