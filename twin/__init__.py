"""The UR10e digital twin: robot model, plants, co-simulation master, recording, the RTDE
server. Imports nothing from the layers above it (``controller``, ``tuning``, the CLI)."""
