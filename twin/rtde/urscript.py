"""The URScript the twin runs: a subset, interpreted one controller cycle at a time.

A program sent to the script port (ur_rtde's ``sendCustomScript*``, a user's own
``.script``) is one ``def name():`` (or ``sec``) ... ``end`` (bare statements only where
the sender closes the connection after them: the port takes a program whole at its
``end`` or at the close). It holds assignments (``x = ...`` or ``x[i] = ...``, with
``global`` / ``local``), ``if`` / ``elif`` / ``else``, ``while``, ``halt`` and calls of
``FUNCTIONS``; its expressions are numbers, booleans, strings, lists, poses ``p[...]``,
variables, arithmetic on numbers, comparisons, ``and`` / ``or`` / ``not`` and indexing.
What the parser can see is outside (another ``def``, ``thread``, sockets, a function
not listed, a call that acts inside an expression) is refused before the program
starts, naming its line; what only running shows (a wrong type, an unreachable pose)
stops the program at that line (``UrScriptError`` both).

Time: a motion, ``sleep`` or ``sync`` takes the cycles it takes on the twin's clock;
each pass of a ``while`` loop at least one cycle (a loop that never waits would stall a
robot's controller too).
"""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Generator, Iterator
from dataclasses import dataclass, field


class UrScriptError(ValueError):
    """A program outside the subset (before it runs), or one that fails while it runs."""

    def __init__(self, line: int, message: str) -> None:
        super().__init__(f"URScript line {line}: {message}")
        self.line = line


class Pose(tuple):
    """A URScript pose p[x, y, z, rx, ry, rz] (m, rotation vector), not a joint list."""


# name -> (kind, the arguments it takes in order, their defaults): "motion" waits for its
# end, "wait" for time, "act" acts at once, "pure" only computes.
FUNCTIONS: dict[str, tuple[str, tuple[str, ...], dict]] = {
    "movej": ("motion", ("q", "a", "v", "t", "r"), {"a": 1.4, "v": 1.05, "t": 0.0, "r": 0.0}),
    "movel": ("motion", ("pose", "a", "v", "t", "r"), {"a": 1.2, "v": 0.25, "t": 0.0, "r": 0.0}),
    "stopj": ("motion", ("a",), {}),
    "stopl": ("motion", ("a",), {}),
    "sleep": ("wait", ("t",), {}),
    "sync": ("wait", (), {}),
    "textmsg": ("act", ("s1", "s2"), {"s2": ""}),
    "popup": ("act", ("s", "title", "warning", "error", "blocking"),
              {"title": "Popup", "warning": False, "error": False, "blocking": False}),
    "set_tcp": ("act", ("pose",), {}),
    "set_payload": ("act", ("m", "cog"), {"cog": None}),
    "set_standard_digital_out": ("act", ("n", "b"), {}),
    "set_digital_out": ("act", ("n", "b"), {}),
    "set_configurable_digital_out": ("act", ("n", "b"), {}),
    "set_tool_digital_out": ("act", ("n", "b"), {}),
    "set_standard_analog_out": ("act", ("n", "f"), {}),
    "set_analog_out": ("act", ("n", "f"), {}),
    "write_output_integer_register": ("act", ("address", "value"), {}),
    "write_output_float_register": ("act", ("address", "value"), {}),
    "write_output_boolean_register": ("act", ("address", "value"), {}),
    "read_input_integer_register": ("pure", ("address",), {}),
    "read_input_float_register": ("pure", ("address",), {}),
    "read_input_boolean_register": ("pure", ("address",), {}),
    "get_standard_digital_out": ("pure", ("n",), {}),
    "get_standard_digital_in": ("pure", ("n",), {}),
    "get_actual_joint_positions": ("pure", (), {}),
    "get_actual_joint_speeds": ("pure", (), {}),
    "get_actual_tcp_pose": ("pure", (), {}),
    "get_target_tcp_pose": ("pure", (), {}),
    "get_forward_kin": ("pure", ("q", "tcp"), {"q": None, "tcp": None}),
    "get_inverse_kin": ("pure", ("x", "qnear"), {"qnear": None}),
    "pose_trans": ("pure", ("p_from", "p_from_to"), {}),
    "pose_add": ("pure", ("p_1", "p_2"), {}),
    "pose_inv": ("pure", ("p_from",), {}),
    "pose_dist": ("pure", ("p_from", "p_to"), {}),
    "d2r": ("pure", ("d",), {}),
    "r2d": ("pure", ("r",), {}),
    "sqrt": ("pure", ("f",), {}),
    "sin": ("pure", ("f",), {}),
    "cos": ("pure", ("f",), {}),
    "tan": ("pure", ("f",), {}),
    "atan2": ("pure", ("y", "x"), {}),
    "norm": ("pure", ("a",), {}),
    "floor": ("pure", ("f",), {}),
    "ceil": ("pure", ("f",), {}),
    "str_cat": ("pure", ("op1", "op2"), {}),
    "to_str": ("pure", ("val",), {}),
}  # fmt: skip

