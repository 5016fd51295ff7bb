"""The ``forcerl`` command line: one module per command, heavy imports inside the bodies."""
