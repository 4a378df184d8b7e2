"""Lamp-off arm moves checked against the obstacles: direct, or through poses lifted clear above the surface.

A joint-space transfer between two lamp poses near an object (a tilted pass at a box's foot, the next at its
other side) or from such a pose to the tuck can sweep the arm through the object or the table edge. Every
sample of the move is tested with the same swept-sphere check as the lamp paths; when the direct move
hits, the arm goes through a via pose (e.g. its initial pose, high and clear of the table), or first lifts the
lamp straight up (the IK of the lamp pose raised by a few heights, itself collision free) and moves over, or
through the via pose, and comes down.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from app.exceptions import UnreachableError
from app.robot.ik import LampIk
from app.robot.trajectory import JointTrajectory
from app.robot.transfers import transfer

FloatArray = npt.NDArray[np.float64]

LIFT_HEIGHTS_M = (0.10, 0.20, 0.30)
"""Heights the lamp is lifted by, in turn, when the direct move hits something [m]."""

CHECK_EVERY = 2
"""Every this many samples of a move (10 ms apart) are collision checked."""


def _free(traj: JointTrajectory, in_collision: Callable[[FloatArray], bool]) -> bool:
    idx = np.unique(np.r_[np.arange(0, traj.q.shape[0], CHECK_EVERY), traj.q.shape[0] - 1])
    return not any(in_collision(traj.q[i]) for i in idx)


def _lifted(ik: LampIk, q: FloatArray, lift_m: float) -> FloatArray | None:
    """The joint positions with q's lamp raised by lift_m along the base's z (same axis); None: no free IK."""
    p, a = ik.lamp_pose(q)
    q_up, reason, _, _ = ik.solve_one(p + np.array([0.0, 0.0, lift_m]), a, q_warm=q)
    return q_up if reason == "ok" else None


def checked_transfer(
    q_from: npt.ArrayLike,
    q_to: npt.ArrayLike,
    T_world_base: FloatArray,
    *,
    velocity_limit: FloatArray,
    ik: LampIk,
    in_collision: Callable[[FloatArray], bool],
    part_index: int,
    lift_to: bool = True,
    lift_heights_m: Sequence[float] = LIFT_HEIGHTS_M,
    vias: Sequence[FloatArray] = (),
) -> JointTrajectory:
    """A lamp-off move from q_from to q_to that no checked sample of is in collision.

    Args:
        q_from: Joint positions at the start (8,).
        q_to: Joint positions at the end (8,).
        T_world_base: The base pose (standing still).
        velocity_limit: Joint velocity limits (8,).
        ik: Lamp IK at this base pose (with its collision check), for the lifted poses.
        in_collision: The swept-sphere test of a joint position at this base pose.
        part_index: The part the move belongs to.
        lift_to: Whether q_to is a lamp pose that may be approached from above (False for the tuck).
        lift_heights_m: Lifts tried in turn.
        vias: Joint positions to pass through, each tried in turn after the direct move (e.g. the arm's
            initial pose, high and clear of the table, between a lamp pose over it and the tuck).

    Raises:
        UnreachableError: Every tried move hits an obstacle.
    """
    a, b = np.asarray(q_from, dtype=np.float64), np.asarray(q_to, dtype=np.float64)

    def routes():
        yield [a, b]
        for via in vias:
            yield [a, np.asarray(via, dtype=np.float64), b]
        for lift in lift_heights_m:
            a_up = _lifted(ik, a, lift)
            b_up = _lifted(ik, b, lift) if lift_to else b
            if a_up is not None and b_up is not None:
                yield [a, a_up, b_up, b] if lift_to else [a, a_up, b]
                for via in vias:  # lifted clear of the objects first, then through the via pose
                    v = np.asarray(via, dtype=np.float64)
                    yield [a, a_up, v, b_up, b] if lift_to else [a, a_up, v, b]

    for stops in routes():
        legs = []
        for s, e in itertools.pairwise(stops):
            leg = transfer(s, e, T_world_base, velocity_limit=velocity_limit, part_index=part_index)
            if not _free(leg, in_collision):
                break
            legs.append(leg)
        else:
            return legs[0] if len(legs) == 1 else JointTrajectory.concatenate(legs)
    raise UnreachableError(
        f"no collision-free lamp-off move at base ({T_world_base[0, 3]:.2f}, {T_world_base[1, 3]:.2f}) m: the direct"
        f" move, {len(vias)} via pose(s) and lifts of {', '.join(f'{h:.2f}' for h in lift_heights_m)} m all hit"
        " an obstacle"
    )
