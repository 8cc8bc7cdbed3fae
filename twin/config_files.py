"""Reading the project's small configuration files (parameters, twin, bounds): TOML, or
YAML / JSON by extension, into a dict, with one-line errors naming the file.

Every problem with the file itself (missing, a folder, unreadable, not text, empty, not
parsable, not a key/value table at its top) raises ``InputError``: one line that names
the file, says what is wrong and, where it helps, how to write it. The value checks
(``number``, ``flag``) are shared by the readers of each file's keys.
"""

from __future__ import annotations

import json
import math
import numbers
import re
import tomllib
from pathlib import Path

import yaml

from twin.outcome import InputError

YAML_SUFFIXES = (".yaml", ".yml")


class Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's float syntax.

    PyYAML implements YAML 1.1, where a float needs a dot: ``w_pos: 1e5`` reads as the
    *string* '1e5'. YAML 1.2 (and TOML, JSON, Python) read it as 100000.0, which is what
    anyone writing a weight means, so floats are resolved by the 1.2 core-schema rule.
    """


# The YAML 1.2 core schema's float (plus 1.1's '.inf'/'.nan' spellings, which it shares).
_YAML12_FLOAT = re.compile(
    r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
    re.X,
)
Yaml12Loader.add_implicit_resolver("tag:yaml.org,2002:float", _YAML12_FLOAT, list("-+0123456789."))


def describe(value: object) -> str:
    """A value as the user wrote it, with its kind when that is the problem."""
    if isinstance(value, bool):
        return f"{value!r} (a boolean)".lower()
    if isinstance(value, str):
        return f"{value!r} (a string)"
    if isinstance(value, list):
        return f"{value!r} (a list)"
    if isinstance(value, dict):
        return "a table"
    return repr(value)


def is_number(value: object) -> bool:
    """A real number as a file holds it: int or float, never a boolean (True is an int
    to Python, so `seconds = true` would otherwise read as 1) nor a numeric string, nor
    an integer too large for a float (TOML, JSON and YAML read 10**400 as an int)."""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return False
    try:
        float(value)
    except OverflowError:
        return False
    return True


def number(value: object, where: str, example: str, minimum: float = 0.0) -> float:
    """``value`` as a finite float >= minimum, or InputError naming ``where`` (the file
    and key) and showing ``example`` (how to write it)."""
    if not is_number(value):
        raise InputError(f"{where} must be a number, got {describe(value)}; write e.g. {example}")
    x = float(value)
    if not math.isfinite(x) or x < minimum:
        bound = f" >= {minimum:g}" if math.isfinite(minimum) else ""
        raise InputError(
            f"{where} must be a finite number{bound}, got {value!r}; write e.g. {example}"
        )
    return x


def flag(value: object, where: str, example: str) -> bool:
    """``value`` as a boolean: true/false only (1 or "yes" are refused, not guessed)."""
    if not isinstance(value, bool):
        raise InputError(
            f"{where} must be true or false, got {describe(value)}; write e.g. {example}"
        )
    return value


def read_mapping(path: str | Path, what: str) -> dict:
    """The key/value table in ``path``; ``what`` names the file in errors ("params file")."""
    path = Path(path)
    where = f"{what} {str(path)!r}"
    text = _read_text(path, where)
    if not text.strip():
        # An empty file is far more often a truncated write or a wrong path than a wish
        # for all defaults; leaving the flag out gives the defaults.
        raise InputError(f"{where} is empty; give at least one key, or leave the file out")
    data = _parse(text, path.suffix.lower(), where)
    if not isinstance(data, dict):
        raise InputError(f"{where} must hold key = value pairs at its top level, got {_kind(data)}")
    return data


def _read_text(path: Path, where: str) -> str:
    if path.is_dir():
        raise InputError(f"{where} is a folder, not a file")
    if not path.is_file():
        raise InputError(f"{where} not found")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(f"{where} cannot be read: {e.strerror or e}") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InputError(
            f"{where} is not a UTF-8 text file (byte {data[e.start]:#04x} at offset {e.start}); "
            "give a TOML, YAML or JSON file"
        ) from None


def _parse(text: str, suffix: str, where: str) -> object:
    try:
        if suffix in YAML_SUFFIXES:
            data = yaml.load(text, Loader=Yaml12Loader)  # a SafeLoader subclass
            # A YAML file of comments only holds nothing, as the same TOML file does.
            return {} if data is None else data
        if suffix == ".json":
            return json.loads(text)
        return tomllib.loads(text)
    except Exception as e:  # every parser's error becomes one line
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(f"{where} is not valid: {first}") from None


def _kind(data: object) -> str:
    if isinstance(data, list):
        return "a list"
    if isinstance(data, str):
        return "a string"
    return describe(data)
