"""Tests of `codec.model`: landmarks, shape, texture, SADM, the trained FaceModel, its files and compact form."""
