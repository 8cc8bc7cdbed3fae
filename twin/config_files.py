"""Reading the project's small configuration files (parameters, twin, bounds): TOML, or
YAML / JSON by extension, into a dict, with one-line errors naming the file."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path


def read_mapping(path: str | Path, what: str) -> dict:
    """The key/value table in ``path``; ``what`` names the file in errors ("params file")."""
    path = Path(path)
    where = f"{what} {str(path)!r}"
    if not path.is_file():
        raise ValueError(f"{where} not found")
    text = path.read_text()
    try:
        if path.suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            data = tomllib.loads(text)
    except Exception as e:  # every parser's error becomes one line
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"{where} is not valid: {first}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{where} must hold key = value pairs")
    return data
