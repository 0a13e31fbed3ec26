"""Camera motion of the background (issue 17 part 1): the encoder estimates, per frame, the global
affine motion of the scene relative to the model's person-free plate (`estimate`), codes it as a
few bits a frame in the stream's BACKGROUND layer (`coding`), and the decoder warps the plate with
it before the head is composited (`codec.model.compose.compose_background`); where the scene
changes beyond that motion, the REFRESH layer's coded boxes update the plate or show over their
frames (`refresh`, issue 17 part 3)."""
