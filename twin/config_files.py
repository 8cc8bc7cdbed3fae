"""Reading the project's small configuration files (parameters, twin, bounds): TOML, or
YAML / JSON by extension, into a dict, with one-line errors naming the file; and
writing TOML (``toml_dumps``, the one TOML writer: params files, twin files).

Every problem with the file itself (missing, a folder, unreadable, not text, empty, not
parsable, not a key/value table at its top) raises ``InputError``: one line that names
the file, says what is wrong and, where it helps, how to write it. The value checks
(``number``, ``flag``) are shared by the readers of each file's keys.

``toml_dumps`` writes lists on one line (``Kp_c = [1.0, 1.0, 1.0]``, a joint's six
values), as a person writes them; tomli-w, the library writer, puts every element on a
line of its own.
"""

from __future__ import annotations

import json
import math
import numbers
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path

import yaml

from twin_cosim.twin.outcome import InputError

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
    return read_mapping_text(path, what)[0]


def read_mapping_text(path: str | Path, what: str) -> tuple[dict, str]:
    """(``read_mapping``'s table, the text it was parsed from): one read, for a caller
    that keeps the file as it was read."""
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
    return data, text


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


def toml_dumps(mapping: Mapping[str, object], where: str = "") -> str:
    """``mapping`` as TOML that ``tomllib.loads`` reads back equal, floats bit for bit.

    Its plain keys first, then each table as ``[name]`` (nested: ``[a.b]``; a table of
    tables only needs no header) after a blank line; lists on one line, a table inside a
    list inline. Holds booleans, integers, floats (inf and nan included), strings, lists
    or tuples and mappings with string keys; anything else (None, an object, a string
    that is not Unicode) raises InputError naming its key, ``where`` the key path above.
    """
    return "".join(f"{line}\n" for line in _toml_table(mapping, [], where))


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_table(table: Mapping, path: list[str], where: str) -> list[str]:
    values, subtables = [], []
    for k, v in table.items():
        at = f"{where}.{k}" if where else str(k)
        if isinstance(v, Mapping):
            subtables.append((_toml_key(k, at), v, at))
        else:
            values.append(f"{_toml_key(k, at)} = {_toml_value(v, at)}")
    # Plain keys before any sub-table: after a [header] they would belong to it.
    lines = [f"[{'.'.join(path)}]"] if path and (values or not subtables) else []
    lines += values
    for key, v, at in subtables:
        sub = _toml_table(v, [*path, key], at)
        lines += ["", *sub] if lines else sub
    return lines


def _toml_key(key: object, where: str) -> str:
    if not isinstance(key, str):
        raise InputError(f"{where}: the key {key!r} is not a string; TOML keys are text")
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key, where)


def _toml_string(s: str, where: str) -> str:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:  # a lone surrogate: a file name in another encoding
        raise InputError(
            f"{where}: {s!r} is not valid Unicode (a path in another encoding?); TOML holds "
            "UTF-8 text only"
        ) from None
    # JSON's escapes (\" \\ \n \t \uXXXX for control characters) are TOML's; TOML
    # also wants DEL escaped, which JSON leaves as is.
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(v: object, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return _toml_string(v, where)
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):
        x = float(v)  # repr of a NumPy float is "np.float64(...)", not a number
        if math.isnan(x):
            return "-nan" if math.copysign(1.0, x) < 0 else "nan"
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return repr(x)  # the shortest text that reads back to the same float
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x, f"{where}[{i}]") for i, x in enumerate(v)) + "]"
    if isinstance(v, Mapping):  # a table inside a list: TOML's inline table
        items = (
            f"{_toml_key(k, f'{where}.{k}')} = {_toml_value(x, f'{where}.{k}')}"
            for k, x in v.items()
        )
        return "{" + ", ".join(items) + "}"
    raise InputError(f"{where}: {describe(v)} cannot be written to a TOML file")
