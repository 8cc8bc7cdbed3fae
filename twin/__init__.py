"""The UR10e digital twin: robot model, plants, co-simulation master, recording, CLI."""

__version__ = "0.1.0"
