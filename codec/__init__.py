"""The face model of the SADM codec: landmarks, shape, texture, SADM regression, composition.

`codec` answers "what does this face look like"; `bitstream` (a separate package that imports
nothing from here) answers "how do these numbers become bytes and back".
"""

from importlib import metadata as _metadata

try:  # one version number: pyproject.toml's, as installed
    __version__ = _metadata.version("sadm")
except _metadata.PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "unknown (not installed)"
