"""The conventional layer (issue 18): frames the model cannot draw (no face, a new scene, a face it
fits badly or another person's) coded by a real low-delay video codec and carried as layer items.

The codec names live here, with no import of the codecs themselves, so that the command line can
offer them (``--conventional-codec``) without loading PyAV and OpenCV to build its parser."""

#: Codec name -> the id carried in a segment's header (`codec.conventional.video.CODECS`).
CODEC_NAMES = {"vp9": 1, "av1": 2, "hevc": 3}
DEFAULT_CODEC = "vp9"
