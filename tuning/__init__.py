"""Automatic tuning of the MPC parameters on the twin."""
