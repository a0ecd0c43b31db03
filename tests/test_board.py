"""Regulation scoring on known points, and board frames."""

import jax.numpy as jnp
import numpy as np
import pytest

from mjxdart.physics import board


def _at(r, deg_clockwise_from_top):
    a = np.deg2rad(deg_clockwise_from_top)
    return jnp.array([r * np.sin(a), r * np.cos(a)])


@pytest.mark.parametrize(
    ("xy", "points", "sector", "ring"),
    [
        (jnp.array([0.0, 0.0]), 50, 25, board.INNER_BULL),
        (jnp.array([0.0, 0.010]), 25, 25, board.OUTER_BULL),
        (jnp.array([0.0, 0.103]), 60, 20, board.TREBLE),  # T20
        (jnp.array([0.0, 0.166]), 40, 20, board.DOUBLE),  # D20
        (jnp.array([0.0, 0.050]), 20, 20, board.SINGLE),
        (_at(0.05, 9.0), 1, 1, board.SINGLE),  # on the 20/1 wire: the sector clockwise of it
        (_at(0.05, 8.9), 20, 20, board.SINGLE),
        (_at(0.05, -9.0), 20, 20, board.SINGLE),  # the 5/20 wire
        (_at(0.05, -9.1), 5, 5, board.SINGLE),
        (jnp.array([0.05, 0.0]), 6, 6, board.SINGLE),  # 3 o'clock
        (jnp.array([0.0, -0.05]), 3, 3, board.SINGLE),  # 6 o'clock
        (jnp.array([-0.05, 0.0]), 11, 11, board.SINGLE),  # 9 o'clock
        (_at(0.103, 36.0), 54, 18, board.TREBLE),  # T18, centred 36 deg clockwise
        (jnp.array([0.0, 0.171]), 0, 0, board.MISS),  # outside the double ring
        (jnp.array([jnp.inf, 0.0]), 0, 0, board.MISS),
        (jnp.array([jnp.nan, 0.0]), 0, 0, board.MISS),
    ],
)
def test_score_known_points(xy, points, sector, ring):
    p, s, r = board.score(xy)
    assert (int(p), int(s), int(r)) == (points, sector, ring)


def test_describe():
    assert board.describe(60, 20, board.TREBLE) == "T20 (60)"
    assert board.describe(0, 0, board.MISS) == "miss"


def test_board_frames():
    b = board.default_board()
    np.testing.assert_allclose(b.rot.T @ b.rot, np.eye(3), atol=1e-12)
    assert np.linalg.det(b.rot) == pytest.approx(1.0)
    # a point 10 cm above the bull and 5 cm to the thrower's right (world -y)
    p = np.array(board.DEFAULT_CENTRE) + np.array([0.0, -0.05, 0.10])
    np.testing.assert_allclose(board.to_board(b, jnp.asarray(p)), [0.05, 0.10, 0.0], atol=1e-6)
    f = board.facing_robot([3.0, 0.0, 1.5])
    np.testing.assert_allclose(f.normal, [-1, 0, 0], atol=1e-12)
    with pytest.raises(ValueError, match="above the robot base"):
        board.facing_robot([0.0, 0.0, 1.0])


def test_every_board_has_the_same_avals_so_a_new_target_does_not_recompile():
    """The default board and any facing_robot board, after board.as_device, have identical avals, and a
    jitted function of the board compiles once for both (the default board's rotation was once an int
    matrix: a new target recompiled the NLP and the rollout)."""
    import jax

    boards = [board.as_device(board.default_board()), board.as_device(board.facing_robot((2.2, -0.5, 1.4))),
              board.as_device(board.BoardPose(centre=[2, 0, 1], rot=np.eye(3, dtype=int)))]  # fmt: skip
    avals = [jax.tree.map(jax.typeof, b) for b in boards]
    assert avals[0] == avals[1] == avals[2]
    f = jax.jit(lambda b: b.rot @ b.centre)
    for b in boards:
        f(b)
    assert f._cache_size() == 1


def test_board_at_places_the_paper_board_at_its_centre_and_faces_the_robot_elsewhere():
    np.testing.assert_array_equal(board.board_at([2, -0.3, 1.5]).rot, board.default_board().rot)
    b = board.board_at((2.2, -0.5, 1.4))
    np.testing.assert_allclose(b.rot, board.facing_robot((2.2, -0.5, 1.4)).rot)
    assert float(b.normal @ (np.array([0.0, 0.0, 1.4]) - b.centre)) > 0  # faces the base
