"""forceMode's three frame types, servoC and a payload set by the program, driven offline
through the control script's registers as ur_rtde writes them (no sockets), judged on
the twin's own TCP and dynamics."""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest
from twin_support import OfflineControl

from twin_cosim.twin.rtde.control import CMD_FORCE_MODE, CMD_SERVOC, CMD_SET_PAYLOAD

Q0 = [0.3, -1.2, 1.4, -1.5, -1.5, 0.2]
LIMITS = [0.1, 0.1, 0.1, 0.5, 0.5, 0.5]  # m/s, rad/s: the compliant axes' speed limits


def _force(arm: OfflineControl, frame, axis: int, kind: int, steps: int) -> np.ndarray:
    """forceMode re-sent every period (as ur_rtde's example does), a 10 N push along the
    frame's ``axis``: the TCP's positions after each step."""
    wrench = np.zeros(6)
    wrench[axis] = 10.0
    seen = []
    for _ in range(steps):
        arm.command(CMD_FORCE_MODE, [*frame, *wrench, *LIMITS])
        arm.s["input_int_register_1"] = kind
        for i in range(6):
            arm.s[f"input_int_register_{2 + i}"] = int(i == axis)
        seen += [p for p, _ in arm.run(1)]
    return np.array(seen)


def _direction(points: np.ndarray) -> np.ndarray:
    d = points[-1] - points[0]
    return d / np.linalg.norm(d)


def test_type_1_pushes_towards_the_frames_origin_type_2_along_its_axis():
    """Type 1 turns the frame's y axis to point from the TCP to the frame's origin: a push
    along y moves the TCP straight at the origin, at the axis' speed limit; type 2 moves
    it along the frame's own y (here the base's)."""
    arm = OfflineControl(Q0)
    p0 = np.array(arm.s["actual_TCP_pose"][:3])
    origin = p0 + np.array([0.3, 0.0, 0.0])
    frame = [*origin, 0.0, 0.0, 0.0]
    towards = _force(arm, frame, 1, 1, 500)  # 1 s
    # after 0.1 s of acceleration (FORCE_ACC 1 m/s^2 to 0.1 m/s): straight at the origin
    assert _direction(towards[100:]) @ np.array([1.0, 0.0, 0.0]) > 0.9999
    speed = np.linalg.norm(towards[-1] - towards[-51]) / 0.1
    assert abs(speed - 0.1) < 1e-3
    arm2 = OfflineControl(Q0)
    along = _force(arm2, frame, 1, 2, 300)
    assert _direction(along[100:]) @ np.array([0.0, 1.0, 0.0]) > 0.9999


def test_type_3_turns_the_frames_x_axis_to_the_tcps_velocity():
    """Moving along the base's y (type 2), then a push along x with type 3: x is the TCP's
    velocity projected on the frame's x-y plane, so the TCP goes on along y; type 2's
    x would have turned it to the base's x."""
    arm = OfflineControl(Q0)
    frame = [0.0] * 6
    _force(arm, frame, 1, 2, 200)
    on = _force(arm, frame, 0, 3, 300)
    assert _direction(on) @ np.array([0.0, 1.0, 0.0]) > 0.999
    assert abs(np.linalg.norm(on[-1] - on[-51]) / 0.1 - 0.1) < 2e-3


def test_an_unknown_force_mode_type_stops_the_program_naming_it():
    arm = OfflineControl(Q0)
    _force(arm, [0.0] * 6, 2, 4, 2)
    assert not arm.cs.running
    assert "forceMode type 4: UR's force_mode takes type 1, 2 or 3" in arm.out.getvalue()


def _servo_c(arm: OfflineControl, pose, speed=0.25, acc=1.2, blend=0.0) -> None:
    arm.command(CMD_SERVOC, [*pose, speed, acc, blend])


