"""The scene's 1 ms step against a 4x finer one, in plain C MuJoCo float64 (mjxdart.c_reference).

Independent of MJX: the same continuous-time throw, its commands derived on each grid. The
reference release state thrown with the `ballistic` coast (the gripper follows the free dart while
the WSG opens, so the pads carry no load) converges; with the joint-space `smooth` coast (the pads
push the dart sideways while they let go) it does not, which is README's first finding, kept here as
a strict xfail so that a fix shows up as an unexpected pass.
"""

import numpy as np
import pytest

from mjxdart import c_reference, kinematics, rollout
from mjxdart import drag as drag_mod

FINE = 0.00025  # s
TOL = 5e-3  # m: the search's accuracy bar


@pytest.fixture(scope="module")
def reference(scene):
    return rollout.reference_throw(scene, kinematics.chain_from_scene(scene))


def _hits(reference, kind, directory):
    params, board = reference
    hits = []
    for dt in (0.001, FINE):
        s = c_reference.scene_variant(directory, dt)
        ctrl, qpos0 = c_reference.command_series(s, params, kind, 0.5)
        hit, t_hit, _ = c_reference.c_mujoco_hit(s, ctrl, qpos0, board, drag_mod.WeathervaneDrag())
        assert np.isfinite(hit).all() and 0.3 < t_hit < 1.5
        hits.append(hit)
    return hits


def test_an_unloaded_release_converges_at_the_scene_step(reference, tmp_path):
    coarse, fine = _hits(reference, "ballistic", tmp_path)
    shift = float(np.linalg.norm(coarse - fine))
    print(f"ballistic reference throw: 1 ms vs {FINE * 1e3:g} ms: {shift * 1e3:.2f} mm")
    assert shift < TOL


@pytest.mark.xfail(strict=True, reason="README finding: a loaded opening (joint-space coast) is not converged at 1 ms")
def test_a_loaded_release_converges_at_the_scene_step(reference, tmp_path):
    coarse, fine = _hits(reference, "smooth", tmp_path)
    shift = float(np.linalg.norm(coarse - fine))
    print(f"smooth reference throw: 1 ms vs {FINE * 1e3:g} ms: {shift * 1e3:.2f} mm")
    assert shift < TOL


def test_scene_variant_rejects_bad_steps(tmp_path):
    with pytest.raises(ValueError, match="dt"):
        c_reference.scene_variant(tmp_path, 0.0)
    with pytest.raises(ValueError, match="pad_time_constant"):
        c_reference.scene_variant(tmp_path, 0.001, pad_time_constant=-1.0)
