"""Checks of the twin against data logged on the real robot."""
