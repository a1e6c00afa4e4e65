"""The robot kinds a scenario may name (``robot.kind``), and the per-robot facts the app's systems need.

Every system of the app is robot-agnostic: it plans and streams the robot's whole actuated body chain, in
the order of its :class:`~h2a_drake.planning.kinematics.BatchedKinematics` (see :mod:`h2a_drake.ports`):

| kind | chain (dof) | hand | hand prior |
|---|---|---|---|
| ``panda`` | panda_joint1..7 (7) | the Panda hand, 0 … 0.08 m | ``panda_agent_object`` |
| ``tiago`` | base x, y, yaw, torso lift, arm_1..7 (11) | the wide gripper, 0 … 0.14 m | ``wide_agent_object`` |

The Panda's limits are Franka's datasheet values (:mod:`h2a_drake.execution.plan`). TIAGo's velocity limits
are its model's (the base's :data:`h2a_drake.robots.tiago.BASE_VELOCITY`, the torso's and arm's from PAL's
URDF); PAL publishes no acceleration or jerk limits, so those below are conservative choices of this
project (a 66 kg base and a 19 kg lift accelerate far slower than the arm).
"""

from __future__ import annotations

import numpy as np

from h2a_drake.errors import H2AError

ROBOT_KINDS = ("panda", "tiago")

#: TIAGo chain limits, in the chain's order (base x m, y m, yaw rad, torso m, arm_1..7 rad).
TIAGO_MAX_VELOCITY = np.array([1.0, 1.0, 1.0, 0.07, 2.7, 3.66, 4.58, 4.58, 1.95, 1.76, 1.76])
TIAGO_MAX_ACCELERATION = np.array([1.0, 1.0, 1.5, 0.3, 5.0, 5.0, 6.0, 6.0, 8.0, 8.0, 8.0])
TIAGO_MAX_JERK = 500.0 * TIAGO_MAX_ACCELERATION
#: ik_dls joint weights (> 1 moves a joint less): the base moves only where the arm and torso cannot reach.
TIAGO_IK_JOINT_WEIGHTS = np.array([20.0, 20.0, 20.0, 5.0] + [1.0] * 7)


def check_kind(kind: str) -> str:
    """``kind`` itself when known; one clear H2AError line otherwise."""
    if kind not in ROBOT_KINDS:
        raise H2AError(f"unknown robot kind {kind!r} (known: {', '.join(ROBOT_KINDS)})")
    return kind


def robot_dof(kind: str) -> int:
    """Length of the robot's planned chain (``arm.position``)."""
    return {"panda": 7, "tiago": 11}[check_kind(kind)]


def hand_of(kind: str) -> str:
    """The hand kind (:mod:`h2a_drake.grasping.hands`) the robot carries: its grasp prior's ``hand``."""
    return {"panda": "panda", "tiago": "wide"}[check_kind(kind)]


#: The model instances a robot of each kind adds to the station's plant (no prefix).
ROBOT_INSTANCE_NAMES = {"panda": ("panda", "panda_hand"),
                        "tiago": ("tiago_base", "tiago_torso", "tiago_arm", "tiago_hand")}


def robot_model_instances(plant) -> set:
    """The model instances of every robot (of any kind) in ``plant``: what a task's success check counts as
    the robot when it asks whether an object was let go."""
    return {plant.GetModelInstanceByName(n) for names in ROBOT_INSTANCE_NAMES.values() for n in names
            if plant.HasModelInstanceNamed(n)}


def motion_limits(kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(max velocity, max acceleration, max jerk) of the chain, each (dof,)."""
    if check_kind(kind) == "panda":
        from h2a_drake.execution.plan import PANDA_MAX_ACCELERATION, PANDA_MAX_JERK, PANDA_MAX_VELOCITY

        return PANDA_MAX_VELOCITY.copy(), PANDA_MAX_ACCELERATION.copy(), PANDA_MAX_JERK.copy()
    return TIAGO_MAX_VELOCITY.copy(), TIAGO_MAX_ACCELERATION.copy(), TIAGO_MAX_JERK.copy()


def ik_joint_weights(kind: str) -> np.ndarray | None:
    """The robot's ik_dls joint weights (None: unweighted, the Panda)."""
    return None if check_kind(kind) == "panda" else TIAGO_IK_JOINT_WEIGHTS.copy()
