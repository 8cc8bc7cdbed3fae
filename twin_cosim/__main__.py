"""``python -m twin_cosim ...`` is ``twin-cosim ...``."""

from twin_cosim.cli import entry

entry()