_BINARY = {
    ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b, ast.Mod: lambda a, b: a % b, ast.Pow: lambda a, b: a**b,
}  # fmt: skip
_COMPARE = {
    ast.Eq: lambda a, b: a == b, ast.NotEq: lambda a, b: a != b, ast.Lt: lambda a, b: a < b,
    ast.LtE: lambda a, b: a <= b, ast.Gt: lambda a, b: a > b, ast.GtE: lambda a, b: a >= b,
}  # fmt: skip
_NODES = (
    ast.Expression, ast.Constant, ast.List, ast.Name, ast.Load, ast.BinOp, ast.UnaryOp,
    ast.BoolOp, ast.Compare, ast.Call, ast.keyword, ast.Subscript, ast.USub, ast.UAdd,
    ast.Not, ast.And, ast.Or, *_BINARY, *_COMPARE,
)  # fmt: skip
_POSE = "__pose__"


@dataclass
class Statement:
    line: int
    kind: str  # assign | call | if | while | halt
    expr: ast.expr | None = None  # the value, the call, the loop's condition
    target: str = ""
    index: ast.expr | None = None  # x[index] = ...
    branches: list[tuple[ast.expr | None, list[Statement]]] = field(default_factory=list)
    body: list[Statement] = field(default_factory=list)


@dataclass
class Program:
    name: str
    body: list[Statement]


def parse(text: str) -> Program:
    """The program in ``text``, or UrScriptError naming the first line outside the
    subset."""
    lines = [(n, _code(raw)) for n, raw in enumerate(text.splitlines(), 1)]
    lines = [(n, s) for n, s in lines if s]
    name = "program"
    if lines and (m := re.fullmatch(r"(def|sec)\s+(\w+)\s*\(\s*\)\s*:", lines[0][1])):
        if lines[-1][1] != "end":
            raise UrScriptError(lines[0][0], f"{m.group(1)} {m.group(2)}(): has no end")
        name, lines = m.group(2), lines[1:-1]
    try:
        body, i, ender = _block(lines, 0, ())
    except RecursionError:
        raise UrScriptError(lines[0][0], "blocks nested deeper than the twin reads") from None
    if i < len(lines):
        raise UrScriptError(lines[i][0], f"{ender!r} without a block to end")
    return Program(name, body)


def _code(raw: str) -> str:
    """The line without its comment (a # outside a string) and surrounding space."""
    quote = None
    for i, ch in enumerate(raw):
        if ch in "\"'":
            quote = None if quote == ch else (ch if quote is None else quote)
        elif ch == "#" and quote is None:
            return raw[:i].strip()
    return raw.strip()


