"""Drag models against independent references: NumPy Eq. (1), dissipation, closed-form vacuum flight,
the measured weathervane wavelength, and MJX application against C MuJoCo."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mjxdart.physics import board as board_mod
from mjxdart.physics import drag, flight
from mjxdart.physics import scene as scene_mod


def _random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


def _numpy_eq1_world(A, R, v_world, w_body):
    """Eq. (1) written independently: V_D = [w_b; R^T v_w]; f_D = A sgn(V) V^2; world [F; tau]."""
    V = np.concatenate([w_body, R.T @ v_world])
    f = A @ (np.sign(V) * V * V)
    return np.concatenate([R @ f[3:], R @ f[:3]])


MODELS = {
    "weathervane": drag.WeathervaneDrag(),
    "eq1_textbook": drag.paper_textbook_matrix(),
    "eq1_matched": drag.paper_matrix_from_weathervane(drag.WeathervaneDrag()),
}


@pytest.mark.parametrize("name", list(MODELS))
def test_dart_frame_wrench_invariant_under_rotation(name):
    model = MODELS[name]
    rng = np.random.default_rng(1)
    f = jax.jit(lambda R, v, w: drag.wrench(model, drag.dart_spatial_velocity(model, R, v, w)))
    for _ in range(20):
        v_b, w_b = rng.normal(size=3) * 4, rng.normal(size=3) * 3
        R1, R2 = _random_rotation(rng), _random_rotation(rng)
        f1 = f(jnp.asarray(R1), jnp.asarray(R1 @ v_b), jnp.asarray(w_b))
        f2 = f(jnp.asarray(R2), jnp.asarray(R2 @ v_b), jnp.asarray(w_b))
        np.testing.assert_allclose(f1, f2, rtol=1e-4, atol=1e-7)


def test_world_wrench_matches_numpy_eq1():
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        for _ in range(20):
            A = rng.normal(size=(6, 6)) * 1e-3
            R = _random_rotation(rng)
            v, w = rng.normal(size=3) * 5, rng.normal(size=3) * 2
            got = drag.xfrc_applied_world(
                drag.MatrixDrag(matrix=jnp.asarray(A)), jnp.asarray(R), jnp.asarray(v), jnp.asarray(w)
            )
            np.testing.assert_allclose(got, _numpy_eq1_world(A, R, v, w), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("name", list(MODELS))
def test_c_reference_float64_drag_matches_the_jax_model(name):
    """The C reference's NumPy drag (c_reference.drag_row_float64) is the JAX model's row in float64,
    with wind, for both models: the reference checks the search's physics, not its own."""
    from mjxdart.reference import c_reference

    rng = np.random.default_rng(3)
    wind = np.array([0.7, -0.4, 0.2])
    with jax.enable_x64(True):
        model = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), MODELS[name])
        model = type(model)(**{**model.__dict__, "wind": jnp.asarray(wind)})
        for _ in range(30):
            R = _random_rotation(rng)
            v, w = rng.normal(size=3) * 6, rng.normal(size=3) * 30
            want = np.asarray(drag.xfrc_applied_world(model, jnp.asarray(R), jnp.asarray(v), jnp.asarray(w)))
            got = c_reference.drag_row_float64(model, R, v, w)
            assert got.dtype == np.float64 and got.shape == (6,)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


_pos = st.floats(0.0, 10.0, allow_nan=False)
_vec = st.lists(st.floats(-20, 20, allow_nan=False), min_size=6, max_size=6)


@settings(max_examples=200, deadline=None)
@given(rho=_pos, ca=_pos, cn=_pos, l=st.floats(-0.2, 0.2), rr=_pos, V=_vec)
def test_weathervane_is_dissipative(rho, ca, cn, l, rr, V):
    p = drag.WeathervaneDrag(
        air_density=rho, axial_area=ca * 1e-3, normal_area=cn * 1e-3, cp_offset=l, roll_radius=rr * 1e-2
    )
    with jax.enable_x64(True):
        assert float(drag.drag_power(p, jnp.asarray(V, jnp.float64))) <= 1e-12


@settings(max_examples=200, deadline=None)
@given(d=st.lists(_pos, min_size=6, max_size=6), V=_vec)
def test_eq1_with_nonpositive_diagonal_is_dissipative(d, V):
    with jax.enable_x64(True):
        p = drag.MatrixDrag(matrix=-jnp.diag(jnp.asarray(d, jnp.float64)))
        assert float(drag.drag_power(p, jnp.asarray(V, jnp.float64))) <= 1e-12


