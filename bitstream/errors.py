"""The one exception type every bitstream failure is reported as."""


class BitstreamError(ValueError):
    """Bad input to the bitstream layer: malformed bytes, out-of-range values, wrong shapes.

    The message is one line that says what went wrong and where (packet, frame, component or byte
    offset), e.g. ``"packet 12 at byte 3401: CRC mismatch"``. Parsers of untrusted bytes raise only
    this type, never IndexError, struct/construct errors or MemoryError, so callers need a single
    ``except BitstreamError``. It subclasses ValueError so generic code that expects bad values to
    raise ValueError keeps working.
    """