def _block(lines, i: int, enders: tuple[str, ...]) -> tuple[list[Statement], int, str]:
    """Statements from line i to one of ``enders`` (returned, its index)."""
    out: list[Statement] = []
    while i < len(lines):
        n, s = lines[i]
        word = re.match(r"\w+", s)
        head = word.group(0) if word else ""
        if head in enders or s in enders:
            return out, i, head or s
        if head == "end" or head in ("elif", "else"):
            return out, i, head
        if head in ("if", "while"):
            cond = _expr(s[len(head) :].rstrip(":").strip(), n) if s.endswith(":") else None
            if cond is None:
                raise UrScriptError(n, f"{head} needs a condition and a ':'")
            if head == "while":
                body, i, ender = _block(lines, i + 1, ("end",))
                _expect(lines, i, ender, "end", n, "while")
                out.append(Statement(n, "while", cond, body=body))
                i += 1
                continue
            branches = []
            body, i, ender = _block(lines, i + 1, ("elif", "else", "end"))
            branches.append((cond, body))
            while ender == "elif":
                m, s2 = lines[i]
                c2 = _expr(s2[4:].rstrip(":").strip(), m)
                body, i, ender = _block(lines, i + 1, ("elif", "else", "end"))
                branches.append((c2, body))
            if ender == "else":
                body, i, ender = _block(lines, i + 1, ("end",))
                branches.append((None, body))
            _expect(lines, i, ender, "end", n, "if")
            out.append(Statement(n, "if", branches=branches))
            i += 1
            continue
        if s == "halt":
            out.append(Statement(n, "halt"))
            i += 1
            continue
        if head in ("def", "thread", "for", "run", "kill", "return", "break", "continue"):
            raise UrScriptError(
                n, f"{head!r} is not in the URScript subset the twin runs (a single def of "
                "straight-line code, if, while and the functions of twin/rtde/urscript.py)"
            )  # fmt: skip
        out.append(_simple(n, s))
        i += 1
    if enders:
        raise UrScriptError(lines[-1][0] if lines else 0, f"a block is not closed by {enders[-1]}")
    return out, i, ""


def _expect(lines, i: int, ender: str, want: str, n: int, what: str) -> None:
    if ender != want or i >= len(lines):
        raise UrScriptError(n, f"{what} is not closed by end")


def _simple(n: int, s: str) -> Statement:
    m = re.fullmatch(
        r"(?:(?:global|local)\s+)?([A-Za-z_]\w*)\s*(?:\[([^\]]+)\])?\s*=(?!=)\s*(.+)", s
    )
    if m:
        value = _expr(m.group(3), n)
        index = None if m.group(2) is None else _expr(m.group(2), n)
        return Statement(n, "assign", value, target=m.group(1), index=index)
    node = _expr(s, n, acting=True)
    if not isinstance(node, ast.Call) or node.func.id == _POSE:
        raise UrScriptError(n, f"{s!r} is neither an assignment nor a call")
    return Statement(n, "call", node)


MAX_EXPRESSION = 2000  # characters of one expression: a longer one is refused


def _poses_as_calls(text: str) -> str:
    """``p[...]`` -> ``__pose__([...])`` outside strings."""
    out, opened, depth, quote, i = [], [], 0, None, 0
    while i < len(text):
        ch = text[i]
        if quote is not None:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif (
            ch == "p"
            and text[i + 1 : i + 2] == "["
            and not (i and re.match(r"[\w\]]", text[i - 1]))
        ):
            out.append(f"{_POSE}([")
            opened.append(depth)
            depth += 1
            i += 2
            continue
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
            if opened and opened[-1] == depth:
                opened.pop()
                out.append("])")
                i += 1
                continue
        out.append(ch)
        i += 1
    return "".join(out)


def _expr(text: str, n: int, acting: bool = False) -> ast.expr:
    """URScript expression -> a checked Python expression tree (poses made calls);
    ``acting``: its root may be a call of a function that acts (a statement's)."""
    if len(text) > MAX_EXPRESSION:
        raise UrScriptError(
            n, f"an expression of {len(text)} characters is over the {MAX_EXPRESSION} read"
        )
    try:
        tree = ast.parse(_poses_as_calls(text).strip(), mode="eval")
    except (SyntaxError, ValueError, RecursionError, MemoryError):
        raise UrScriptError(n, f"cannot read {text!r}") from None
    for node in ast.walk(tree):
        if not isinstance(node, _NODES):
            raise UrScriptError(n, f"{text!r}: {type(node).__name__} is not in the subset")
        if isinstance(node, ast.Constant) and type(node.value) not in (int, float, str, bool):
            raise UrScriptError(n, f"{text!r}: {node.value!r} is not a URScript value")
        if isinstance(node, ast.Call):
            name = node.func.id if isinstance(node.func, ast.Name) else ""
            if name != _POSE and name not in FUNCTIONS:
                raise UrScriptError(
                    n, f"{name or ast.unparse(node.func)}() is not a function the twin runs"
                )
            if (
                name != _POSE
                and FUNCTIONS[name][0] != "pure"
                and not (acting and node is tree.body)
            ):
                raise UrScriptError(n, f"{name}() acts: call it as a statement")
    return tree.body


