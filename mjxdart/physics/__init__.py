"""The physical model: the scene (iiwa 14, WSG 50, dart, board), kinematics, the dart's drag
(Eq. 1) and free flight, MJX throw rollouts with their Newton step, collision, and the pads' load
during the release (unloading).

Importing this package imports mujoco.mjx, without the two lines it prints when Warp is absent."""

from mjxdart import _import_mjx_quietly

_import_mjx_quietly()
