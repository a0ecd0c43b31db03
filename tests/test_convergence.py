"""The scene's 1 ms step against a 4x finer one, in plain C MuJoCo float64 (mjxdart.reference.c_reference).

Independent of MJX: the same continuous-time throw, its commands derived on each grid. The
reference release state thrown with the `ballistic` coast (the gripper follows the free dart while
the WSG opens, so the pads carry no load) converges; with the joint-space `smooth` coast (the pads
push the dart sideways while they let go) it does not: the finding behind the `unloaded` kind, whose
plans tests/test_physics_substeps.py checks at converged steps.
"""

import numpy as np
import pytest

from mjxdart.physics import drag as drag_mod
from mjxdart.physics import kinematics, rollout
from mjxdart.reference import c_reference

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


def test_a_loaded_release_is_not_resolved_at_the_scene_step(reference, tmp_path):
    """The finding the `unloaded` kind answers: with the joint-space `smooth` coast the pads push the
    dart while they open, and the 1 ms step does not resolve that release (the hit moves by more than
    the accuracy bar at a 4x finer step). Fails if the scene or MuJoCo starts to resolve it, and then
    the loaded kinds deserve another look."""
    coarse, fine = _hits(reference, "smooth", tmp_path)
    shift = float(np.linalg.norm(coarse - fine))
    print(f"smooth reference throw: 1 ms vs {FINE * 1e3:g} ms: {shift * 1e3:.2f} mm")
    assert shift > TOL


def test_scene_variant_rejects_bad_steps(tmp_path):
    with pytest.raises(ValueError, match="dt"):
        c_reference.scene_variant(tmp_path, 0.0)
    with pytest.raises(ValueError, match="pad_time_constant"):
        c_reference.scene_variant(tmp_path, 0.001, pad_time_constant=-1.0)
    with pytest.raises(ValueError, match="pad_solimp"):
        c_reference.scene_variant(tmp_path, 0.001, pad_solimp=(0.9, 1.5, 0.001))


def test_command_series_honours_a_position_limit(scene, reference):
    """A plan made with TrajectoryConfig.position_limit (the search's) must be re-derived with it: its
    ramp starts inside the range, where the unlimited ramp of the same throw starts outside it."""
    params, _ = reference
    limit = (2.9, 1.13, 2.9, 2.0, 2.9, 2.0, 2.9)  # joint 2's unlimited ramp starts at -1.18 rad
    _, free = c_reference.command_series(scene, params, "smooth", 0.5)
    _, held = c_reference.command_series(scene, params, "smooth", 0.5, position_limit=limit)
    arm = scene.index.arm_qpos
    assert abs(free[arm][1]) > limit[1] + 0.03
    assert (np.abs(held[arm]) <= np.asarray(limit) + 1e-3).all()


def test_scene_variant_sets_the_pads_contact_parameters(tmp_path):
    s = c_reference.scene_variant(tmp_path, 0.0005, pad_time_constant=0.004, pad_solimp=(0.99, 0.9999, 0.002))
    m = s.mj_model
    assert m.opt.timestep == 0.0005 and m.npair == 4
    np.testing.assert_allclose(m.pair_solref[:, 0], 0.004)
    np.testing.assert_allclose(m.pair_solimp[:, :3], [[0.99, 0.9999, 0.002]] * 4)
