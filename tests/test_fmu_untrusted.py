"""FMUs from elsewhere are untrusted input: a truncated binary, unsafe archive entries, a
folder, no binary for this platform, corrupt serialized states; unwritable build outputs;
temporary folders removed on every path; where the sources and the default FMU live."""

from __future__ import annotations

import os
import struct
import tempfile
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from twin_cosim.cli import main
from twin_cosim.twin.fmu import locations
from twin_cosim.twin.fmu.binary import _probe_in_child, probe_binary
from twin_cosim.twin.fmu.inspection import validate_fmu
from twin_cosim.twin.outcome import ExitCode
from twin_cosim.twin.plants import check_plant_spec
from twin_cosim.twin.plants.fmu_plant import FmuError, FmuPlant

BINARY = "binaries/linux64/ur10e.so"
Q_START = np.array([-0.0070411, -1.66363038, 2.06674712, -1.97391307, -1.57079633, -0.0070411])


def rezip(src: Path, dst: Path, edit=lambda name, data: [(name, data)]) -> Path:
    """Copy an FMU entry by entry; ``edit(name, data)`` returns the entries to write."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            for new_name, new_data in edit(name, zin.read(name)):
                zout.writestr(new_name, new_data)
    return dst


@pytest.fixture
def truncated_fmu(fmu_path, tmp_path):
    """The product FMU with its binary cut to half: dlopen of it in-process is SIGBUS."""
    return rezip(
        fmu_path,
        tmp_path / "bad.fmu",
        lambda n, d: [(n, d[: len(d) // 2] if n == BINARY else d)],
    )


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """tempfile's folder, here: what is left in it after a call was left by the call."""
    d = tmp_path / "tmp"
    d.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(d))
    return d


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    return lines[0]


# ---- a truncated binary ------------------------------------------------------------------


def test_run_refuses_a_truncated_binary_exit_2_nothing_written(truncated_fmu, tmp_path, capsys):
    out = tmp_path / "never"
    code = main(["run", "--plant", str(truncated_fmu), "--out", str(out), "--quiet"])
    line = one_line(capsys.readouterr().err)
    assert code == ExitCode.BAD_INPUT
    assert str(truncated_fmu) in line and "truncated" in line and BINARY in line
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.fmu"]


def test_validate_reports_a_truncated_binary_exit_1(truncated_fmu, capsys, private_tmp):
    assert main(["fmu", "validate", str(truncated_fmu)]) == ExitCode.PROBLEMS
    out = capsys.readouterr().out
    assert f"binary {BINARY} is unusable: truncated: " in out and "1 problem(s)" in out
    assert list(private_tmp.iterdir()) == []  # the probe's extraction folder is gone


def test_the_child_probe_survives_the_crash(truncated_fmu, tmp_path):
    """Without the ELF check, the child process dies of SIGBUS: this process does not."""
    so = tmp_path / "ur10e.so"
    so.write_bytes(zipfile.ZipFile(truncated_fmu).read(BINARY))
    assert _probe_in_child(so, ("fmi2DoStep",)) == (
        "loading it crashes the process (SIGBUS): the file is corrupt or truncated"
    )
    not_elf = tmp_path / "text.so"
    not_elf.write_bytes(b"hello")
    assert "cannot be loaded (OSError: " in probe_binary(not_elf)


def test_the_one_fmu_check_is_used_by_every_command(truncated_fmu, tmp_path):
    """check_plant_spec (run), _check_fidelity_fmus (tune) and FmuPlant all refuse it,
    each naming what the file was for."""
    from twin_cosim.cli.tune import _check_fidelity_fmus

    with pytest.raises(FmuError, match=r"^plant FMU '.*bad\.fmu': its binary .* truncated"):
        check_plant_spec(str(truncated_fmu))
    problem = SimpleNamespace(fidelity=lambda name: SimpleNamespace(plant=str(truncated_fmu)))
    with pytest.raises(FmuError, match=r"^high-fidelity FMU '.*bad\.fmu': its binary .* trunc"):
        _check_fidelity_fmus(problem, ("high",))
    missing = SimpleNamespace(fidelity=lambda name: SimpleNamespace(plant="none.fmu"))
    with pytest.raises(FmuError, match=r"^low-fidelity FMU 'none\.fmu' not found; .* --plant"):
        _check_fidelity_fmus(missing, ("low", "high"))
    with pytest.raises(FmuError, match=r"^FMU '.*bad\.fmu': its binary .* truncated"):
        FmuPlant(truncated_fmu, Q_START)


