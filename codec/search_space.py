"""Where the fitters search, shared by `codec.refine` (the search that renders) and
`codec.canonical_fit` (Gauss-Newton in the canonical texture frame): the units the (pose, b_s)
parameters move in, and the name of the landmark fit's texture target.

Why a module of its own: both fitters take the same steps in the same units (so their damping and
convergence tests mean the same), and `codec.refine` picks between them, so neither may import
the other for these."""

from __future__ import annotations

import numpy as np

#: Search units for the pose [log scale, rotation (rad), tx (px), ty (px)].
SEARCH_UNITS = np.array([0.01, 0.01, 0.5, 0.5])
#: Search unit for each b_s component, in its standard deviations.
SHAPE_UNIT_SIGMAS = 0.3
#: Texture target of a model-based landmark fit: the frame's own texture projected on the span.
SPAN = "span"
