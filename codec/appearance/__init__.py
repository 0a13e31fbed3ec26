"""The appearance layer (issue 15): what more bits buy beyond SADM's face, learned identically at both ends.

`state` (the integer learned state), `layer` (apply a frame's update at either end), `decide` (the
encoder's rate-distortion choice), `innovation` and `image_codecs` (texture residuals as small AV1
pictures), `wire` (the payload bytes), `coding` (a clip's pass at each end), `clip` (a whole clip
coded with the layer, at a lambda or a target rate).
"""
