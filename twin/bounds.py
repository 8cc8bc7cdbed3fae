"""Typo guards and the control period's grid, shared by a twin file, its
``[uncertainty]`` and every command's flags."""

from __future__ import annotations

from twin_cosim.twin.outcome import InputError
from twin_cosim.twin.ur10e_params import CONTROL_PERIOD

MAX_DELAY = 1.0  # s: anything longer is a typo (ms for s), not an actuator
# The heaviest payload any command takes (a twin file's [payload], serve's and validate's
# --payload): twice the UR10e's rated 12.5 kg. With the arm stretched out, gravity alone
# then asks 1.25 times the model's shoulder torque limit (412 N m against 330; 0.81 at
# 12.5 kg), so neither the plant nor the controller can hold the arm there, and a
# larger number is a typo (g for kg) or another robot.
MAX_PAYLOAD_KG = 25.0


def check_delay_period(delay: float, source: str = "twin") -> None:
    """The delay block holds whole 2 ms control periods; anything else would be rounded.
    ``source`` names where the delay came from (a flag, a twin file) in the error."""
    periods = delay / CONTROL_PERIOD
    if abs(periods - round(periods)) > 1e-9:
        raise InputError(
            f"{source}: delay {delay:g} s is not a whole number of "
            f"{CONTROL_PERIOD * 1e3:g} ms control periods; e.g. 0.004"
        )
