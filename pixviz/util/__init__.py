"""Plumbing with no knowledge of the method: errors, atomic writes, progress bars, flags from dataclasses, a browser
finder and an LRU cache. Imports nothing of pixviz."""
