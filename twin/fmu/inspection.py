"""``validate_fmu`` and ``fmu_info``: look at an FMU (ours or anyone's) without trusting it.

``validate_fmu`` returns the problems found (an empty list: valid) and raises
``FmuError`` (an ``InputError``: exit code 2) only when there is nothing to validate: a
missing path or a folder. It checks the archive's entry names, fmpy's validation of
``modelDescription.xml``, that a binary for this platform exists, and that it loads
(``twin.fmu.binary``: ELF checks, then a child process), so "valid" means usable here.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

from twin_cosim.twin.fmu.binary import probe_fmu_binary, unsafe_entries


def validate_fmu(path: str | Path) -> list[str]:
    """Problems found in the FMU at ``path`` (empty when valid)."""
    import fmpy
    from fmpy.validation import validate_fmu as fmpy_validate

    from twin_cosim.twin.plants.fmu_plant import FmuError, binary_entry

    path = Path(path)
    if path.is_dir():
        raise FmuError(f"{str(path)!r} is a folder; give the .fmu file (a zip archive)")
    if not path.exists():
        raise FmuError(f"{str(path)!r}: no such file")
    if not zipfile.is_zipfile(path):
        return [f"{path}: not a zip archive (an FMU is a zip file)"]
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
            corrupt = zf.testzip()
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        return [f"{path}: a corrupt zip archive ({e})"]
    problems = [
        f"{path}: unsafe archive entry {n!r} (absolute, or outside the FMU's folder)"
        for n in unsafe_entries(names)
    ]
    if corrupt is not None:
        problems.append(f"{path}: archive entry {corrupt!r} is corrupt (CRC mismatch)")
    try:
        problems += [f"{path}: {p}" for p in fmpy_validate(str(path))]
        md = fmpy.read_model_description(str(path), validate=False)
    except Exception as e:  # fmpy raises anything on a broken description
        return [*problems, f"{path}: modelDescription.xml cannot be read ({e})"]
    if md.coSimulation is None:
        return [*problems, f"{path}: not a Co-Simulation FMU (the plant needs one)"]
    binary = binary_entry(md)
    if binary not in names:
        platforms = sorted(
            {
                n.split("/")[1]
                for n in names
                if n.count("/") >= 2 and n.startswith("binaries/") and not n.endswith("/")
            }
        )
        has = f"binaries for {', '.join(platforms)} only" if platforms else "no binaries at all"
        problems.append(f"{path}: no binary for {fmpy.platform} (no {binary}; it has {has})")
    else:
        problem = probe_fmu_binary(path, binary)
        if problem:
            problems.append(f"{path}: binary {binary} is unusable: {problem}")
    return problems


def fmu_info(path: str | Path) -> str:
    """A human-readable summary: fmpy's model info, capabilities and all variables."""
    from fmpy.util import fmu_info as _info

    from twin_cosim.twin.plants.fmu_plant import read_fmu_description

    path = Path(path)
    md = read_fmu_description(path)  # one-line FmuError for a missing, broken or unusable file
    lines = [_info(str(path), causalities=["input", "output", "parameter"]).rstrip(), ""]
    cs = md.coSimulation
    if cs is not None:
        lines.append("Co-Simulation")
        for attr in (
            "modelIdentifier",
            "canHandleVariableCommunicationStepSize",
            "canGetAndSetFMUstate",
            "canSerializeFMUstate",
        ):
            lines.append(f"  {attr:40} {getattr(cs, attr, None)}")
    lines.append(f"  GUID {md.guid}")
    return "\n".join(lines)
