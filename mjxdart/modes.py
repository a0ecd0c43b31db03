"""The string modes of mjxdart, each with one typed home: a `Literal` type for annotations and the
tuple of its values for validation and CLI choices. Jax-free, so that plan validation and the CLI's
argument parser can use them without starting jax.

- TrajectoryKind: how the arm moves through the release (mjxdart.planning.trajectory).
- Method: how the search refines its candidate throws (mjxdart.optim.search).
- RobustObjective: what hardening a plan against gripper timing minimises, and NodeRule: how its
  generations place their timing nodes (mjxdart.optim.robust).
"""

from __future__ import annotations

from typing import Literal, get_args

TrajectoryKind = Literal["ballistic", "smooth", "trapezoid", "unloaded", "paper_linear", "task_linear"]
KINDS: tuple[str, ...] = get_args(TrajectoryKind)
COAST_KINDS = ("smooth", "trapezoid", "ballistic", "unloaded")  # kinds with a coast of duration t_coast around the release
FIT_KINDS = ("smooth", "trapezoid", "unloaded")  # kinds whose ramps fit inside a TrajectoryConfig.position_limit
TRAPEZOID_KINDS = ("trapezoid", "unloaded")  # kinds whose ramps are trajectory.trapezoid_ramp's

Method = Literal["gauss-newton", "aim-off", "cmaes", "auto"]
METHODS: tuple[str, ...] = get_args(Method)
CLOSED_LOOP_METHODS = ("gauss-newton", "cmaes", "auto")  # batched over all candidate lanes

RobustObjective = Literal["mean", "cvar"]
OBJECTIVES: tuple[str, ...] = get_args(RobustObjective)
NodeRule = Literal["gauss-hermite", "equal-mass"]
NODE_RULES: tuple[str, ...] = get_args(NodeRule)