def test_servo_c_goes_straight_at_tool_speed_and_rests_on_its_target():
    arm = OfflineControl(Q0)
    start = np.array(arm.s["actual_TCP_pose"])
    goal = start + np.array([0.0, 0.1, -0.05, 0.0, 0.0, 0.0])
    _servo_c(arm, goal)
    points = np.array([p for p, _ in arm.run(600)])  # 1.2 s
    line = (goal - start)[:3]
    d = np.linalg.norm(line)
    u = line / d
    off = points - start[:3]
    # on the straight line to 0.1 mm, at the tool speed asked, then at rest on the goal
    assert np.abs(off - np.outer(off @ u, u)).max() < 1e-4
    speed = np.linalg.norm(np.diff(points, axis=0), axis=1) / 0.002
    assert abs(speed.max() - 0.25) < 2.5e-3
    assert np.linalg.norm(points[-1] - goal[:3]) < 2e-5
    # the trapezoid's time: d / v + v / a, within 20 ms (the hold's lag)
    arrived = np.argmax(np.linalg.norm(points - goal[:3], axis=1) < 1e-4) * 0.002
    assert abs(arrived - (d / 0.25 + 0.25 / 1.2)) < 0.02


def test_servo_c_turns_to_a_new_target_without_stopping():
    arm = OfflineControl(Q0)
    start = np.array(arm.s["actual_TCP_pose"])
    first = start + np.array([0.0, 0.1, 0.0, 0.0, 0.0, 0.0])
    second = first + np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    _servo_c(arm, first)
    before = np.array([p for p, _ in arm.run(200)])  # 0.4 s: at speed, not yet there
    _servo_c(arm, second)
    after = np.array([p for p, _ in arm.run(700)])
    speed = np.linalg.norm(np.diff(np.vstack([before, after]), axis=0), axis=1) / 0.002
    assert speed[150:300].min() > 0.1  # it turned, it did not stop
    assert np.linalg.norm(after[-1] - second[:3]) < 2e-5
    assert "not emulated" not in arm.out.getvalue()


def test_a_payload_on_a_plant_that_cannot_change_stops_the_program_naming_it():
    """Exudyn's multibody system is assembled once: setPayload there is refused by name,
    with what would do it; the Pinocchio plant takes it."""
    arm = OfflineControl(Q0, plant="exudyn")
    arm.command(CMD_SET_PAYLOAD, [2.0, 0.0, 0.0, 0.05])
    arm.run(2)
    assert not arm.cs.running
    assert (
        "setPayload: the exudyn plant's dynamics are fixed when it is instantiated; serve "
        "with --plant pinocchio" in arm.out.getvalue()
    )
    arm = OfflineControl(Q0)
    arm.command(CMD_SET_PAYLOAD, [2.0, 0.0, 0.0, 0.05])
    arm.run(2)
    assert arm.cs.running and arm.plant.model.inertias[6].mass > 2.0
    assert arm.s["payload"] == 2.0 and arm.s["payload_cog"] == (0.0, 0.0, 0.05)


def _urscript(arm: OfflineControl, text: str, steps: int) -> list:
    from twin_cosim.twin.rtde.urscript import parse

    arm.cs.run_urscript(parse(text))
    return arm.run(steps)


