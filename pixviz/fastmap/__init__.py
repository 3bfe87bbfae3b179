"""Buffer mapping (ACE-style): a frozen network's features at many pixels of all train views, and a coordinate
head fitted on shuffled batches of them (``buffer``: the pixels; ``head``: the loss and the fit; ``recipe``: the
whole of ``pixviz train --mapping buffer``)."""
