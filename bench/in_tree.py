"""Run a bench script of another checkout (a ``git worktree`` of an earlier commit) with
this environment, so that two trees are measured by the same interpreter and libraries:

    cd /tmp/base && PYTHONPATH=/tmp/base /work/main/.venv/bin/python \\
        /work/main/bench/in_tree.py bench/bench_deploy.py --duration 30

The editable install maps the layer folders (twin_cosim.controller, ...) to the checkout
it was made from, whatever ``PYTHONPATH`` says; ``point_at`` points that mapping at the
tree asked for (the working folder) and checks that it took.
"""

from __future__ import annotations

import os
import runpy
import sys


def point_at(tree: str) -> None:
    for mod in list(sys.modules.values()):
        mapping = getattr(mod, "MAPPING", None)
        if getattr(mod, "__name__", "").startswith("__editable__") and isinstance(mapping, dict):
            root = os.path.dirname(mapping["twin_cosim"])
            mapping.update({k: tree + v[len(root) :] for k, v in mapping.items()})
    from twin_cosim import controller

    if not controller.__file__.startswith(tree):
        raise SystemExit(f"in_tree: twin_cosim.controller is {controller.__file__}, not {tree}'s")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit("usage: in_tree.py SCRIPT [ARGS...] (from the tree to measure)")
    script = os.path.abspath(sys.argv[1])
    if not os.path.isfile(script):
        raise SystemExit(f"in_tree: no script {sys.argv[1]!r} in {os.getcwd()}")
    point_at(os.getcwd())
    sys.argv = sys.argv[1:]
    sys.path.insert(0, os.path.dirname(script))
    runpy.run_path(script, run_name="__main__")
