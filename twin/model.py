"""The UR10e model description: a parameterised URDF generated in code, loaded in Pinocchio.

``Ur10eDescription`` (immutable) says what the robot is: Universal Robots' published
parameters plus a payload. ``RobotModel`` is what every plant and the controller use: the
Pinocchio model built from that URDF, the ``tool0`` frame, the limits. The world frame is
UR's ``base`` frame (DH frame 0), the frame the robot reports its TCP pose in.

Each URDF link frame sits on its joint axis: link i's frame is DH frame i-1 turned by
q_i, so joint i+1's origin is Tz(d_i) Tx(a_i) Rx(alpha_i). Published centres of mass and
inertias (given in DH frame i) are moved into the link frame by that same transform.

Calibrated kinematics (``DhDeltas``): small corrections to the published DH table, in the
shape of Universal Robots' factory calibration (the controller keeps it in
``/root/.urcontrol/calibration.conf``, section ``[mounting]``: ``delta_theta``,
``delta_a``, ``delta_d``, ``delta_alpha``; the primary interface's KinematicsInfo
package sends the DH with them added, which is what ``ur_calibration`` reads), plus
Hayati's tilt: row i becomes
Rz(q_i + dtheta_i) Tz(d_i + dd_i) Tx(a_i + da_i) Rx(alpha_i + dalpha_i) Ry(beta_i).

Ry(beta_i) is Hayati and Mirmirani's (1985) modification for nearly parallel axes,
Rz(theta) Tx(a) Rx(alpha) Ry(beta) (as in Mooring, Roth and Driels, *Fundamentals of
Manipulator Calibration*, 1991), here with the row's d kept: the row's last turn, about
its y axis after Rx (DH frame i's y axis, which the turn leaves as it is). Standard DH
is not continuous at parallel axes: joint i+1's axis tilted by beta about that y axis (in
the plane of axis i and the common normal) meets axis i about a_i / beta away, where DH's
common normal jumps to; so the UR's parallel joints 2-4 need it (a real UR10e's
sub-milliradian tilts there are d2 = 439 m, d3 = -446 m in its plain DH). Where a row's
axes are perpendicular and meet (alpha = +-pi/2, a = 0: rows 1, 4, 5 of a UR) that y
axis is joint i's own axis, and beta is a zero offset as dtheta_i is; after the last
joint (row 6) it is a flange transform.

In the URDF, Rz(dtheta_i) is a fixed turn at the end of joint i's origin (before the
joint: the joint's zero offset), so link i's frame is DH frame i-1 turned by
q_i + dtheta_i, and joint i+1's origin is the corrected Tz Tx Rx Ry. The link is the
body: its inertia is attached, as published, to DH frame i of the corrected geometry, so
a delta that moves or turns that frame moves the link's centre of mass and turns its
inertia with it (a zero offset turns the whole link; a longer a_i carries the CoM along
with the far joint). The shifts are the size of the deltas (sub-millimetre), far below
the published CoMs' own uncertainty.

The deltas are bounded (``DhDeltas.MAX_LENGTH``, ``MAX_ANGLE``): this model is the
published arm corrected by small amounts. A real UR controller's deltas need not be small:
on the parallel joints 2-4 a fraction of a milliradian of axis tilt moves the DH common
normal hundreds of metres (ur_calibration's documentation shows a real UR10e with
d2 = 439 m, d3 = -446 m, theta2 = 1.60 rad); those files are not loaded as they are. The
same arm is small deltas with beta (beta2 = 1.393 mrad, beta3 = -0.580 mrad, fitted
from its poses by ``validation.kinematics_fit``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import pinocchio as pin

from twin_cosim.twin import ur10e_params as ur

TOOL_FRAME = "tool0"


@dataclass(frozen=True)
class DhDeltas:
    """Corrections to the published DH table per joint (index 0 = DH row 1), in m and
    rad: row i is Rz(q_i + theta[i]) Tz(D_i + d[i]) Tx(A_i + a[i]) Rx(ALPHA_i + alpha[i])
    Ry(beta[i]), D, A, ALPHA the published ``ur10e_params``; ``beta`` is Hayati's tilt
    for parallel axes (see the module's docstring; the published table has none). Zeros
    (the default): the published arm."""

    a: tuple[float, ...] = (0.0,) * 6
    d: tuple[float, ...] = (0.0,) * 6
    alpha: tuple[float, ...] = (0.0,) * 6
    theta: tuple[float, ...] = (0.0,) * 6
    beta: tuple[float, ...] = (0.0,) * 6

    # Factory calibrations move a UR's frames by tenths of a millimetre and milliradians;
    # beyond these the numbers are not a correction of this arm (or not in m and rad).
    MAX_LENGTH: ClassVar[float] = 0.05  # m
    MAX_ANGLE: ClassVar[float] = 0.1  # rad
    NAMES: ClassVar[tuple[str, ...]] = ("a", "d", "alpha", "theta", "beta")  # the fields

    def __post_init__(self) -> None:
        for name in self.NAMES:
            values = getattr(self, name)
            limit, unit = (self.MAX_LENGTH, "m") if name in ("a", "d") else (self.MAX_ANGLE, "rad")
            try:
                values = tuple(float(x) for x in values)
            except (TypeError, ValueError):
                raise ValueError(f"dh_deltas.{name} must be 6 numbers, got {values!r}") from None
            if len(values) != 6 or not all(math.isfinite(x) for x in values):
                raise ValueError(f"dh_deltas.{name} must be 6 finite numbers, got {values}")
            worst = max(abs(x) for x in values)
            if worst > limit:
                raise ValueError(
                    f"dh_deltas.{name} must be small corrections (|delta| <= {limit:g} {unit}), "
                    f"got {worst:g} {unit}"
                )
            object.__setattr__(self, name, values)  # tuples of floats: hashable, immutable


@dataclass(frozen=True)
class Ur10eDescription:
    """What the robot is. Payload on the flange: mass [kg], CoM in tool0 [m], inertia
    about the CoM in tool0 orientation [kg m^2] (zeros: a point mass).

    ``armature``: reflected rotor inertia per joint [kg m^2], added to the diagonal of
    M(q). Universal Robots publish none; without it the wrist_3 link's 3.4e-4 kg m^2 makes
    any joint damping above ~0.3 N m s/rad unstable at a 2 ms control period, which the
    real robot's geared joints are not. The default 0.1 kg m^2 per joint is MuJoCo
    Menagerie's UR10e model's value, an estimate to be calibrated on logs (validation).

    ``dh_deltas``: the robot's calibrated kinematics as corrections to the published DH
    table (``DhDeltas``; zeros: the published arm, bit for bit).
    """

    payload_mass: float = 0.0
    payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    payload_inertia: tuple[float, float, float, float, float, float] = (0.0,) * 6
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    armature: tuple[float, ...] = (0.1,) * 6
    dh_deltas: DhDeltas = DhDeltas()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.payload_mass) and self.payload_mass >= 0.0):
            raise ValueError(f"payload mass must be finite and >= 0 kg, got {self.payload_mass}")
        if len(self.payload_com) != 3 or not all(map(math.isfinite, self.payload_com)):
            raise ValueError(
                f"payload CoM must be 3 finite numbers in metres, got {self.payload_com}"
            )
        if len(self.armature) != 6 or not all(math.isfinite(a) and a >= 0 for a in self.armature):
            raise ValueError(f"armature must be 6 numbers >= 0 kg m^2, got {self.armature}")
        if not isinstance(self.dh_deltas, DhDeltas):
            raise ValueError(
                f"dh_deltas must be a DhDeltas(a, d, alpha, theta, beta), got "
                f"{type(self.dh_deltas)}"
            )

    def urdf(self) -> str:
        """The URDF text of this robot."""
        return _urdf(self)

    def build(self) -> RobotModel:
        """Load the URDF in Pinocchio."""
        return RobotModel(self)


def _fmt(x: float) -> str:
    return repr(float(x))


def _joint_origin(i: int, deltas: DhDeltas = DhDeltas()) -> pin.SE3:
    """Fixed part of DH transform i: Tz(d) Tx(a) Rx(alpha) Ry(beta), corrected by
    ``deltas``."""
    # Adding 0.0 leaves every number as it was, and a zero beta is no product at all: the
    # published arm is unchanged bit for bit.
    alpha = ur.DH_ALPHA[i] + deltas.alpha[i]
    a, d = ur.DH_A[i] + deltas.a[i], ur.DH_D[i] + deltas.d[i]
    rotation = pin.utils.rotate("x", alpha)
    if deltas.beta[i] != 0.0:
        rotation = rotation @ pin.utils.rotate("y", deltas.beta[i])
    return pin.SE3(rotation, np.array([a, 0.0, d]))


def _joint_placement(i: int, deltas: DhDeltas) -> pin.SE3:
    """Joint i's origin in its parent link: the fixed part of DH row i-1 (the base frame
    for i = 0), then the joint's zero offset Rz(dtheta_i), which commutes with the joint's
    own turn about the same z axis."""
    origin = pin.SE3.Identity() if i == 0 else _joint_origin(i - 1, deltas)
    if deltas.theta[i] == 0.0:
        return origin
    return origin * pin.SE3(pin.utils.rotate("z", deltas.theta[i]), np.zeros(3))


def _inertia_matrix(c: tuple[float, ...]) -> np.ndarray:
    ixx, ixy, ixz, iyy, iyz, izz = c
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _inertial_xml(y: pin.Inertia) -> str:
    i = y.inertia
    c = y.lever
    return (
        f'    <inertial><origin xyz="{_fmt(c[0])} {_fmt(c[1])} {_fmt(c[2])}" rpy="0 0 0"/>'
        f'<mass value="{_fmt(y.mass)}"/>'
        f'<inertia ixx="{_fmt(i[0, 0])}" ixy="{_fmt(i[0, 1])}" ixz="{_fmt(i[0, 2])}" '
        f'iyy="{_fmt(i[1, 1])}" iyz="{_fmt(i[1, 2])}" izz="{_fmt(i[2, 2])}"/></inertial>\n'
    )


def _urdf(desc: Ur10eDescription) -> str:
    parts = ['<?xml version="1.0"?>\n<robot name="ur10e">\n', '  <link name="base"/>\n']
    parent = "base"
    deltas = desc.dh_deltas
    for i, (jname, lname) in enumerate(zip(ur.JOINT_NAMES, ur.LINK_NAMES)):
        origin = _joint_placement(i, deltas)
        rpy = pin.rpy.matrixToRpy(origin.rotation)
        t = origin.translation
        # Inertia published in DH frame i = link frame * Tz Tx Rx of DH row i (corrected:
        # the body goes where its calibrated frame is).
        y_dh = pin.Inertia(ur.MASSES[i], np.array(ur.COM_DH[i]), _inertia_matrix(ur.INERTIA_DH[i]))
        y_link = _joint_origin(i, deltas).act(y_dh)
        parts.append(f'  <link name="{lname}">\n{_inertial_xml(y_link)}  </link>\n')
        parts.append(
            f'  <joint name="{jname}" type="revolute">'
            f'<parent link="{parent}"/><child link="{lname}"/>'
            f'<origin xyz="{_fmt(t[0])} {_fmt(t[1])} {_fmt(t[2])}" '
            f'rpy="{_fmt(rpy[0])} {_fmt(rpy[1])} {_fmt(rpy[2])}"/>'
            f'<axis xyz="0 0 1"/>'
            f'<limit lower="{_fmt(-ur.POSITION_LIMIT[i])}" upper="{_fmt(ur.POSITION_LIMIT[i])}" '
            f'effort="{_fmt(ur.TORQUE_LIMIT[i])}" velocity="{_fmt(ur.VELOCITY_LIMIT[i])}"/>'
            f"</joint>\n"
        )
        parent = lname
    # tool0 is DH frame 6: the flange.
    tool = _joint_origin(5, deltas)
    rpy = pin.rpy.matrixToRpy(tool.rotation)
    t = tool.translation
    parts.append(f'  <link name="{TOOL_FRAME}"/>\n')
    parts.append(
        f'  <joint name="wrist_3-{TOOL_FRAME}" type="fixed"><parent link="{parent}"/>'
        f'<child link="{TOOL_FRAME}"/><origin xyz="{_fmt(t[0])} {_fmt(t[1])} {_fmt(t[2])}" '
        f'rpy="{_fmt(rpy[0])} {_fmt(rpy[1])} {_fmt(rpy[2])}"/></joint>\n'
    )
    if desc.payload_mass > 0.0:
        y = pin.Inertia(
            desc.payload_mass, np.array(desc.payload_com), _inertia_matrix(desc.payload_inertia)
        )
        parts.append(f'  <link name="payload">\n{_inertial_xml(y)}  </link>\n')
        parts.append(
            f'  <joint name="{TOOL_FRAME}-payload" type="fixed"><parent link="{TOOL_FRAME}"/>'
            '<child link="payload"/><origin xyz="0 0 0" rpy="0 0 0"/></joint>\n'
        )
    parts.append("</robot>\n")
    return "".join(parts)


@dataclass
class RobotModel:
    """The Pinocchio model of one description, and its limits. Treat as immutable."""

    description: Ur10eDescription
    model: pin.Model = field(init=False)
    tool_id: int = field(init=False)

    def __post_init__(self) -> None:
        self.model = pin.buildModelFromXML(self.description.urdf())
        self.model.gravity.linear = np.array(self.description.gravity, dtype=float)
        self.model.armature = np.array(self.description.armature, dtype=float)
        self.tool_id = self.model.getFrameId(TOOL_FRAME)

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def joint_names(self) -> list[str]:
        return list(self.model.names[1:])

    @property
    def q_min(self) -> np.ndarray:
        return self.model.lowerPositionLimit.copy()

    @property
    def q_max(self) -> np.ndarray:
        return self.model.upperPositionLimit.copy()

    @property
    def v_max(self) -> np.ndarray:
        return self.model.velocityLimit.copy()

    @property
    def tau_max(self) -> np.ndarray:
        return self.model.effortLimit.copy()

    def create_data(self) -> pin.Data:
        return self.model.createData()

    def tool_pose(self, q: np.ndarray, data: pin.Data | None = None) -> pin.SE3:
        """Pose of tool0 in the base frame."""
        data = data if data is not None else self.model.createData()
        pin.framesForwardKinematics(self.model, data, q)
        return data.oMf[self.tool_id].copy()

    def kinematic_tree(self) -> list[dict]:
        """Per joint: placement in the parent joint frame (4x4) and the body inertia in
        the joint frame (mass, CoM, 3x3 about the CoM). What the FMU and Exudyn plants are
        generated from, so that every plant has the numbers of this model. ``armature``
        (reflected rotor inertia, added to M's diagonal) is part of each row."""
        rows = []
        for j in range(1, self.model.njoints):
            y = self.model.inertias[j]
            rows.append(
                {
                    "name": self.model.names[j],
                    "placement": self.model.jointPlacements[j].homogeneous.copy(),
                    "mass": float(y.mass),
                    "com": y.lever.copy(),
                    "inertia": y.inertia.copy(),
                    "armature": float(self.model.armature[j - 1]),
                }
            )
        return rows

    def tool_placement(self) -> np.ndarray:
        """tool0 in the last joint's frame (4x4)."""
        return self.model.frames[self.tool_id].placement.homogeneous.copy()


def dh_forward_kinematics(q: np.ndarray, deltas: DhDeltas | None = None) -> np.ndarray:
    """UR's standard-DH closed form: tool0 in base (4x4). Independent of Pinocchio.
    ``deltas``: the calibrated table, theta_i = q_i + dtheta_i, d_i + dd_i, ..., each row
    then turned by Ry(beta_i)."""
    dl = deltas if deltas is not None else DhDeltas()
    t = np.eye(4)
    for i in range(6):
        theta = q[i] + dl.theta[i]
        ct, st = math.cos(theta), math.sin(theta)
        alpha = ur.DH_ALPHA[i] + dl.alpha[i]
        ca, sa = math.cos(alpha), math.sin(alpha)
        a, d = ur.DH_A[i] + dl.a[i], ur.DH_D[i] + dl.d[i]
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        if dl.beta[i] != 0.0:
            cb, sb = math.cos(dl.beta[i]), math.sin(dl.beta[i])
            t = t @ np.array(
                [[cb, 0.0, sb, 0.0], [0.0, 1.0, 0.0, 0.0], [-sb, 0.0, cb, 0.0], [0, 0, 0, 1.0]]
            )
    return t