def test_a_urscript_program_moves_writes_and_ends_on_the_twins_clock():
    """The subset: variables, a pose from the arm's own, movel / movej with keywords, a
    while loop, I/O and registers; it runs cycle by cycle and ends the program."""
    arm = OfflineControl(Q0)
    start = np.array(arm.s["actual_TCP_pose"])
    text = """def my_moves():
      write_output_integer_register(0, 1)  # as ur_rtde's sendCustomScriptFunction wraps
      home = get_actual_joint_positions()
      up = pose_trans(get_actual_tcp_pose(), p[0, 0, -0.05, 0, 0, 0])
      movel(up, a=1.2, v=0.25)
      i = 0
      while i < 3:
        set_standard_digital_out(i, True)
        i = i + 1
      end
      sleep(0.1)
      if get_standard_digital_out(2) and not get_standard_digital_out(3):
        set_standard_analog_out(0, 0.5)
      else:
        textmsg("unexpected")
      end
      movej(home, a=1.4, v=1.05)
      write_output_integer_register(0, 2)
    end
    """
    seen = _urscript(arm, text, 1500)
    tool_z = pin.exp3(start[3:]) @ np.array([0.0, 0.0, 1.0])
    low = min(seen, key=lambda p: float(p[0] @ tool_z))[0]
    # 5 cm back along the tool's z (pose_trans in the tool frame), then home again
    assert float((low - start[:3]) @ tool_z) == pytest.approx(-0.05, abs=1e-4)
    np.testing.assert_allclose(arm.s["actual_TCP_pose"], start, atol=1e-5)
    assert arm.s["output_int_register_0"] == 2 and arm.s["actual_digital_output_bits"] == 0b111
    assert arm.s["standard_analog_output0"] == pytest.approx(0.004 + 0.016 * 0.5)
    assert not arm.cs.running and "unexpected" not in arm.out.getvalue()
    assert "URScript program 'my_moves' ended" in arm.out.getvalue()


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("def f():\n  socket_open(\"127.0.0.1\", 63352)\nend\n",
         "line 2: socket_open() is not a function the twin runs"),
        ("def f():\n  thread t():\n  end\nend\n", "line 2: 'thread' is not in the URScript subset"),
        ("def f():\n  movel(p[0, 0, 0.1, 0, 0], a=1)\n", "line 1: def f(): has no end"),
        ("def f():\n  x = [1, 2\nend\n", "line 2: cannot read '[1, 2'"),
        ("def f():\n  if x > 1\n  end\nend\n", "line 2: if needs a condition and a ':'"),
    ],
)  # fmt: skip
def test_a_program_outside_the_subset_is_refused_before_it_runs(text, said):
    from twin_cosim.twin.rtde.urscript import UrScriptError, parse

    with pytest.raises(UrScriptError, match=re.escape(said)):
        parse(text)


def test_a_secondary_program_and_bare_statements_parse_as_programs():
    from twin_cosim.twin.rtde.urscript import parse

    sec = parse("sec signal():\n  set_standard_digital_out(1, True)  # a comment\nend\n")
    assert sec.name == "signal" and len(sec.body) == 1 and sec.body[0].kind == "call"
    bare = parse('x = 2 * d2r(45)\ntextmsg("x = ", x)\n')
    assert bare.name == "program" and [s.kind for s in bare.body] == ["assign", "call"]


def test_an_element_is_assigned_and_lists_are_values():
    """q[0] = q[0] + 0.1, as scripts move one joint; b = a copies, as URScript's lists."""
    arm = OfflineControl(Q0)
    text = (
        "def f():\n  q = get_actual_joint_positions()\n  home = q\n  q[0] = q[0] + 0.1\n"
        "  movej(q)\n  up = get_actual_tcp_pose()\n  up[2] = up[2] + 0.01\n  movel(up)\n"
        "  write_output_float_register(0, home[0])\nend\n"
    )
    _urscript(arm, text, 1500)
    assert "ended" in arm.out.getvalue(), arm.out.getvalue()
    assert arm.q[0] == pytest.approx(Q0[0] + 0.1, abs=1e-4)
    assert arm.s["output_double_register_0"] == pytest.approx(Q0[0], abs=1e-9)


def test_halt_ends_the_program_and_text_is_built_as_urscript_prints_it():
    arm = OfflineControl(Q0)
    text = (
        'def f():\n  n = 3\n  textmsg(str_cat("n = ", n), str_cat(" at ", p[0.1, 0, 0, 0, 0, 0]))\n'
        "  while True:\n    if n > 2:\n      halt\n    end\n  end\n"
        "  set_standard_digital_out(0, True)\nend\n"
    )
    _urscript(arm, text, 5)
    out = arm.out.getvalue()
    assert "textmsg: n = 3 at p[0.1, 0, 0, 0, 0, 0]" in out and "'f' ended" in out
    assert arm.s["actual_digital_output_bits"] == 0  # after the halt: not run


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("def f():\n  if movej([0, 0, 0, 0, 0, 0]):\n  end\nend\n", "line 2: movej() acts"),
        ("def f():\n  x = movej([0, 0, 0, 0, 0, 0])\nend\n",
         "line 2: movej() acts: call it as a statement"),
        ("def f():\n  p[0, 0, 0, 0, 0, 0]\nend\n", "line 2: 'p[0, 0, 0, 0, 0, 0]' is neither"),
        ("def f():\n  x = None\nend\n", "line 2: 'None': None is not a URScript value"),
        ("def f():\n  x = 1" + " + 1" * 3000 + "\nend\n", "line 2: an expression of"),
        ("def f():\n" + "  if True:\n" * 3000 + "  end\n" * 3000 + "end\n",
         "line 2: blocks nested deeper than the twin reads"),
    ],
)  # fmt: skip
def test_what_the_parser_can_see_is_refused_before_the_program_runs(text, said):
    from twin_cosim.twin.rtde.urscript import UrScriptError, parse

    with pytest.raises(UrScriptError, match=re.escape(said)):
        parse(text)