def test_a_binary_swapped_after_the_check_is_not_loaded(fmu_path, truncated_fmu, tmp_path):
    """setup probes the bytes it extracted, not the file checked earlier."""
    path = tmp_path / "swapped.fmu"
    path.write_bytes(fmu_path.read_bytes())
    plant = FmuPlant(path, Q_START)
    path.write_bytes(truncated_fmu.read_bytes())
    with pytest.raises(FmuError, match=r"its binary .* truncated"):
        plant.setup(0)


# ---- archive entries, folders, platforms, exit codes ---------------------------------------


def test_unsafe_entries_are_reported_and_refused(fmu_path, tmp_path, capsys):
    evil = rezip(
        fmu_path,
        tmp_path / "evil.fmu",
        lambda n, d: [(n, d), *([("../evil.txt", b"x"), ("/etc/abs.txt", b"y")] * (n == BINARY))],
    )
    assert main(["fmu", "validate", str(evil)]) == ExitCode.PROBLEMS
    out = capsys.readouterr().out
    assert "unsafe archive entry '../evil.txt'" in out
    assert "unsafe archive entry '/etc/abs.txt'" in out
    unsafe = r"unsafe archive entries \['\.\./evil\.txt', '/etc/abs\.txt'\]"
    with pytest.raises(FmuError, match=unsafe):
        FmuPlant(evil, Q_START)


def test_validate_bad_input_is_exit_2_one_line(tmp_path, capsys):
    folder = tmp_path / "unpacked.fmu"
    folder.mkdir()
    assert main(["fmu", "validate", str(folder)]) == ExitCode.BAD_INPUT
    assert "is a folder; give the .fmu file" in one_line(capsys.readouterr().err)
    assert main(["fmu", "validate", str(tmp_path / "nowhere.fmu")]) == ExitCode.BAD_INPUT
    assert "nowhere.fmu': no such file" in one_line(capsys.readouterr().err)
    assert main(["fmu", "info", str(folder)]) == ExitCode.BAD_INPUT
    assert "is a folder" in one_line(capsys.readouterr().err)
    with pytest.raises(FmuError, match="is a folder"):
        check_plant_spec(str(folder))


def test_validate_names_the_platforms_an_fmu_has(fmu_path, tmp_path):
    none = rezip(fmu_path, tmp_path / "none.fmu", lambda n, d: [] if n == BINARY else [(n, d)])
    (problem,) = validate_fmu(none)
    assert problem.endswith(f"no binary for linux64 (no {BINARY}; it has no binaries at all)")
    win = rezip(
        fmu_path,
        tmp_path / "win.fmu",
        lambda n, d: [("binaries/win64/ur10e.dll" if n == BINARY else n, d)],
    )
    (problem,) = validate_fmu(win)
    assert problem.endswith("(no binaries/linux64/ur10e.so; it has binaries for win64 only)")


def test_validate_exit_code_is_1_for_any_number_of_problems(tmp_path, capsys):
    bad = tmp_path / "bad.fmu"
    with zipfile.ZipFile(bad, "w") as zf:
        zf.writestr("modelDescription.xml", "<fmiModelDescription/>")
    assert main(["fmu", "validate", str(bad)]) == ExitCode.PROBLEMS
    assert capsys.readouterr().out.count("problem: ") >= 2
    text = tmp_path / "text.fmu"
    text.write_text("not a zip")
    assert main(["fmu", "validate", str(text)]) == ExitCode.PROBLEMS


# ---- temporary folders ---------------------------------------------------------------------


def test_extraction_folders_are_removed_on_every_path(fmu_path, private_tmp):
    plant = FmuPlant(fmu_path, Q_START, start_values={"internal_step": -1.0})
    with pytest.raises(Exception, match="initialisation failed"):
        plant.setup(0)
    assert list(private_tmp.iterdir()) == []  # failed setup: nothing left, no teardown needed
    plant = FmuPlant(fmu_path, Q_START)
    plant.setup(0)
    assert len(list(private_tmp.iterdir())) == 1
    plant.setup(0)  # set up twice: the first folder goes
    assert len(list(private_tmp.iterdir())) == 1
    plant.teardown()
    assert list(private_tmp.iterdir()) == []
    assert validate_fmu(fmu_path) == [] and list(private_tmp.iterdir()) == []