def test_matched_eq1_can_do_positive_work():
    """The CP coupling without the CP's rotational velocity is not passive: a documented limitation."""
    A = drag.paper_matrix_from_weathervane(drag.WeathervaneDrag())
    V = jnp.array([-200.0, 0.0, 0.0, 0.0, 1.0, 0.0])  # fast pitch rate, slow cross-flow
    assert float(drag.drag_power(A, V)) > 0.0


def _launch(speed, aoa_deg=0.0, yaw_plane=True, elevation_deg=0.0):
    el = np.deg2rad(elevation_deg)
    vel = speed * np.array([np.cos(el), 0.0, np.sin(el)])
    a = np.deg2rad(aoa_deg)
    axis = np.array([np.cos(el) * np.cos(a), np.sin(a), np.sin(el) * np.cos(a)]) if yaw_plane else vel
    body = flight.DartBody()
    return body, flight.state_from_tip_velocity(body, jnp.array([0.0, 0.0, 1.5]), jnp.asarray(axis), jnp.asarray(vel))


def test_zero_drag_is_the_vacuum_parabola():
    with jax.enable_x64(True):
        body, s0 = _launch(6.0, elevation_deg=12.0)
        s0 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), s0)
        board = board_mod.facing_robot([2.4, 0.0, 1.5])
        res = flight.simulate_flight(body, drag.no_drag(), board, s0, dt=1e-3, horizon=1.0, record_path=True)
        ref = flight.vacuum_hit(body, board, s0)
        assert bool(res.crossed) and bool(ref.crossed)
        assert float(jnp.linalg.norm(res.hit_world - ref.hit_world)) <= 1e-4
        assert abs(float(res.time - ref.time)) <= 1e-5
        t = np.arange(res.path.shape[0]) * 1e-3
        closed = (
            np.asarray(s0.pos)[None]
            + np.asarray(s0.vel)[None] * t[:, None]
            + 0.5 * flight.GRAVITY[None] * t[:, None] ** 2
        )
        n = int(float(res.time) / 1e-3)
        assert np.max(np.linalg.norm(np.asarray(res.path[:n]) - closed[:n], axis=1)) <= 1e-4


def _signed_yaw_aoa(states):
    R = jax.vmap(flight.quat_to_mat)(states.quat)
    axis = np.asarray(R[:, :, 2])
    v = np.asarray(states.vel)
    vh = v / np.linalg.norm(v, axis=1, keepdims=True)
    return np.arcsin(np.clip(np.cross(vh, axis)[:, 2], -1, 1))  # rotation of axis about world z


def pitch_wavelength_and_damping(states, dt):
    """(wavelength m, damping ratio) of the yaw-plane angle of attack against distance flown."""
    aoa = _signed_yaw_aoa(states)
    v = np.linalg.norm(np.asarray(states.vel), axis=1)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    zc = np.nonzero(np.sign(aoa[1:]) != np.sign(aoa[:-1]))[0]
    zs = s[zc] + (s[zc + 1] - s[zc]) * aoa[zc] / (aoa[zc] - aoa[zc + 1])
    wavelength = 2 * np.mean(np.diff(zs))
    peaks = [np.max(np.abs(aoa[zc[i] : zc[i + 1] + 1])) for i in range(len(zc) - 1)]
    delta = np.mean(np.log(np.array(peaks[:-1]) / np.array(peaks[1:]))) * 2  # per full cycle
    return wavelength, delta / np.sqrt(4 * np.pi**2 + delta**2), aoa


def test_weathervane_wavelength_and_decay():
    model = drag.WeathervaneDrag()
    sim = jax.jit(lambda s: flight.flight_series(flight.DartBody(), model, s, 1e-3, 1500))
    results = {}
    for speed in (4.0, 6.0, 8.0):
        _, s0 = _launch(speed, aoa_deg=10.0)
        states = sim(s0)
        lam, zeta, aoa = pitch_wavelength_and_damping(states, 1e-3)
        results[speed] = lam
        assert abs(aoa[0]) == pytest.approx(np.deg2rad(10.0), rel=1e-3)
        assert np.max(np.abs(aoa[-300:])) < 0.5 * np.deg2rad(10.0)  # aligns with its velocity
        assert 0.0 < zeta < 1.0  # decaying oscillation
        assert 1.5 <= lam <= 3.0
    assert abs(results[8.0] - results[4.0]) / results[6.0] <= 0.10