@pytest.mark.parametrize(
    ("line", "said"),
    [
        ("x = [1, 2] + [3]", "arithmetic is on numbers"),
        ("x = [1, 2][-1]", "no element -1"),
        ("x = 2 ** 100", "an exponent over 64"),
        ("x = 1 < \"a\"", "cannot compare"),
        ("stopj(-1)", "stopj(): a deceleration > 0"),
        ("stopj(True)", "stopj(): a deceleration > 0, got True"),  # a boolean is no number
        ("write_output_integer_register(100, 1)", "an integer 0-47, got 100"),
        ("sleep(\"x\")", "sleep('x'): a time in s"),
        ("movel(p[0.0, 0.0, 0.0, 0, 0, 0], a=1.2, v=0.25, r=0.01)",
         "URScript line 2: movel(): a blend radius r or a time t is not run"),
        ("y = x + 1", "URScript line 2: variable 'x' is not defined"),
        ("popup(\"go on?\", blocking=True)",
         "line 2: popup(): blocking=True waits for an operator"),
        ("x = sqrt(-1)", "URScript line 2: sqrt(): math domain error"),
        ("x = pose_trans(p[0, 0, 0, 0, 0, 0], 3)", "URScript line 2: pose_trans(): TypeError"),
    ],
)  # fmt: skip
def test_what_only_running_shows_stops_the_program_at_its_line(line, said):
    arm = OfflineControl(Q0)
    _urscript(arm, f"def f():\n  {line}\nend\n", 3)
    assert not arm.cs.running
    out = arm.out.getvalue()
    assert "URScript line 2: " in out and said in out, out


def test_an_element_is_written_at_an_integer_index_as_it_is_read():
    """x[True] = ... is refused as reading x[True] is: a boolean is not an index."""
    arm = OfflineControl(Q0)
    _urscript(arm, "def f():\n  x = [1, 2]\n  x[True] = 3\nend\n", 3)
    assert not arm.cs.running
    assert "URScript line 3: x[True]: not an element of [1, 2]" in arm.out.getvalue()


def test_pose_functions_take_their_arguments_by_name_and_add_as_ur_does():
    """pose_trans(p_from_to=b, p_from=a) is a * b; pose_add's rotation is R1 R2; a
    string holding p[ is a string."""
    arm = OfflineControl(Q0)
    text = (
        "def f():\n  a = p[0.1, 0, 0, 0, 0, 1.5707963267948966]\n  b = p[0.1, 0, 0, 1.0, 0, 0]\n"
        "  t = pose_trans(p_from_to=b, p_from=a)\n  s = pose_add(a, b)\n"
        '  textmsg("at p[0]: ", t)\n'
        "  write_output_float_register(0, t[1])\n  write_output_float_register(1, s[3])\nend\n"
    )
    _urscript(arm, text, 3)
    a = pin.SE3(pin.exp3(np.array([0, 0, np.pi / 2])), np.array([0.1, 0, 0]))
    b = pin.SE3(pin.exp3(np.array([1.0, 0, 0])), np.array([0.1, 0, 0]))
    assert arm.s["output_double_register_0"] == pytest.approx((a * b).translation[1], abs=1e-12)
    rot = pin.log3(a.rotation @ b.rotation)
    assert arm.s["output_double_register_1"] == pytest.approx(rot[0], abs=1e-12)
    assert "textmsg: at p[0]: p[0.1, 0.1, 0" in arm.out.getvalue()
