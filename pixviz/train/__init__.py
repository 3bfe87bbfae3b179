"""Training: the end-to-end loop (:mod:`.loop`, with :mod:`.schedule`, :mod:`.step`, :mod:`.precision`,
:mod:`.threads`, :mod:`.distributed` and :mod:`.report`), the training set, the presets, buffer mapping
(:mod:`.pixel_buffer`, :mod:`.head_fit`, :mod:`.buffer_mapping`) and the scene-coordinate probe. Imports
:mod:`pixviz.util`, :mod:`pixviz.data`, :mod:`pixviz.core` and :mod:`pixviz.rerun_log` (the ``--rerun`` stream)."""