def test_flight_stopped_at_crossing_is_the_full_horizon_scan():
    """The while loop that ends once every lane has crossed gives the scan's results, lane for lane:
    three speeds (different crossing steps) and a slow lob that never reaches the board (runs the
    whole horizon in both)."""
    board = board_mod.facing_robot([2.37, 0.0, 1.5])
    lanes = [_launch(v, aoa_deg=5.0, elevation_deg=e)[1] for v, e in ((4.0, 25.0), (6.0, 15.0), (9.0, 5.0), (1.0, 80.0))]
    states = jax.tree.map(lambda *x: jnp.stack(x), *lanes)
    body = flight.DartBody()

    def run(stop):
        f = lambda s: flight.simulate_flight(body, drag.WeathervaneDrag(), board, s, stop_at_crossing=stop)  # noqa: E731
        return jax.jit(jax.vmap(f))(states)

    scan, early = run(False), run(True)
    assert list(np.asarray(scan.crossed)) == [True, True, True, False]
    for name in ("crossed", "time", "hit_world", "hit_board", "quat", "vel", "angle_of_attack"):
        np.testing.assert_allclose(np.asarray(getattr(early, name)), np.asarray(getattr(scan, name)), rtol=0, atol=1e-6, err_msg=name)
    with pytest.raises(ValueError, match="record_path"):
        flight.simulate_flight(body, drag.no_drag(), board, lanes[0], record_path=True, stop_at_crossing=True)


def test_range_loss_is_centimetres_not_decimetres():
    """Straight 6 m/s throw over 2.37 m: drag lowers the hit by a few cm at most (the seed's was tens)."""
    board = board_mod.facing_robot([2.37, 0.0, 1.5])
    body, s0 = _launch(6.0, elevation_deg=15.0)
    vac = flight.simulate_flight(body, drag.no_drag(), board, s0)
    wv = flight.simulate_flight(body, drag.WeathervaneDrag(), board, s0)
    textbook = flight.simulate_flight(body, drag.paper_textbook_matrix(), board, s0)
    loss = float(vac.hit_world[2] - wv.hit_world[2])
    print(
        f"hit drop from drag over 2.37 m at 6 m/s: weathervane {loss * 100:.2f} cm, "
        f"textbook Eq.(1) {float(vac.hit_world[2] - textbook.hit_world[2]) * 100:.2f} cm"
    )
    assert 0.0 < loss < 0.05


def test_drag_in_mjx_matches_c_mujoco_xfrc():
    """Dart-only MJX with drag.apply_to_data before every step vs C MuJoCo with a NumPy drag (x64).

    Euler integrator: with implicitfast, MJX and C MuJoCo already differ for a free spinning dart
    WITHOUT drag (measured 1.8e-4 in qpos after 200 steps), which would hide a frame error here.
    """
    from mujoco import mjx

    m = scene_mod.load_dart_only_model()
    m.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    A = drag.paper_matrix_from_weathervane(drag.WeathervaneDrag()).matrix
    d = mujoco.MjData(m)
    d.qpos[:3] = [0, 0, 1.5]
    d.qpos[3:7] = [np.cos(0.1), 0, np.sin(0.1), 0]
    d.qvel[:] = [6.0, 0.3, 1.0, 0.5, -2.0, 3.0]
    with jax.enable_x64(True):
        mx = mjx.put_model(m)
        dx = mjx.put_data(m, d)
        model = drag.MatrixDrag(matrix=jnp.asarray(A))
        step = jax.jit(lambda dx: mjx.step(mx, drag.apply_to_data(model, dx, 1, 0, 0)))
        for _ in range(200):
            dx = step(dx)
            mujoco.mj_kinematics(m, d)
            R = d.xmat[1].reshape(3, 3)
            d.xfrc_applied[1] = _numpy_eq1_world(A, R, d.qvel[:3], d.qvel[3:])
            mujoco.mj_step(m, d)
        assert np.max(np.abs(np.asarray(dx.qpos) - d.qpos)) <= 1e-11
        assert np.max(np.abs(np.asarray(dx.qvel) - d.qvel)) <= 1e-10


def test_drag_is_differentiable_and_vmaps():
    model = drag.WeathervaneDrag()
    V = jnp.array([0.1, -0.2, 3.0, 0.3, -0.4, 6.0])
    g = jax.grad(lambda V: jnp.sum(drag.wrench(model, V) ** 2))(V)
    assert np.all(np.isfinite(g))
    out = jax.vmap(lambda V: drag.wrench(model, V))(jnp.tile(V, (5, 1)))
    assert out.shape == (5, 6)