# ---- fmu build --output ----------------------------------------------------------------------


def _unwritable_cases(tmp_path: Path) -> list[tuple[Path, str]]:
    folder = tmp_path / "existing"
    folder.mkdir()
    readonly = tmp_path / "readonly"
    readonly.mkdir()
    readonly.chmod(0o555)
    cases = [
        (folder, "is a folder; give a file name"),
        (tmp_path / ("x" * 300 + ".fmu"), "longer than 255 bytes"),
    ]
    if os.geteuid() != 0:
        cases.append((readonly / "ur10e.fmu", "is not writable"))
    else:  # root writes anywhere permissions say no: use a place no one can write
        cases.append((Path("/proc/ur10e-test/ur10e.fmu"), "cannot be written"))
    return cases


def test_build_to_an_unwritable_output_is_exit_2_one_line_no_temp_files(
    tmp_path, capsys, private_tmp
):
    for output, message in _unwritable_cases(tmp_path):
        before = sorted(tmp_path.rglob("*"))
        assert main(["fmu", "build", "--output", str(output)]) == ExitCode.BAD_INPUT, output
        line = one_line(capsys.readouterr().err)
        assert line.startswith("twin-cosim fmu build: error: FMU file ") and message in line
        assert sorted(tmp_path.rglob("*")) == before  # no partial FMU, no temp file
        assert list(private_tmp.iterdir()) == []


def test_build_to_a_name_run_would_not_take_for_an_fmu_is_refused(tmp_path, capsys):
    """--plant tells an FMU from a plant name by .fmu: an FMU named otherwise could be
    built and never run."""
    output = tmp_path / "x"
    assert main(["fmu", "build", "--output", str(output)]) == ExitCode.BAD_INPUT
    err = capsys.readouterr().err
    assert err == (
        f"twin-cosim fmu build: error: FMU file {str(output)!r} must end in .fmu (--plant "
        f"tells an FMU from a plant name by it); e.g. {str(output) + '.fmu'!r}\n"
    )
    assert list(tmp_path.iterdir()) == []


# ---- the FMU's fmi2Reset and serialized states ----------------------------------------------


def _slave(path: Path):
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    fmu = FMU2Slave(
        guid=md.guid, unzipDirectory=extract(str(path)), modelIdentifier="ur10e", instanceName="s"
    )
    fmu.instantiate()
    return fmu, vr


def _init(fmu, vr, start: dict) -> None:
    for name, value in start.items():
        setter = fmu.setBoolean if isinstance(value, bool) else fmu.setReal
        setter([vr[name]], [value])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()


def _advance(fmu, vr, n: int, t0: float = 0.0) -> np.ndarray:
    tau = [vr[f"tau[{i}]"] for i in range(1, 7)]
    outs = [vr[f"{p}[{i}]"] for p in ("q", "v", "tau_applied") for i in range(1, 7)]
    rows = []
    for k in range(n):
        fmu.setReal(tau, list(3.0 * np.sin(np.arange(6) + 0.05 * k)))
        fmu.doStep(t0 + k * 0.002, 0.002)
        rows.append(fmu.getReal(outs))
    return np.array(rows)


def test_reset_gives_a_fresh_instance(fmu_path):
    """After a run with delay, noise and friction, and after an error, fmi2Reset brings the
    instance back to its start values: the next run is bit-identical to a fresh one's."""
    fresh, vr = _slave(fmu_path)
    _init(fresh, vr, {})
    expected = _advance(fresh, vr, 100)
    fmu, _ = _slave(fmu_path)
    _init(fmu, vr, {"delay": 0.01, "noise": True, "friction": True, "q0[2]": -1.0})
    _advance(fmu, vr, 50)
    fmu.reset()
    # back in instantiated mode: the outputs follow the (default) start values again
    assert fmu.getReal([vr["q[2]"], vr["delay"]]) == [0.0, 0.0]
    _init(fmu, vr, {})
    assert np.array_equal(_advance(fmu, vr, 100), expected)
    with pytest.raises(Exception, match="fmi2SetReal"):
        fmu.setReal([vr["tau[1]"]], [float("nan")])  # an error ...
    fmu.reset()  # ... and a reset from it
    _init(fmu, vr, {})
    assert np.array_equal(_advance(fmu, vr, 100), expected)
    for f in (fresh, fmu):
        f.terminate()
        f.freeInstance()


