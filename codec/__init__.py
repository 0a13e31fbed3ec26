"""The face model of the SADM codec: landmarks, shape, texture, SADM regression, composition.

`codec` answers "what does this face look like"; `bitstream` (a separate package that imports
nothing from here) answers "how do these numbers become bytes and back".
"""

__version__ = "0.1.0"
