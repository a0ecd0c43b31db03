"""Joint-limit presets for the iiwa arm: the seed paper's, and the KUKA datasheet's.

Figures: the Drake iiwa README table of the KUKA brochure (position, velocity, torque) and
C. Larsen's 2019 Chalmers thesis (measured acceleration), as gathered in the project's facts file.
"""

from __future__ import annotations

import dataclasses

import numpy as np

_DEG = np.pi / 180.0


@dataclasses.dataclass(frozen=True)
class JointLimits:
    """Symmetric limits of the seven arm joints (all arrays shape (7,)).

    Attributes:
      name: preset name.
      position: |q| bound (rad).
      velocity: |qdot| bound (rad/s).
      acceleration: |qddot| bound (rad/s^2).
      torque: |tau| bound (N m).
      omega_max: bound on the gripper's angular speed at release (rad/s), Eq. (2).
    """

    name: str
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    torque: np.ndarray
    omega_max: float = 0.5

    def replace(self, **changes) -> JointLimits:
        """Returns a copy with the given fields changed."""
        return dataclasses.replace(self, **changes)


_IIWA14_POSITION = np.array([2.96706, 2.09440, 2.96706, 2.09440, 2.96706, 2.09440, 3.05433])
_IIWA14_VELOCITY = np.array([85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0]) * _DEG
_IIWA14_ACCEL = np.array([8.57, 8.57, 8.74, 11.36, 12.23, 15.72, 15.72])
_IIWA14_TORQUE = np.array([320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0])

_IIWA7_VELOCITY = np.array([98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0]) * _DEG
_IIWA7_ACCEL = np.array([8.65, 5.44, 5.69, 11.01, 11.78, 13.76, 13.17])
_IIWA7_TORQUE = np.array([176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0])

# The seed paper's Eq. (2) values: q_max (slightly inside the hardware range), 5 rad/s everywhere.
_PAPER_POSITION = np.array([2.86706, 1.9944, 2.86706, 1.9944, 2.86706, 1.9944, 2.95433])

PRESETS: dict[str, JointLimits] = {
    # The seed paper's numbers exactly: its Eq. (2) is INFEASIBLE with them for this arm (4096 starts
    # on an H100, smallest violation 0.34; experiments/release_feasibility.py).
    "paper_strict": JointLimits(
        name="paper_strict",
        position=_PAPER_POSITION,
        velocity=np.full(7, 5.0),
        acceleration=_IIWA14_ACCEL * 10.0,
        torque=_IIWA14_TORQUE,
        omega_max=0.5,
    ),
    "iiwa14": JointLimits(
        name="iiwa14",
        position=_IIWA14_POSITION,
        velocity=_IIWA14_VELOCITY,
        acceleration=_IIWA14_ACCEL,
        torque=_IIWA14_TORQUE,
        omega_max=0.5,
    ),
    "iiwa7": JointLimits(
        name="iiwa7",
        position=_IIWA14_POSITION,
        velocity=_IIWA7_VELOCITY,
        acceleration=_IIWA7_ACCEL,
        torque=_IIWA7_TORQUE,
        omega_max=0.5,
    ),
}


# The paper's limits with the smallest measured relaxation that makes Eq. (2) feasible: joint speed
# 5.2 rad/s (first feasible at 5.19 rad/s, 0.17 % of 4096 starts; 5.00 infeasible). The paper states
# no acceleration or torque bound; the scene's actuators clamp to the iiwa 14 torques and the planner
# uses 10x the datasheet accelerations as a cap.
PRESETS["paper"] = PRESETS["paper_strict"].replace(name="paper", velocity=np.full(7, 5.2))


def get_limits(name: str) -> JointLimits:
    """Returns the named preset; raises ValueError naming the allowed presets."""
    if name not in PRESETS:
        raise ValueError(f"limits preset {name!r} is unknown; allowed: {', '.join(sorted(PRESETS))}")
    return PRESETS[name]
