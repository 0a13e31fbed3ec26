"""The scalable appearance layer (issue 15): what the decoder adds to SADM's texture per frame.

`codec.appearance.innovation` codes the part of a frame's shape-normalised texture the current
basis cannot represent as a small picture; `codec.appearance.image_codecs` holds the still-image
codecs it can use.
"""
