"""The one exception type the command line turns into a one-line error message."""


class SadmError(Exception):
    """A user-facing failure: bad input file, bad flag value, unusable model.

    The message is one line that names the file (or flag) and the problem; the command line prints
    it as ``sadm: error: <message>`` and exits non-zero, without a traceback.
    """
