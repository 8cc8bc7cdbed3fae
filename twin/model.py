"""The UR10e model description: a parameterised URDF generated in code, loaded in Pinocchio.

``Ur10eDescription`` (immutable) says what the robot is: Universal Robots' published
parameters plus a payload. ``RobotModel`` is what every plant and the controller use: the
Pinocchio model built from that URDF, the ``tool0`` frame, the limits. The world frame is
UR's ``base`` frame (DH frame 0), the frame the robot reports its TCP pose in.

Each URDF link frame sits on its joint axis: link i's frame is DH frame i-1 turned by
q_i, so joint i+1's origin is Tz(d_i) Tx(a_i) Rx(alpha_i). Published centres of mass and
inertias (given in DH frame i) are moved into the link frame by that same transform.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from twin import ur10e_params as ur

TOOL_FRAME = "tool0"


@dataclass(frozen=True)
class Ur10eDescription:
    """What the robot is. Payload on the flange: mass [kg], CoM in tool0 [m], inertia
    about the CoM in tool0 orientation [kg m^2] (zeros: a point mass).

    ``armature``: reflected rotor inertia per joint [kg m^2], added to the diagonal of
    M(q). Universal Robots publish none; without it the wrist_3 link's 3.4e-4 kg m^2 makes
    any joint damping above ~0.3 N m s/rad unstable at a 2 ms control period, which the
    real robot's geared joints are not. The default 0.1 kg m^2 per joint is MuJoCo
    Menagerie's UR10e model's value, an estimate to be calibrated on logs (validation).
    """

    payload_mass: float = 0.0
    payload_com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    payload_inertia: tuple[float, float, float, float, float, float] = (0.0,) * 6
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    armature: tuple[float, ...] = (0.1,) * 6

    def __post_init__(self) -> None:
        if not (math.isfinite(self.payload_mass) and self.payload_mass >= 0.0):
            raise ValueError(f"payload mass must be finite and >= 0 kg, got {self.payload_mass}")
        if len(self.payload_com) != 3 or not all(map(math.isfinite, self.payload_com)):
            raise ValueError(
                f"payload CoM must be 3 finite numbers in metres, got {self.payload_com}"
            )
        if len(self.armature) != 6 or not all(math.isfinite(a) and a >= 0 for a in self.armature):
            raise ValueError(f"armature must be 6 numbers >= 0 kg m^2, got {self.armature}")

    def urdf(self) -> str:
        """The URDF text of this robot."""
        return _urdf(self)

    def build(self) -> RobotModel:
        """Load the URDF in Pinocchio."""
        return RobotModel(self)


def _fmt(x: float) -> str:
    return repr(float(x))


def _joint_origin(i: int) -> pin.SE3:
    """Fixed part of DH transform i: Tz(d) Tx(a) Rx(alpha)."""
    return pin.SE3(pin.utils.rotate("x", ur.DH_ALPHA[i]), np.array([ur.DH_A[i], 0.0, ur.DH_D[i]]))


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
    for i, (jname, lname) in enumerate(zip(ur.JOINT_NAMES, ur.LINK_NAMES)):
        origin = pin.SE3.Identity() if i == 0 else _joint_origin(i - 1)
        rpy = pin.rpy.matrixToRpy(origin.rotation)
        t = origin.translation
        # Inertia published in DH frame i = link frame * Tz Tx Rx of DH row i.
        y_dh = pin.Inertia(ur.MASSES[i], np.array(ur.COM_DH[i]), _inertia_matrix(ur.INERTIA_DH[i]))
        y_link = _joint_origin(i).act(y_dh)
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
    tool = _joint_origin(5)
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


def dh_forward_kinematics(q: np.ndarray) -> np.ndarray:
    """UR's standard-DH closed form: tool0 in base (4x4). Independent of Pinocchio."""
    t = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(ur.DH_ALPHA[i]), math.sin(ur.DH_ALPHA[i])
        a, d = ur.DH_A[i], ur.DH_D[i]
        t = t @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return t