class Interpreter:
    """Runs a ``Program`` against a ``robot`` (the control script: ``call(name, args)``
    for what acts, ``ask(name, args)`` for what computes, ``motion_done()``, ``now()``);
    ``cycles()`` advances it by one controller cycle per step."""

    def __init__(self, program: Program, robot) -> None:
        self.program, self.robot = program, robot
        self.env: dict = {"True": True, "False": False}

    def cycles(self) -> Iterator[None]:
        yield from self._run(self.program.body)

    def _run(self, body: list[Statement]) -> Generator[None, None, bool]:
        """Run ``body``; True when it ran into ``halt`` (the program ends there)."""
        for st in body:
            if st.kind == "assign":
                self._assign(st)
            elif st.kind == "halt":
                return True
            elif st.kind == "call":
                yield from self._call(st)
            elif st.kind == "while":
                while self._truth(st.expr, st.line):
                    if (yield from self._run(st.body)):
                        return True
                    yield
            else:
                for cond, branch in st.branches:
                    if cond is None or self._truth(cond, st.line):
                        if (yield from self._run(branch)):
                            return True
                        break
        return False

    def _assign(self, st: Statement) -> None:
        value = self._eval(st.expr, st.line)
        if st.index is None:
            self.env[st.target] = value
            return
        seq = self._eval(ast.Name(st.target), st.line)
        k = self._eval(st.index, st.line)
        if not (isinstance(seq, list | tuple) and type(k) is int and 0 <= k < len(seq)):
            raise UrScriptError(st.line, f"{st.target}[{k!r}]: not an element of {seq!r}")
        items = list(seq)  # a new list: URScript's lists are values, never shared
        items[k] = value
        self.env[st.target] = Pose(items) if isinstance(seq, Pose) else items

    def _truth(self, node, line: int) -> bool:
        value = self._eval(node, line)
        if not isinstance(value, bool | int | float):
            raise UrScriptError(line, f"a condition must be a boolean, got {value!r}")
        return bool(value)

    def _call(self, st: Statement) -> Iterator[None]:
        node = st.expr
        name = node.func.id
        kind = FUNCTIONS[name][0]
        args = self._args(node, st.line)
        robot = self.robot
        if kind == "wait":
            t = args.get("t", 0.0)
            if not (is_number(t) and t >= 0):
                raise UrScriptError(st.line, f"sleep({t!r}): a time in s, >= 0")
            end = robot.now() + t
            yield
            while robot.now() < end - 1e-9:
                yield
        elif kind == "motion":
            _call_robot(robot.call, name, args, st.line)
            yield
            while not robot.motion_done():
                yield
        elif kind == "act":
            _call_robot(robot.call, name, args, st.line)
        else:
            _call_robot(robot.ask, name, args, st.line)

    def _args(self, node: ast.Call, line: int) -> dict:
        _, names, defaults = FUNCTIONS[node.func.id]
        if len(node.args) > len(names):
            raise UrScriptError(line, f"{node.func.id}() takes at most {len(names)} arguments")
        args = dict(defaults)
        for k, a in zip(names, node.args):
            args[k] = self._eval(a, line)
        for kw in node.keywords:
            if kw.arg not in names:
                raise UrScriptError(line, f"{node.func.id}() has no argument {kw.arg!r}")
            args[kw.arg] = self._eval(kw.value, line)
        missing = [k for k in names if k not in args]
        if missing:
            raise UrScriptError(line, f"{node.func.id}() needs {', '.join(missing)}")
        return args

    def _eval(self, node, line: int):
        if isinstance(node, ast.Constant):
            return node.value
        if isinstance(node, ast.List):
            return [self._eval(e, line) for e in node.elts]
        if isinstance(node, ast.Name):
            if node.id not in self.env:
                raise UrScriptError(line, f"variable {node.id!r} is not defined")
            return self.env[node.id]
        if isinstance(node, ast.UnaryOp):
            v = self._eval(node.operand, line)
            return (
                (not v)
                if isinstance(node.op, ast.Not)
                else (-v if isinstance(node.op, ast.USub) else v)
            )
        if isinstance(node, ast.BinOp):
            a, b = self._eval(node.left, line), self._eval(node.right, line)
            if not (is_number(a) and is_number(b)):
                raise UrScriptError(line, f"{ast.unparse(node)}: arithmetic is on numbers")
            if isinstance(node.op, ast.Pow) and abs(b) > 64:
                raise UrScriptError(line, f"{ast.unparse(node)}: an exponent over 64")
            try:
                return _BINARY[type(node.op)](a, b)
            except (ZeroDivisionError, OverflowError) as e:
                raise UrScriptError(line, f"{ast.unparse(node)}: {e}") from None
        if isinstance(node, ast.BoolOp):
            values = (self._eval(v, line) for v in node.values)
            return all(values) if isinstance(node.op, ast.And) else any(values)
        if isinstance(node, ast.Compare):
            left = self._eval(node.left, line)
            for op, right_node in zip(node.ops, node.comparators):
                right = self._eval(right_node, line)
                try:
                    holds = _COMPARE[type(op)](left, right)
                except TypeError:
                    raise UrScriptError(line, f"{ast.unparse(node)}: cannot compare") from None
                if not holds:
                    return False
                left = right
            return True
        if isinstance(node, ast.Subscript):
            seq, k = self._eval(node.value, line), self._eval(node.slice, line)
            if not (isinstance(seq, list | tuple) and type(k) is int and 0 <= k < len(seq)):
                raise UrScriptError(line, f"{ast.unparse(node)}: no element {k!r} of {seq!r}")
            return seq[k]
        if isinstance(node, ast.Call):  # a pose literal or a pure function
            if node.func.id == _POSE:
                value = self._eval(node.args[0], line)
                if len(value) != 6 or not all(isinstance(x, int | float) for x in value):
                    raise UrScriptError(line, f"a pose is 6 numbers, got {value!r}")
                return Pose(float(x) for x in value)
            return _call_robot(self.robot.ask, node.func.id, self._args(node, line), line)
        raise UrScriptError(line, f"{ast.unparse(node)} is not in the subset")


