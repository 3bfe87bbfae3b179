"""pixviz: PixSelect visual relocalization and an interactive visual debugger around it."""

__version__ = "0.1.0"
