"""The face model: what a face looks like, and nothing about how it is coded or sent.

Landmarks (`landmarks`, the tracker, with `landmark_filters`, `landmark_geometry` and the bit-exact
resampling of `exact_image`), the shape and texture models (`shape`, `texture`, `mesh`, `pca`), the
SADM regression from shape to texture (`sadm`), composing a frame (`compose`), and the trained
`FaceModel` itself (`face_model`) with its file (`model_file`, the ``.npz`` checked before it is
read) and its compact wire form (`compact`, with `compact_format`, `compact_writer`,
`compact_reader`, `compact_pixels`).

The lowest layer of `codec`: it imports nothing from the codec core (`codec.encoder`,
`codec.decoder`, ...), `codec.live`, `codec.bench` or `codec.cli`, only the shared
`codec.errors`, `codec.progress` and `codec.video` (tests/test_layers.py checks it). Nothing is
re-exported here, so importing one module does not load the rest.
"""
