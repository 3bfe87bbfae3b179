"""The method: the network, its losses, inference (:class:`~.prediction.Prediction`), keypoint selection, PnP,
the SIFT baseline, one image's localization (:mod:`.localizer`) and the checkpoint file. Imports
:mod:`pixviz.util` and :mod:`pixviz.data`."""
