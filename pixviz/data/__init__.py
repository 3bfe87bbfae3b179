"""Scenes and their files: camera geometry, images, the scene folder (:mod:`.scene`), semantic classes, SfM with
pycolmap (:mod:`.sfm`) and the foreign formats (:mod:`.formats`). Imports :mod:`pixviz.util` only."""
