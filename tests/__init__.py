"""The tests mirror the packages: tests/bitstream, tests/model (codec.model), tests/live, tests/cli,
tests/bench and tests/tools; the codec core's tests (encoder, decoder, session, wire, ...) and the
import-graph checks are here at the top. A package, so that the shared helpers import the same way
from every folder (``from tests.stream_helpers import ...``, `tests.tiny_model`,
`tests.expected_figures`); the shared fixtures, and the e2e marking, are in conftest.py."""
