"""Trajectories, the torque MPC (Crocoddyl FDDP) and the 500 Hz feedback law."""