def _call_robot(fn, name: str, args: dict, line: int):
    try:
        return fn(name, args)
    except UrScriptError:
        raise
    except (ValueError, TypeError, IndexError, KeyError, ArithmeticError) as e:
        why = str(e) if type(e) is ValueError else f"{type(e).__name__}: {e}"
        raise UrScriptError(line, f"{name}(): {why}") from None


def pure(name: str, args: dict):
    """The functions that only compute and need nothing of the robot."""
    if name in ("d2r", "r2d"):
        x = float(args["d" if name == "d2r" else "r"])
        return math.radians(x) if name == "d2r" else math.degrees(x)
    if name in ("sqrt", "sin", "cos", "tan", "floor", "ceil"):
        return getattr(math, name)(float(args["f"]))
    if name == "atan2":
        return math.atan2(float(args["y"]), float(args["x"]))
    if name == "str_cat":
        return as_text(args["op1"]) + as_text(args["op2"])
    if name == "to_str":
        return as_text(args["val"])
    if name == "norm":
        a = args["a"]
        return math.sqrt(sum(float(x) ** 2 for x in a)) if isinstance(a, list | tuple) else abs(a)
    raise KeyError(name)


def as_text(x) -> str:
    """A value as URScript prints it (strings as they are, poses with their p)."""
    if isinstance(x, str):
        return x
    if isinstance(x, bool):
        return "True" if x else "False"
    if isinstance(x, Pose):
        return "p[" + ", ".join(f"{v:.6g}" for v in x) + "]"
    if isinstance(x, list | tuple):
        return "[" + ", ".join(as_text(v) for v in x) + "]"
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def is_number(x) -> bool:
    """A URScript number: an int or a float (a boolean is not one)."""
    return type(x) in (int, float)
