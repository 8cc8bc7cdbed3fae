"""A plant that is an FMI 2.0 Co-Simulation FMU, driven through fmpy's low-level API.

Any FMI 2.0 CS FMU can be the plant; by default its variables are named like the UR10e
FMU's (``tau[1..n]`` in, ``q[i]``, ``v[i]``, ``tau_applied[i]`` out), otherwise a
``port_map`` (a dict, or a small TOML file read by ``load_port_map``) names them::

    [inputs]
    tau = ["joint_torque_1", "joint_torque_2", ...]     # or "joint_torque_{i}" (i = 1..n)
    [outputs]
    q = ["angle_{i}"]
    v = [...]
    tau_applied = []          # the FMU has none: the output stays NaN

The loop is cheap: each step is one fmi2SetReal, one fmi2DoStep and one fmi2GetReal
called directly on the FMU's C functions with preallocated ctypes arrays; the output
ports ``q``, ``v`` and ``tau_applied`` are numpy views of the array fmi2GetReal writes.
``q0``/``v0`` go to the FMU's ``q0[i]``/``v0[i]`` start values when it has them.

FMUs from elsewhere are untrusted input: ``require_fmu`` (the one check every command
uses) refuses unsafe archive entries and probes the binary in a child process before this
process loads it (``twin.fmu.binary``: a truncated binary kills its loader with SIGBUS).
The extraction folder of ``setup`` is removed on every path, errors included.

Errors: a problem with the file or its variables raises ``FmuError`` (an ``InputError``:
exit code 2) naming the file, the problem and the fix; fmi2Discard, fmi2Error or
fmi2Fatal from a call during the run raises ``ComponentError`` naming the FMU, the time
and the status, with the FMU's last log message. fmi2Warning is logged (logger
``twin.fmu``), not fatal.
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import logging
import shutil
import tempfile
import tomllib
import weakref
import zipfile
from collections import deque
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np

from twin_cosim.twin.component import Component, ComponentError
from twin_cosim.twin.fmu.binary import probe_binary, probe_fmu_binary, unsafe_entries
from twin_cosim.twin.outcome import InputError

log = logging.getLogger("twin.fmu")

STATUS = {0: "fmi2OK", 1: "fmi2Warning", 2: "fmi2Discard", 3: "fmi2Error", 4: "fmi2Fatal"}
INPUT_PORTS = ("tau",)
# What fmus/ur10e's fmi2DoStep logs when its state is not finite (with fmi2Error).
NON_FINITE_MESSAGE = "the state is not finite"
OUTPUT_PORTS = ("q", "v", "tau_applied")
# The FMU's C forward kinematics and Pinocchio's agree to ~1e-15 m on the same model; a
# nanometre apart is another model.
GEOMETRY_TOLERANCE_M = 1e-9


class FmuError(InputError):
    """The FMU cannot be used as a plant: the message names the file, the problem, the fix."""


def _names(spec: Any, n: int, where: str) -> list[str]:
    if isinstance(spec, str):
        spec = [spec]
    if not isinstance(spec, list | tuple) or not all(isinstance(s, str) for s in spec):
        raise FmuError(f"{where}: expected a list of variable names, got {spec!r}")
    if len(spec) == 1 and "{i}" in spec[0]:
        return [spec[0].format(i=i + 1) for i in range(n)]
    return list(spec)


def load_port_map(path: str | Path) -> dict:
    """Read a port map from TOML: tables ``inputs`` (port ``tau``) and ``outputs`` (ports
    ``q``, ``v``, ``tau_applied``), each port a list of FMU variable names."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise FmuError(f"port map {path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise FmuError(f"port map {path}: not valid TOML ({e})") from None
    _check_port_map(data, str(path))
    return data


def _check_port_map(data: dict, where: str) -> None:
    unknown = set(data) - {"inputs", "outputs"}
    if unknown:
        raise FmuError(f"port map {where}: unknown table(s) {sorted(unknown)}; use inputs, outputs")
    for table, ports in (("inputs", INPUT_PORTS), ("outputs", OUTPUT_PORTS)):
        bad = set(data.get(table, {})) - set(ports)
        if bad:
            raise FmuError(
                f"port map {where}: unknown {table} port(s) {sorted(bad)}; "
                f"the plant's {table} are {list(ports)}"
            )


def _default_names(port: str, n: int) -> list[str]:
    return [f"{port}[{i + 1}]" for i in range(n)]


BUILD_HINT = "build it with `twin-cosim fmu build` or `make fmu`, or check the path"


def read_fmu_description(path: Path, what: str = "FMU", fix: str = BUILD_HINT):
    """The model description of an FMI 2.0 CS FMU with a binary for this platform, read
    from the archive without extracting or loading anything. Raises ``FmuError``."""
    import fmpy
    from fmpy import read_model_description

    path = Path(path)
    where = f"{what} {str(path)!r}"
    if path.is_dir():
        raise FmuError(f"{where} is a folder; give the .fmu file (a zip archive)")
    if not path.is_file():
        raise FmuError(f"{where} not found; {fix}")
    if not zipfile.is_zipfile(path):
        raise FmuError(f"{where}: not a zip archive; an FMU is a zip file: rebuild or re-export it")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
            unsafe = unsafe_entries(sorted(names))
            if unsafe:
                raise FmuError(
                    f"{where}: unsafe archive entries {unsafe[:3]} (absolute or outside the "
                    "FMU's folder); refused: re-export it"
                )
            if "modelDescription.xml" not in names:
                raise FmuError(
                    f"{where}: no modelDescription.xml at the top of the archive; re-export "
                    "the FMU (the zip must hold modelDescription.xml, binaries/, ...)"
                )
            xml = zf.read("modelDescription.xml")
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise FmuError(f"{where}: a corrupt zip archive ({e}); rebuild or re-export it") from None
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as e:
        raise FmuError(
            f"{where}: modelDescription.xml is not valid XML ({e}); re-export it"
        ) from None
    version = root.get("fmiVersion")
    if version != "2.0":
        raise FmuError(
            f"{where}: is FMI {version}; this plant drives FMI 2.0 Co-Simulation FMUs: "
            "export it as FMI 2.0"
        )
    if root.find("CoSimulation") is None:
        kind = "Model Exchange only" if root.find("ModelExchange") is not None else "neither"
        raise FmuError(
            f"{where}: is {kind}; this plant needs Co-Simulation: "
            "export it with Co-Simulation (a solver inside the FMU)"
        )
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as e:
        raise FmuError(
            f"{where}: modelDescription.xml cannot be read ({e}); re-export it"
        ) from None
    binary = binary_entry(md)
    if binary not in names:
        has_src = any(x.startswith("sources/") and x.endswith(".c") for x in names)
        raise FmuError(
            f"{where}: has no binary for {fmpy.platform} (no {binary}); build it on this "
            "platform" + (f" (`fmpy compile {path}`: it has C sources)" if has_src else "")
        )
    return md


def binary_entry(md) -> str:
    """The archive entry of the Co-Simulation binary for this platform."""
    import fmpy

    ident = md.coSimulation.modelIdentifier
    return f"binaries/{fmpy.platform}/{ident}{fmpy.sharedLibraryExtension}"


def require_fmu(path: str | Path, what: str = "FMU", fix: str = BUILD_HINT):
    """The one check that an FMU can be a plant, for every command: it exists, is an FMI
    2.0 CS archive with safe entry names and a binary for this platform, and that binary
    loads (probed in a child process: a corrupt one cannot take this process down).
    Returns its model description; raises ``FmuError`` (bad input, one line) naming
    ``what`` and the path."""
    path = Path(path)
    md = read_fmu_description(path, what, fix)
    binary = binary_entry(md)
    problem = probe_fmu_binary(path, binary)
    if problem:
        raise FmuError(f"{what} {str(path)!r}: its binary {binary} is unusable: {problem}")
    return md


def _resolve_ports(path: Path, md, variables: dict, port_map: dict, n: int) -> dict:
    """Port -> the FMU's variable names (n each; tau_applied may map to none)."""
    where = f"FMU {path}"
    _check_port_map(port_map, where)
    out: dict[str, list[str]] = {}
    missing: list[str] = []
    for table, ports in (("inputs", INPUT_PORTS), ("outputs", OUTPUT_PORTS)):
        want = "input" if table == "inputs" else "output"
        for port in ports:
            spec = port_map.get(table, {}).get(port)
            names = _default_names(port, n) if spec is None else _names(spec, n, where)
            if not names and port != "tau_applied":
                raise FmuError(f"{where}: port {port} must map to {n} variables, not none")
            if names and len(names) != n:
                raise FmuError(
                    f"{where}: port {port} maps to {len(names)} variables, the plant has {n} "
                    f"joints: list {n} names in port_map[{table!r}][{port!r}]"
                )
            for name in names:
                var = variables.get(name)
                if var is None:
                    missing.append(name)
                elif var.type != "Real" or (want == "input") != (var.causality == "input"):
                    raise FmuError(
                        f"{where}: variable {name} for port {port} is a {var.causality} "
                        f"{var.type}; it must be a Real {want}"
                    )
            out[port] = names
    if missing:
        raise FmuError(
            f"{where}: missing port variables {', '.join(missing)}; this FMU has inputs "
            f"{_summary(md, 'input')} and outputs {_summary(md, 'output')}: "
            "give a port_map naming its variables"
        )
    return out


def _start_value(path: Path, variables: dict, name: str, value: Any) -> tuple[Any, Any]:
    """(variable, value converted to its type) for a start value."""
    where = f"FMU {path}"
    var = variables.get(name)
    if var is None:
        raise FmuError(f"{where}: has no variable {name!r} to set a start value for")
    if var.causality not in ("parameter", "input") or var.variability == "constant":
        raise FmuError(
            f"{where}: {name} is a {var.variability} {var.causality}: only parameters "
            "and inputs take start values"
        )
    try:
        if var.type == "Real":
            value = float(value)
        elif var.type in ("Integer", "Enumeration"):
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            value = int(value)
        elif var.type == "Boolean":
            if value not in (0, 1, True, False):
                raise ValueError(value)
            value = bool(value)
        else:
            value = str(value)
    except (TypeError, ValueError):
        raise FmuError(
            f"{where}: start value {name} = {value!r} is not a valid {var.type}"
        ) from None
    return var, value


# fmpy's logging proxy keeps ONE Python logger for the whole process (a C static that
# every addLoggerProxy call overwrites): a logger per plant would leave it pointing at a
# freed ctypes trampoline once that plant is gone, and the next FMU message anywhere in
# the process would jump into freed memory (a segfault seen in the test suite), or reach
# the wrong plant. So there is one logger, alive as long as the process, that finds the
# plant by the componentEnvironment each instance was given; messages of instances that
# are not ours (fmpy's default callbacks: componentEnvironment NULL) go to fmpy's printer.
_LOGGING_PLANTS: weakref.WeakValueDictionary[int, FmuPlant] = weakref.WeakValueDictionary()
_ENV_IDS = itertools.count(1)
_PROCESS_LOGGER = None


def _route_log(env, instance_name, status, category, message) -> None:
    plant = _LOGGING_PLANTS.get(env) if env else None
    if plant is not None:
        plant._logger(env, instance_name, status, category, message)
    else:
        from fmpy.fmi1 import printLogMessage

        printLogMessage(env, instance_name, status, category, message)


def _process_logger():
    global _PROCESS_LOGGER
    if _PROCESS_LOGGER is None:
        from fmpy.fmi2 import fmi2CallbackLoggerTYPE

        _PROCESS_LOGGER = fmi2CallbackLoggerTYPE(_route_log)
    return _PROCESS_LOGGER


class FmuPlant(Component):
    """The plant as an FMI 2.0 Co-Simulation FMU. Ports as in ``twin.plants``."""

    name = "fmu"

    def __init__(
        self,
        path: str | Path,
        q0: np.ndarray,
        v0: np.ndarray | None = None,
        start_values: dict[str, float | bool | int] | None = None,
        port_map: dict | None = None,
        optional_start_values: dict[str, float | bool | int] | None = None,
        expected_tcp: np.ndarray | None = None,
    ) -> None:
        """``optional_start_values`` are set only where the FMU has such a variable and
        ``start_values`` does not name it (the master's defaults for its own FMU).
        ``expected_tcp``: tool0's position at q0 in the run's robot model [m]; an FMU with
        ``tcp[i]`` outputs that puts it elsewhere is another geometry (its kinematics are
        built in: a calibrated twin needs an FMU built from it) and is refused."""
        super().__init__()
        self.expected_tcp = None if expected_tcp is None else np.asarray(expected_tcp, float)
        self.path = Path(path)
        self.q0 = np.array(q0, dtype=float).ravel()
        n = self.q0.size
        self.v0 = np.zeros(n) if v0 is None else np.array(v0, dtype=float).ravel()
        if self.v0.size != n:
            raise FmuError(f"FMU {self.path}: v0 has {self.v0.size} values, q0 has {n}")
        md = require_fmu(self.path)
        self.model_description = md
        variables = {v.name: v for v in md.modelVariables}
        self.port_names = _resolve_ports(self.path, md, variables, port_map or {}, n)
        sv = {k: v for k, v in (optional_start_values or {}).items() if k in variables}
        sv.update(start_values or {})
        for key, values in (("q0", self.q0), ("v0", self.v0)):
            names = _default_names(key, n)
            if all(x in variables for x in names):
                clash = [x for x in names if x in sv]
                if clash:
                    raise FmuError(
                        f"FMU {self.path}: start values {clash} clash with the {key} argument: "
                        f"pass {key} only"
                    )
                sv.update({x: float(val) for x, val in zip(names, values)})
            elif key == "q0":
                log.warning("FMU %s has no q0[i] start values: its initial state is its own", path)
        self._start = [_start_value(self.path, variables, k, val) for k, val in sv.items()]

        # Preallocated ctypes arrays: one set, one step, one get per step.
        self._n = n
        vr = ctypes.c_uint
        self._vr_in = (vr * n)(*[variables[x].valueReference for x in self.port_names["tau"]])
        out_names = [x for p in OUTPUT_PORTS for x in self.port_names[p]]
        self._vr_out = (vr * len(out_names))(*[variables[x].valueReference for x in out_names])
        self._n_out = len(out_names)
        self._in = (ctypes.c_double * n)()
        self._in_np = np.frombuffer(self._in, dtype=np.float64)
        self._out = (ctypes.c_double * max(1, self._n_out))()
        out_np = np.frombuffer(self._out, dtype=np.float64)
        out_np[:] = np.nan
        self.outputs = {}
        k = 0
        for port in OUTPUT_PORTS:
            if self.port_names[port]:
                self.outputs[port] = out_np[k : k + n]
                k += n
            else:  # the FMU has no such output: it stays NaN
                self.outputs[port] = np.full(n, np.nan)
        self.outputs["q"][:] = self.q0
        self.outputs["v"][:] = self.v0
        self.inputs = {"tau": np.zeros(n)}
        self.messages: deque[str] = deque(maxlen=20)
        self._fmu = None
        self._unzipdir: Path | None = None
        self._cleanup = None

    # ---- life cycle ----------------------------------------------------------------

    def _logger(self, env, instance_name, status, category, message) -> None:
        text = message.decode("utf-8", "replace") if message else ""
        label = STATUS.get(status, str(status))
        self.messages.append(f"[{label}] {text}")
        # Errors become the text of the exception that follows: not logged twice loudly.
        level = logging.DEBUG if status == 0 else logging.WARNING if status == 1 else logging.INFO
        log.log(level, "%s %s: %s", self.path.name, label, text)

    def _last_message(self) -> str:
        """The FMU's last error message (else its last message), for an exception."""
        for m in reversed(self.messages):
            if not m.startswith(("[fmi2OK]", "[fmi2Warning]")):
                return f": {m}"
        return f": {self.messages[-1]}" if self.messages else ""

    def _check(self, status: int, what: str, t_ns: int) -> None:
        if status == 0:
            return
        if status == 1:
            log.warning(
                "FMU %s: %s returned fmi2Warning at t = %.6f s", self.path, what, t_ns * 1e-9
            )
            return
        raise ComponentError(
            f"FMU {self.path}: {what} returned {STATUS.get(status, status)} at "
            f"t = {t_ns * 1e-9:.6f} s{self._last_message()}",
            t_ns,
        )

    def setup(self, t0_ns: int) -> None:
        if self._fmu is not None or self._cleanup is not None:
            self.teardown()
        try:
            self._setup(t0_ns)
        except BaseException:
            self.teardown()  # the instance and its extraction folder go, on every error
            raise

    def _setup(self, t0_ns: int) -> None:
        import fmpy
        from fmpy import extract, free
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
        )
        from fmpy.logging import addLoggerProxy

        md = self.model_description
        # Our own folder, registered for removal before anything can fail (fmpy's
        # extract leaks the one it makes when it refuses an archive).
        self._unzipdir = Path(tempfile.mkdtemp(prefix="fmu_"))
        self._cleanup = weakref.finalize(self, shutil.rmtree, self._unzipdir, True)
        extract(str(self.path), unzipdir=str(self._unzipdir))
        # The bytes about to be loaded into this process are the bytes probed (the file
        # may have changed since the check; the probe's cache makes this cheap).
        binary = binary_entry(md)
        problem = probe_binary(self._unzipdir / binary)
        if problem:
            raise FmuError(f"FMU {str(self.path)!r}: its binary {binary} is unusable: {problem}")
        try:
            fmu = FMU2Slave(
                guid=md.guid,
                unzipDirectory=str(self._unzipdir),
                modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName=self.name,
            )
        except Exception as e:
            raise FmuError(
                f"FMU {self.path}: its binary cannot be loaded ({e}); rebuild it"
            ) from None
        # C allocators straight from libc (no Python in the call); the logger is fmpy's
        # proxy (it formats the variadic message) in front of the one process-wide
        # Python logger, which routes by componentEnvironment to this plant.
        cb = fmi2CallbackFunctions()
        cb.logger = _process_logger()
        cb.allocateMemory = ctypes.cast(fmpy.calloc, fmi2CallbackAllocateMemoryTYPE)
        cb.freeMemory = ctypes.cast(free, fmi2CallbackFreeMemoryTYPE)
        self._env = next(_ENV_IDS)
        _LOGGING_PLANTS[self._env] = self
        cb.componentEnvironment = self._env
        addLoggerProxy(ctypes.byref(cb))
        self._callbacks = cb
        try:
            fmu.instantiate(callbacks=cb)
        except Exception as e:
            with contextlib.suppress(Exception):
                fmu.freeLibrary()
            raise FmuError(
                f"FMU {self.path}: fmi2Instantiate failed ({e}){self._last_message()}"
            ) from None
        self._fmu = fmu
        t0 = t0_ns * 1e-9
        try:
            for var, value in self._start:
                vr = [var.valueReference]
                if var.type == "Real":
                    fmu.setReal(vr, [value])
                elif var.type in ("Integer", "Enumeration"):
                    fmu.setInteger(vr, [value])
                elif var.type == "Boolean":
                    fmu.setBoolean(vr, [value])
                else:
                    fmu.setString(vr, [value])
            fmu.setupExperiment(startTime=t0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()
        except Exception as e:
            raise ComponentError(
                f"FMU {self.path}: initialisation failed at t = {t0:.6f} s ({e})"
                f"{self._last_message()}",
                t0_ns,
            ) from None
        # The three calls of the loop, as bare C function pointers: without ctypes'
        # argument conversion (fmpy sets argtypes) a call costs half as much. Every
        # argument is passed as a ctypes object of the C type.
        dll = fmu.dll
        self._c = ctypes.c_void_p(fmu.component)
        self._set_real = _bare(dll.fmi2SetReal)
        self._do_step = _bare(dll.fmi2DoStep)
        self._get_real = _bare(dll.fmi2GetReal)
        self._n_in_c = ctypes.c_size_t(self._n)
        self._n_out_c = ctypes.c_size_t(self._n_out)
        self._tau_src = None
        self._check(
            self._get_real(self._c, self._vr_out, self._n_out_c, self._out), "fmi2GetReal", t0_ns
        )
        self._check_geometry(fmu)

    def _check_geometry(self, fmu) -> None:
        names = [f"tcp[{i + 1}]" for i in range(3)]
        variables = {v.name: v for v in self.model_description.modelVariables}
        if self.expected_tcp is None or not all(x in variables for x in names):
            return
        tcp = np.array(fmu.getReal([variables[x].valueReference for x in names]))
        apart = float(np.linalg.norm(tcp - self.expected_tcp))
        if not apart <= GEOMETRY_TOLERANCE_M:
            raise FmuError(
                f"FMU {str(self.path)!r} is another geometry than the run's robot: its tool0 "
                f"is {apart * 1e3:.3g} mm away at the start; build it from the same twin "
                "(twin-cosim fmu build --twin FILE) and give it with --plant"
            )

    def _bind_input(self, tau: Any) -> None:
        """Pass the input buffer itself to fmi2SetReal when it is a float64 C array."""
        self._tau_src = tau
        if (
            isinstance(tau, np.ndarray)
            and tau.dtype == np.float64
            and tau.flags.c_contiguous
            and tau.size == self._n
        ):
            self._tau_ptr = tau.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
            self._copy_in = False
        else:
            self._tau_ptr = self._in
            self._copy_in = True

    def step(self, t_ns: int, dt_ns: int) -> None:
        tau = self.inputs["tau"]
        if tau is not self._tau_src:
            self._bind_input(tau)
        if self._copy_in:
            self._in_np[:] = tau
        c = self._c
        s = self._set_real(c, self._vr_in, self._n_in_c, self._tau_ptr)
        if s:
            self._check(s, "fmi2SetReal", t_ns)
        s = self._do_step(c, _double(t_ns * 1e-9), _double(dt_ns * 1e-9), _TRUE)
        if s:
            if s >= 2 and NON_FINITE_MESSAGE in self._last_message():
                # The FMU's state blew up: report it like every plant does (a non-finite
                # state), and let the run's DivergenceMonitor judge it.
                self.outputs["q"][:] = np.nan
                self.outputs["v"][:] = np.nan
                return
            self._check(s, "fmi2DoStep", t_ns)
        s = self._get_real(c, self._vr_out, self._n_out_c, self._out)
        if s:
            self._check(s, "fmi2GetReal", t_ns + dt_ns)

    def teardown(self) -> None:
        fmu, self._fmu = self._fmu, None
        if fmu is not None:
            # after an error the FMU may refuse to terminate: free it anyway
            with contextlib.suppress(Exception):
                fmu.fmi2Terminate(fmu.component)
            try:
                fmu.freeInstance()
            except Exception as e:
                log.warning("FMU %s: freeing the instance failed: %s", self.path, e)
        if self._cleanup is not None:
            self._cleanup()
            self._cleanup = None


_double = ctypes.c_double
_TRUE = ctypes.c_int(1)
_BARE = ctypes.CFUNCTYPE(ctypes.c_int)


def _bare(function) -> Any:
    """The C function behind a ctypes function, with no argument conversion."""
    return _BARE(ctypes.cast(function, ctypes.c_void_p).value)


def _summary(md, causality: str, limit: int = 8) -> str:
    names = [v.name for v in md.modelVariables if v.causality == causality]
    if not names:
        return "(none)"
    more = f", ... ({len(names)} in all)" if len(names) > limit else ""
    return "[" + ", ".join(names[:limit]) + more + "]"
