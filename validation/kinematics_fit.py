"""Fitted kinematics (``--calibrate kinematics``): the DH deltas of a UR10e and its TCP
offset, from ``actual_q`` against ``actual_TCP_pose``.

A UR controller computes ``actual_TCP_pose`` from its encoders with its own
factory-calibrated kinematics (small corrections to the published DH table, see
``twin.model.DhDeltas``) and the TCP set on the teach pendant. The twin's FK of the same
``actual_q`` differs from it by those corrections: a residual of millimetres that moves
with the posture. This fits them.

The model: the DH chain with theta_i = q_i + dtheta_i, d_i + dd_i, a_i + da_i,
alpha_i + dalpha_i and Hayati's tilt Ry(beta_i) at the end of each row (30 deltas, see
``twin.model.DhDeltas``), then tool0 -> TCP, a constant offset in the tool0 frame (3
lengths, 3 angles: the TCP is rotated by its rotation vector). Residual per row: the
position difference [m] and the rotation log(R_log R_model^T) [rad, base frame] times
``ROTATION_WEIGHT_M`` = 1 m, so 1 mrad weighs as 1 mm (about the arm's reach: a rotation
error near the base moves the TCP by about that much). Gauss-Newton with the analytic
(geometric) Jacobian: a zero-offset delta is a turn about its joint's z axis, a d delta a
shift along it, an a delta a shift along the row's x axis (before its Ry), an alpha delta a
turn about it, a beta delta a turn about the row's y axis at the next joint's origin.

Not everything is identifiable from the pose, and it need not all be: the base frame is
fixed by the robot's report (DH frame 0), so the base itself is not a parameter, but

- the five deltas of row 6 come after the last joint: a constant transform of the flange,
  the same as the TCP offset (which is fitted and absorbs them);
- joints 2, 3 and 4 are parallel (alpha_2 = alpha_3 = 0): a shift along one of their
  axes is the same shift along the others, so of d2, d3, d4 only the sum is seen (kept
  in d4, the one with a length of its own);
- rows 1, 4 and 5 have perpendicular axes that meet (alpha = +-pi/2, a = 0): the row's
  y axis is joint i's own axis through the next origin, so beta_i is the same turn as
  dtheta_i (beta_1 = theta_1, beta_4 = theta_4, beta_5 = -theta_5, exactly at the
  published geometry). Hayati's beta is for nearly parallel axes: it is seen on rows 2
  and 3, the tilt of joints 3 and 4 about the y axis, which standard DH cannot express
  (it has alpha for the tilt about x only);
- a log that does not move a joint leaves more combinations unseen.

Which ones, is read off the Jacobian at the published geometry (where the redundancies
are exact) over the log's own postures: its columns, each scaled to unit norm, are taken
in a preference order (the TCP, then the rows from the wrist back to the base, each row
theta, d, a, alpha; the betas last, so that a beta is kept only where no standard DH
parameter does what it does) and a parameter whose column lies within ``RANK_RTOL`` of
the span of those before it is fixed at the description's value (zero for the published
arm) and reported unidentifiable, with what it is redundant with; the number kept is the
Jacobian's numerical rank (singular values above ``RANK_RTOL`` of the largest). 26 of 36
are identifiable on a log that moves every joint: 4 per joint axis relative to the
previous (a line has 4 parameters), 6 for the TCP, less row 6's. On the parallel rows 2
and 3 DH's 4 are not the line's: d does nothing there (d2, d3 are the sum's) and the tilt
about y is missing; Hayati's 4 (theta, a, alpha, beta) are, so beta_2, beta_3 are seen
and d2, d3 not. The other betas are fixed: beta_1, beta_4, beta_5 as their row's theta,
beta_6 in the TCP. (UR's own calibration writes the tilt of beta_2, beta_3 as DH d's of
hundreds of metres.)

Fit on the first ``train_fraction`` of the rows (evenly subsampled to ``MAX_ROWS``);
standard errors from the residual's variance and (J^T J)^-1, as if rows were independent
(a pose computed by the controller has only the recorder's rounding as noise: read them
as the resolution the log allows, not as an uncertainty of the arm). The held-back rest
gives the residual before (the description as given, with the best constant TCP offset
fitted on the same rows, as ``checks.kinematics`` removes one) and after.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from twin_cosim.twin import ur10e_params as ur
from twin_cosim.twin.model import DhDeltas, Ur10eDescription
from twin_cosim.twin.outcome import InputError
from twin_cosim.validation.logs import RobotLog

NEEDS = ("actual_q", "actual_TCP_pose")
ROTATION_WEIGHT_M = 1.0  # m: 1 mrad of orientation residual weighs as 1 mm of position
MAX_ROWS = 20_000  # training rows, evenly subsampled: a 60 s 500 Hz log has 30 000
MAX_HELD_BACK = 100_000  # held-back rows evaluated (FK only), evenly subsampled
MIN_ROWS = 200
# A joint that moves less than this over the training rows counts as still.
MIN_MOTION_RAD = 0.01
# Unit-scaled Jacobian columns this close to the span of others are redundant. The
# structural redundancies are exact (1e-15); a joint moving 0.01 rad separates its
# parameters at ~1e-4.
RANK_RTOL = 1e-6
MAX_ITERATIONS = 30
# Converged: a step below STEP_TOL [m, rad x ROTATION_WEIGHT_M] (a log the model fits to
# its noise), or one that lowers the cost by less than COST_RTOL of it (a log with more
# than the model can express: Gauss-Newton then converges only linearly).
STEP_TOL = 1e-12
COST_RTOL = 1e-9
MAX_HALVINGS = 8

KINDS = DhDeltas.NAMES  # ("a", "d", "alpha", "theta", "beta")
UNITS = {"a": "m", "d": "m", "alpha": "rad", "theta": "rad", "beta": "rad"}
TCP_NAMES = ("tcp_x", "tcp_y", "tcp_z", "tcp_rx", "tcp_ry", "tcp_rz")
# Parameter vector: a1..a6, d1..d6, alpha1..alpha6, theta1..theta6, beta1..beta6 (UR's
# 1-based DH rows), then the TCP position [m] and rotation [rad] in tool0.
NAMES: tuple[str, ...] = tuple(f"{k}{j + 1}" for k in KINDS for j in range(6)) + TCP_NAMES
N_DH = 6 * len(KINDS)  # 30
N_PARAMS = N_DH + 6  # 36
# Rows whose d shifts along the parallel axes of joints 2, 3, 4 (alpha2 = alpha3 = 0).
PARALLEL_ROWS = (1, 2, 3)


def _index(kind: str, row: int) -> int:
    return KINDS.index(kind) * 6 + row


# Preference order for keeping a parameter when several do the same: the TCP first (it
# absorbs row 6), then the rows from the wrist back (d4 keeps the parallel joints' sum),
# then the betas (Hayati's tilt is kept only where standard DH cannot do what it does).
PREFERENCE: tuple[int, ...] = (
    tuple(range(N_DH, N_PARAMS))
    + tuple(_index(k, row) for row in reversed(range(6)) for k in ("theta", "d", "a", "alpha"))
    + tuple(_index("beta", row) for row in reversed(range(6)))
)


# --- the chain ----------------------------------------------------------------------------


def _frames(q: np.ndarray, dh: np.ndarray) -> list[np.ndarray]:
    """DH frames 0..6 (base .. tool0), each (n, 4, 4), of the table corrected by ``dh``
    (5, 6): rows a, d, alpha, theta, beta."""
    n = len(q)
    t = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    frames = [t]
    for i in range(6):
        th = q[:, i] + dh[3, i]
        al = ur.DH_ALPHA[i] + dh[2, i]
        a, d = ur.DH_A[i] + dh[0, i], ur.DH_D[i] + dh[1, i]
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        m = np.zeros((n, 4, 4))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2], m[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2], m[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        m[:, 2, 1], m[:, 2, 2], m[:, 2, 3] = sa, ca, d
        m[:, 3, 3] = 1.0
        if dh[4, i] != 0.0:  # Ry(beta): x' = cb x - sb z, z' = sb x + cb z
            cb, sb = np.cos(dh[4, i]), np.sin(dh[4, i])
            x, z = m[:, :3, 0].copy(), m[:, :3, 2].copy()
            m[:, :3, 0], m[:, :3, 2] = cb * x - sb * z, sb * x + cb * z
        t = t @ m
        frames.append(t)
    return frames


@dataclasses.dataclass
class _State:
    """The parameters being fitted: DH deltas (5, 6), TCP position and rotation in tool0."""

    dh: np.ndarray
    p_tcp: np.ndarray
    r_tcp: np.ndarray  # 3x3

    def copy(self) -> _State:
        return _State(self.dh.copy(), self.p_tcp.copy(), self.r_tcp.copy())

    def stepped(self, step: np.ndarray) -> _State:
        """Lengths and DH angles added; the TCP rotation turned by a rotation vector in
        its own frame (a local step: no singularity, whatever the TCP's rotation)."""
        return _State(
            self.dh + step[:N_DH].reshape(len(KINDS), 6),
            self.p_tcp + step[N_DH : N_DH + 3],
            self.r_tcp @ Rotation.from_rotvec(step[N_DH + 3 :]).as_matrix(),
        )


def _tcp(frames: list[np.ndarray], s: _State) -> tuple[np.ndarray, np.ndarray]:
    tool = frames[-1]
    return tool[:, :3, 3] + tool[:, :3, :3] @ s.p_tcp, tool[:, :3, :3] @ s.r_tcp


def _residual(p, R, p_log, R_log) -> np.ndarray:
    """(n, 6): position [m] and weighted rotation, log(R_log R^T) [rad] x weight."""
    rot = Rotation.from_matrix(np.einsum("nij,nkj->nik", R_log, R)).as_rotvec()
    return np.concatenate([p_log - p, ROTATION_WEIGHT_M * rot], axis=1)


def _jacobian(frames: list[np.ndarray], p: np.ndarray, R: np.ndarray, dh: np.ndarray) -> np.ndarray:
    """d(TCP position, weighted rotation)/d(parameters): (n, 6, 36), base frame."""
    n = len(p)
    jl, ja = np.zeros((n, 3, N_PARAMS)), np.zeros((n, 3, N_PARAMS))
    for i in range(6):
        o0, z0 = frames[i][:, :3, 3], frames[i][:, :3, 2]
        o1, y1 = frames[i + 1][:, :3, 3], frames[i + 1][:, :3, 1]
        # The row's x axis, about which Rx(alpha) turns: frame i+1's before its Ry(beta).
        x1 = frames[i + 1][:, :3, 0]
        if dh[4, i] != 0.0:
            x1 = np.cos(dh[4, i]) * x1 + np.sin(dh[4, i]) * frames[i + 1][:, :3, 2]
        jl[:, :, _index("a", i)] = x1  # Tx(a) shifts along the row's x axis
        jl[:, :, _index("d", i)] = z0  # Tz(d) along the joint's axis
        jl[:, :, _index("alpha", i)] = np.cross(x1, p - o1)  # Rx(alpha) about the row's x
        ja[:, :, _index("alpha", i)] = x1
        jl[:, :, _index("theta", i)] = np.cross(z0, p - o0)  # Rz about the joint's axis
        ja[:, :, _index("theta", i)] = z0
        jl[:, :, _index("beta", i)] = np.cross(y1, p - o1)  # Ry(beta) about the row's y
        ja[:, :, _index("beta", i)] = y1
    jl[:, :, N_DH : N_DH + 3] = frames[-1][:, :3, :3]  # TCP position, in tool0
    ja[:, :, N_DH + 3 :] = R  # TCP rotation, about the TCP's own axes
    return np.concatenate([jl, ROTATION_WEIGHT_M * ja], axis=1)


# --- the fit ------------------------------------------------------------------------------


def _cost(s: _State, q, p_log, R_log) -> float:
    r = _residual(*_tcp(_frames(q, s.dh), s), p_log, R_log)
    return float(np.sum(r**2))


def _gauss_newton(s: _State, free: np.ndarray, q, p_log, R_log) -> tuple[_State, dict]:
    """Least squares over the ``free`` parameters (indices); the rest held."""
    cost = _cost(s, q, p_log, R_log)
    converged, iterations = False, 0
    while iterations < MAX_ITERATIONS:
        iterations += 1
        frames = _frames(q, s.dh)
        p, R = _tcp(frames, s)
        J = _jacobian(frames, p, R, s.dh).reshape(-1, N_PARAMS)[:, free]
        r = _residual(p, R, p_log, R_log).reshape(-1)
        scale = np.linalg.norm(J, axis=0)  # columns span metres and radians
        dx, *_ = np.linalg.lstsq(J / scale, r, rcond=None)
        step = np.zeros(N_PARAMS)
        step[free] = dx / scale
        trial, trial_cost = _halved_until_lower(s, step, cost, q, p_log, R_log)
        if trial is None:  # no step lowers the cost: at its floor
            converged = True
            break
        decrease = cost - trial_cost
        s, cost = trial, trial_cost
        if np.abs(step).max() < STEP_TOL or decrease <= COST_RTOL * cost:
            converged = True
            break
    return s, {"iterations": iterations, "converged": converged, "cost": cost}


def _halved_until_lower(s: _State, step: np.ndarray, cost: float, q, p_log, R_log):
    """The step, halved until it lowers the cost (it should not need to near the
    published arm: the problem is almost linear); (None, cost) if no halving does."""
    for _ in range(MAX_HALVINGS):
        trial = s.stepped(step)
        trial_cost = _cost(trial, q, p_log, R_log)
        if trial_cost <= cost:
            return trial, trial_cost
        step = 0.5 * step
    return None, cost


def _standard_errors(s: _State, free: np.ndarray, q, p_log, R_log) -> np.ndarray:
    """Per free parameter: sqrt(diag(sigma^2 (J^T J)^-1)), sigma^2 = RSS / dof."""
    frames = _frames(q, s.dh)
    p, R = _tcp(frames, s)
    J = _jacobian(frames, p, R, s.dh).reshape(-1, N_PARAMS)[:, free]
    r = _residual(p, R, p_log, R_log).reshape(-1)
    scale = np.linalg.norm(J, axis=0)
    Js = J / scale
    sigma2 = float(r @ r) / max(1, len(r) - len(free))
    return np.sqrt(np.diag(sigma2 * np.linalg.inv(Js.T @ Js))) / scale


def _initial_tcp(q, dh, p_log, R_log) -> _State:
    """The closed form of checks.kinematics: offset = mean R^T (p_log - p), rotation =
    mean of R^T R_log; Gauss-Newton refines it."""
    tool = _frames(q, dh)[-1]
    R6 = tool[:, :3, :3]
    p_off = np.einsum("nji,nj->i", R6, p_log - tool[:, :3, 3]) / len(q)
    r_off = Rotation.from_matrix(np.einsum("nji,njk->nik", R6, R_log)).mean().as_matrix()
    return _State(dh.copy(), p_off, r_off)


# --- identifiability ----------------------------------------------------------------------


def _identifiable(q: np.ndarray, tcp: _State) -> tuple[np.ndarray, dict[str, str], int]:
    """(indices kept, {name: reason} of those fixed, numerical rank), from the Jacobian
    at the published geometry (zero deltas), where the redundancies are exact."""
    at = _State(np.zeros((len(KINDS), 6)), tcp.p_tcp, tcp.r_tcp)
    frames = _frames(q, at.dh)
    J = _jacobian(frames, *_tcp(frames, at), at.dh).reshape(-1, N_PARAMS)
    Js = J / np.maximum(np.linalg.norm(J, axis=0), 1e-300)
    sv = np.linalg.svd(Js, compute_uv=False)
    rank = int(np.sum(sv > RANK_RTOL * sv[0]))
    kept: list[int] = []
    reasons: dict[str, str] = {}
    for j in PREFERENCE:
        if kept:
            coef, *_ = np.linalg.lstsq(Js[:, kept], Js[:, j], rcond=None)
            distance = float(np.linalg.norm(Js[:, j] - Js[:, kept] @ coef))
        else:
            coef, distance = np.zeros(0), float(np.linalg.norm(Js[:, j]))
        if distance > RANK_RTOL:
            kept.append(j)
        else:
            reasons[NAMES[j]] = _reason(j, kept, coef * np.linalg.norm(J[:, j]), J)
    return np.array(sorted(kept)), reasons, rank


def _reason(j: int, kept: list[int], coef: np.ndarray, J: np.ndarray) -> str:
    """Why parameter j is not seen: its structural cause where there is one, and the
    combination of kept parameters that moves the pose as it does (per unit of it)."""
    # coef is in unit-column scale (times |J_j|): back to the parameters' own units.
    own = coef / np.maximum(np.linalg.norm(J[:, kept], axis=0), 1e-300)
    big = np.argsort(-np.abs(own))[:3]
    combo = " + ".join(f"{own[k]:.3g} x {NAMES[kept[k]]}" for k in big if abs(own[k]) > 1e-3)
    kind, row = KINDS[j // 6], j % 6
    if row == 5:
        why = "after the last joint: a constant transform of the flange, as the TCP offset"
    elif kind == "d" and row in PARALLEL_ROWS:
        why = "joints 2, 3 and 4 are parallel: a shift along one axis is one along the others"
    elif kind == "beta" and abs(abs(ur.DH_ALPHA[row]) - np.pi / 2) < 1e-9 and ur.DH_A[row] == 0:
        why = (
            f"joints {row + 1} and {row + 2} are perpendicular and meet: the row's y axis is "
            f"joint {row + 1}'s own, a tilt about it is a zero offset"
        )
    else:
        why = "the log's motion does not separate it from other parameters"
    return f"{why} (moves the pose as {combo or 'nothing'})"


# --- the report ---------------------------------------------------------------------------


def _pose_stats(r: np.ndarray) -> dict:
    pos = np.linalg.norm(r[:, :3], axis=1) * 1e3
    rot = np.linalg.norm(r[:, 3:], axis=1) / ROTATION_WEIGHT_M * 1e3
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    return {
        "position_mm": {"rms": rms(pos), "max": float(pos.max())},
        "orientation_mrad": {"rms": rms(rot), "max": float(rot.max())},
    }


def _evaluate(s: _State, q, p_log, R_log) -> dict:
    return _pose_stats(_residual(*_tcp(_frames(q, s.dh), s), p_log, R_log))


def _deltas_report(s: _State, free: np.ndarray, se: np.ndarray) -> dict:
    se_all = np.full(N_PARAMS, np.nan)
    se_all[free] = se
    ident = np.zeros(N_PARAMS, dtype=bool)
    ident[free] = True
    out = {}
    for k, kind in enumerate(KINDS):
        cols = slice(6 * k, 6 * k + 6)
        out[kind] = {
            "unit": UNITS[kind],
            "value": s.dh[k].tolist(),
            "se": [float(x) if ident[6 * k + j] else None for j, x in enumerate(se_all[cols])],
            "identified": ident[cols].tolist(),
        }
    return out


def _tcp_report(s: _State, free: np.ndarray, se: np.ndarray) -> dict:
    se_all = np.full(N_PARAMS, np.nan)
    se_all[free] = se
    pos_se, rot_se = se_all[N_DH : N_DH + 3], se_all[N_DH + 3 :]
    none_if_nan = lambda v: [None if np.isnan(x) else float(x) for x in v]  # noqa: E731
    return {
        "frame": "tool0",
        "position_m": {"value": s.p_tcp.tolist(), "se": none_if_nan(pos_se)},
        # A rotation vector; its standard errors are those of small turns about tool0's
        # (the TCP's) axes.
        "rotation_rad": {
            "value": Rotation.from_matrix(s.r_tcp).as_rotvec().tolist(),
            "se": none_if_nan(rot_se),
        },
    }


def _columns(log: RobotLog) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    missing = [c for c in NEEDS if not log.has(c)]
    if missing:
        raise InputError(
            f"log {str(log.path)!r}: --calibrate kinematics needs {', '.join(NEEDS)}; it has "
            f"no {', '.join(missing)}"
        )
    if len(log) < MIN_ROWS:
        raise InputError(
            f"log {str(log.path)!r}: {len(log)} rows; --calibrate kinematics needs at least "
            f"{MIN_ROWS} rows of motion"
        )
    q, pose = log.get("actual_q"), log.get("actual_TCP_pose")
    # A copy: a log's arrays may be read-only views (pyarrow), which scipy refuses.
    rotvec = np.array(pose[:, 3:6], dtype=float)
    return q, pose[:, :3], Rotation.from_rotvec(rotvec).as_matrix()


def _even(idx: np.ndarray, most: int) -> np.ndarray:
    return idx[:: max(1, -(-len(idx) // most))]


def fit_kinematics(log: RobotLog, desc: Ur10eDescription, train_fraction: float = 0.7) -> dict:
    """The DH deltas and TCP offset that make the twin's FK of ``actual_q`` meet
    ``actual_TCP_pose``, with standard errors, the unidentifiable ones and the held-back
    residual before and after (see the module's docstring). JSON-serialisable."""
    if not 0.1 <= train_fraction <= 0.9:
        raise InputError(f"--train-fraction must be in [0.1, 0.9], got {train_fraction:g}")
    q, p_log, R_log = _columns(log)
    split = int(len(q) * train_fraction)
    train = _even(np.arange(split), MAX_ROWS)
    test = _even(np.arange(split, len(q)), MAX_HELD_BACK)
    moving = np.ptp(q[train], axis=0) > MIN_MOTION_RAD
    if not moving.any():
        raise InputError(
            f"log {str(log.path)!r}: no joint moves more than {MIN_MOTION_RAD} rad in the "
            "training rows; --calibrate kinematics needs a log of motion"
        )
    qt, pt, Rt = q[train], p_log[train], R_log[train]
    given = np.array([getattr(desc.dh_deltas, k) for k in KINDS])
    tcp_free = np.arange(N_DH, N_PARAMS)
    # Before: the description as given, with its best constant TCP offset.
    before, _ = _gauss_newton(_initial_tcp(qt, given, pt, Rt), tcp_free, qt, pt, Rt)
    free, reasons, rank = _identifiable(qt, before)
    if not np.any(free < N_DH):
        raise InputError(
            f"log {str(log.path)!r}: its motion identifies no DH delta (only the TCP "
            "offset); --calibrate kinematics needs a log that moves the joints"
        )
    after, info = _gauss_newton(before.copy(), free, qt, pt, Rt)
    se = _standard_errors(after, free, qt, pt, Rt)
    return {
        "rotation_weight_m": ROTATION_WEIGHT_M,
        "train_fraction": train_fraction,
        "rows_used": len(train),
        "every_nth_row": int(train[1] - train[0]) if len(train) > 1 else 1,
        "joints_moving": moving.tolist(),
        "parameters": N_PARAMS,
        "rank": rank,
        "iterations": info["iterations"],
        "converged": info["converged"],
        "dh_deltas": _deltas_report(after, free, se),
        "tcp_offset": _tcp_report(after, free, se),
        "unidentifiable": [n for n in NAMES if n in reasons],
        "unidentifiable_reasons": {n: reasons[n] for n in NAMES if n in reasons},
        "train": _evaluate(after, qt, pt, Rt),
        "held_back": {
            "rows": len(test),
            "before_is": "the description as given, with its best constant TCP offset",
            "before": _evaluate(before, q[test], p_log[test], R_log[test]),
            "after": _evaluate(after, q[test], p_log[test], R_log[test]),
        },
    }


def description_with(desc: Ur10eDescription, fit: dict) -> Ur10eDescription:
    """``desc`` with the fitted DH deltas (the TCP offset is the pendant's, not the arm's:
    it is not part of the description). ValueError if a delta is beyond DhDeltas' bounds."""
    # A report without a kind (one written before beta was fitted) leaves it at zero.
    fitted = fit["dh_deltas"]
    deltas = DhDeltas(**{k: tuple(fitted[k]["value"]) for k in KINDS if k in fitted})
    return dataclasses.replace(desc, dh_deltas=deltas)
