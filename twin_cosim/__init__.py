"""twin-cosim: a UR10e digital twin for torque-level MPC, and its tuning and validation.

One import name over the repository's layer folders (imports flow one way):
``twin_cosim.twin`` (model, plants, master) <- ``twin_cosim.controller`` (trajectories,
MPC, feedback, closed loop) <- ``twin_cosim.tuning``; ``twin_cosim.validation`` uses
``twin`` and ``controller``; ``twin_cosim.cli`` imports all of them and nothing imports it.
"""

__version__ = "0.1.0"

__all__ = ["__version__"]