def test_corrupt_serialized_states_are_errors_not_crashes(fmu_path):
    fmu, vr = _slave(fmu_path)
    _init(fmu, vr, {"delay": 0.01})
    _advance(fmu, vr, 20)
    state = fmu.getFMUstate()
    blob = bytes(fmu.serializeFMUstate(state))
    fmu.freeFMUstate(state)
    # layout: magic[8] | total u64 | Core (mode i64, time f64, q[6], v[6], ...) | n u64 | entries
    n_at = next(
        o
        for o in range(16, len(blob) - 7, 8)
        if len(blob) == o + 8 + 56 * struct.unpack_from("<Q", blob, o)[0]
    )
    fixed = n_at + 8

    def patched(offset: int, fmt: str, value, base: bytes = blob) -> bytes:
        b = bytearray(base)
        struct.pack_into(fmt, b, offset, value)
        return bytes(b)

    corrupt = {
        "empty": b"",
        "garbage": bytes(range(256)) * 8,
        "magic only": blob[:8],
        "truncated": blob[:-5],
        "unknown mode": patched(16, "<q", 77),
        "time nan": patched(24, "<d", float("nan")),
        "q inf": patched(32, "<d", float("inf")),
        # no entries, total = the fixed size, n = 2^61: n * 56 wraps to 0 (mod 2^64), so a
        # size check by multiplication alone lets it through to a 2^61-entry copy
        "n wraps": patched(8, "<Q", fixed, patched(n_at, "<Q", 2**61, blob[:fixed])),
        "entry nan": patched(fixed, "<d", float("nan")),
    }
    for label, data in corrupt.items():
        with pytest.raises(Exception, match="fmi2DeSerializeFMUstate failed"):
            fmu.deSerializeFMUstate(data)
        assert label  # (which case failed shows in the traceback's locals)
    # the instance is unharmed: the good bytes still restore and step
    st = fmu.deSerializeFMUstate(blob)
    fmu.setFMUstate(st)
    fmu.freeFMUstate(st)
    assert np.isfinite(_advance(fmu, vr, 5, t0=0.04)).all()
    fmu.terminate()
    fmu.freeInstance()


# ---- where the sources and the default FMU are ----------------------------------------------


def test_locations_do_not_depend_on_the_working_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    root = Path(__file__).resolve().parents[1]
    assert root / "fmus" / "src" == locations.SRC_DIR
    assert set(locations.read_sources()) == {"ur10e_fmu.c", "ur10e_dynamics.c", "ur10e_dynamics.h"}
    assert locations.in_checkout() and locations.default_fmu_path() == root / "fmus" / "ur10e.fmu"
    # an installed copy (site-packages: no pyproject.toml) builds into the user cache
    site = tmp_path / "site-packages" / "twin_cosim"
    (site / "fmus" / "src").mkdir(parents=True)
    assert not locations.in_checkout(site)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert locations.user_cache_dir() == tmp_path / "cache" / "twin-cosim"


def test_the_wheel_carries_the_c_sources():
    """pyproject maps the namespace package twin_cosim.fmus.src onto fmus/src, whose
    package data are the C files, so `pip install .` ships them beside twin_cosim/twin
    (checked by hand: wheel -> fresh venv -> `fmu build` from /tmp)."""
    from setuptools.config.pyprojecttoml import read_configuration

    root = Path(__file__).resolve().parents[1]
    st = read_configuration(root / "pyproject.toml")["tool"]["setuptools"]
    assert "twin_cosim.fmus.src" in st["packages"] and st["package-dir"]["twin_cosim.fmus.src"]
    assert (root / st["package-dir"]["twin_cosim.fmus.src"]) == locations.SRC_DIR
    assert {"*.c", "*.h"} <= set(st["package-data"][""])  # "" = every package
