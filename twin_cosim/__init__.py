"""twin-cosim: the command-line interface over the Python API of every layer.

Layers (imports flow one way): ``twin`` (model, plants, master) <- ``controller``
(trajectories, MPC, feedback, closed loop) <- ``tuning``; ``validation`` uses ``twin``
and ``controller``; ``twin_cosim.cli`` imports all of them and nothing imports it.
"""

from twin import __version__

__all__ = ["__version__"]
