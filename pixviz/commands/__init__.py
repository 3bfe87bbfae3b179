"""One module per ``pixviz`` sub-command; each exposes ``register(subparsers)``."""
