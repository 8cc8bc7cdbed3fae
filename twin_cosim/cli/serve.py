"""``twin-cosim serve``: the twin behind the robot's RTDE interface, a thin shell over
``twin.serve.serve``."""

from __future__ import annotations

import argparse
from pathlib import Path

from twin_cosim.cli import DefaultsHelpFormatter, summary


def add_serve_command(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help=summary("serve"),
        description=(
            "Step a plant of the twin every 2 ms of wall time, holding the arm as the UR "
            "controller does (zero torque plus gravity compensation), and serve its state "
            "over Universal Robots' RTDE protocol (version 2), so that ur_rtde's "
            "RTDEReceiveInterface connects to it unchanged. Runs until Ctrl-C or SIGTERM "
            "(exit 130 / 143); a port it cannot bind (RTDE, dashboard 29999, script 30003) is "
            "exit 2 before anything starts."
        ),
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument(
        "--plant",
        default="pinocchio",
        metavar="pinocchio|exudyn|PATH.fmu",
        help="the plant of the twin",
    )
    p.add_argument("--twin", type=Path, default=None, metavar="FILE", help="twin file (TOML)")
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="the address to listen on (an address other than loopback exposes the twin "
        "to that network: give it explicitly)",
    )
    p.add_argument("--port", type=int, default=30004, help="the RTDE port")
    p.add_argument(
        "--payload",
        type=float,
        default=None,
        metavar="KG",
        help="payload mass on tool0 [kg] (or the twin file's [payload], not both)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the twin file's sensor noise ([noise]; 0 if not given)",
    )
    p.set_defaults(func=cmd_serve)


def cmd_serve(a: argparse.Namespace) -> int:
    from twin_cosim.twin.serve import serve
    from twin_cosim.twin.twin_config import load_twin_config

    cfg = load_twin_config(a.twin) if a.twin is not None else None
    stats = serve(
        plant=a.plant, twin_config=cfg, host=a.host, port=a.port, payload=a.payload, seed=a.seed
    )
    return stats.exit_code  # 130 / 143 after Ctrl-C / SIGTERM, as every command
