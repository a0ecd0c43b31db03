"""The regulation dartboard: its pose in the world, board coordinates, and scoring of a hit point.

Board frame: origin at the bull on the face plane; +z out of the face toward the thrower; +y up
(toward the 20); +x to the thrower's right. A pose is a `BoardPose` pytree (centre (3,) m, rot (3, 3)
whose columns are the board axes in the world), so it batches with `jax.vmap` like any other input.

Scoring radii (m) and sector order are the regulation figures: inner bull 6.35 mm, outer bull 15.9 mm,
treble ring 99-107 mm, double ring 162-170 mm, sectors clockwise from the top
20 1 18 4 13 6 10 15 2 17 3 19 7 16 8 11 14 9 12 5, 18 degrees each, 20 centred on the vertical.
Wire width is ignored (a point on a boundary scores the outer region's inner neighbour, see `score`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

INNER_BULL_R = 0.00635
OUTER_BULL_R = 0.0159
TREBLE_INNER_R = 0.099
TREBLE_OUTER_R = 0.107
DOUBLE_INNER_R = 0.162
DOUBLE_OUTER_R = 0.170
BOARD_RADIUS = 0.2255  # 451 mm face
SECTORS = np.array([20, 1, 18, 4, 13, 6, 10, 15, 2, 17, 3, 19, 7, 16, 8, 11, 14, 9, 12, 5], dtype=np.int32)

# Ring codes of `score`.
MISS, SINGLE, DOUBLE, TREBLE, OUTER_BULL, INNER_BULL = 0, 1, 2, 3, 4, 5
RING_NAMES = {
    MISS: "miss",
    SINGLE: "single",
    DOUBLE: "double",
    TREBLE: "treble",
    OUTER_BULL: "outer bull",
    INNER_BULL: "inner bull",
}

# The seed paper's setup: 2 m in front of the robot, 0.3 m to its right, centre 1.5 m high.
DEFAULT_CENTRE = (2.0, -0.3, 1.5)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BoardPose:
    """Pose of the board face.

    Attributes:
      centre: (..., 3) bull position in the world, m.
      rot: (..., 3, 3) board-to-world rotation; columns are board x (right), y (up), z (normal).
    """

    centre: jax.Array
    rot: jax.Array

    @property
    def normal(self) -> jax.Array:
        """(..., 3) unit face normal, pointing toward the thrower."""
        return self.rot[..., :, 2]


def facing_robot(centre, base=(0.0, 0.0)) -> BoardPose:
    """A vertical board at `centre` (3,) m whose face looks horizontally back at the robot base (x, y)."""
    c = np.asarray(centre, dtype=np.float64)
    to_robot = np.array([base[0] - c[0], base[1] - c[1], 0.0])
    n = np.linalg.norm(to_robot)
    if n < 1e-9:
        raise ValueError(f"board centre {c.tolist()} is above the robot base: no facing direction")
    z = to_robot / n
    y = np.array([0.0, 0.0, 1.0])
    x = np.cross(y, z)
    return BoardPose(centre=c, rot=np.column_stack([x, y, z]))


def default_board() -> BoardPose:
    """The seed paper's board: face centre (2.0, -0.3, 1.5), facing straight back along -x."""
    rot = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
    return BoardPose(centre=np.array(DEFAULT_CENTRE, dtype=np.float64), rot=rot)


def board_at(centre) -> BoardPose:
    """The board at `centre` (3,) m as the CLI and the experiments place it: the seed paper's board
    (facing straight back along -x) at DEFAULT_CENTRE, else a board facing the robot base."""
    c = tuple(float(x) for x in centre)
    return default_board() if c == tuple(DEFAULT_CENTRE) else facing_robot(c)


def as_device(board: BoardPose) -> BoardPose:
    """The board as jax arrays of the default float dtype (float32, or float64 under x64), whatever
    the input's dtypes: every board then has the same avals, so a new target reuses compiled programs
    (an int rotation matrix, as the default board once had, recompiled the NLP and the rollout)."""
    cast = lambda x: jnp.asarray(np.asarray(x, dtype=np.float64))  # noqa: E731
    return BoardPose(centre=cast(board.centre), rot=cast(board.rot))


def board_quat(board: BoardPose) -> np.ndarray:
    """(4,) w x y z quaternion of the board frame, for mjx.Data.mocap_quat (host-side)."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(board.rot, dtype=np.float64).reshape(9))
    return q


def to_board(board: BoardPose, point_world: jax.Array) -> jax.Array:
    """(3,) board coordinates (x right, y up, z out of the face) of a world point, m."""
    return board.rot.T @ (point_world - board.centre)


def signed_distance(board: BoardPose, point_world: jax.Array) -> jax.Array:
    """Distance (m) of a point in front of the face plane (> 0 on the thrower's side)."""
    return jnp.dot(board.normal, point_world - board.centre)


def score(hit_xy: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Scores a hit at board coordinates hit_xy (2,) m.

    Returns:
      points: int32, the score (0 for a miss, 25 outer bull, 50 inner bull).
      sector: int32, 1-20, 25 for a bull, 0 for a miss.
      ring: int32, one of MISS, SINGLE, DOUBLE, TREBLE, OUTER_BULL, INNER_BULL.
    A radius exactly on a ring boundary counts as the inner region (r <= boundary); an angle exactly
    on a wire goes to the sector clockwise of it.
    """
    x, y = hit_xy[0], hit_xy[1]
    r = jnp.sqrt(x**2 + y**2)
    clockwise_from_top = jnp.mod(jnp.degrees(jnp.arctan2(x, y)) + 9.0, 360.0)
    sector = jnp.asarray(SECTORS)[jnp.clip(jnp.floor(clockwise_from_top / 18.0).astype(jnp.int32), 0, 19)]
    ring = jnp.select(
        [
            r <= INNER_BULL_R,
            r <= OUTER_BULL_R,
            r <= TREBLE_INNER_R,
            r <= TREBLE_OUTER_R,
            r <= DOUBLE_INNER_R,
            r <= DOUBLE_OUTER_R,
        ],
        [INNER_BULL, OUTER_BULL, SINGLE, TREBLE, SINGLE, DOUBLE],
        MISS,
    )
    finite = jnp.isfinite(r)
    ring = jnp.where(finite, ring, MISS).astype(jnp.int32)
    multiplier = jnp.select([ring == DOUBLE, ring == TREBLE, ring == SINGLE], [2, 3, 1], 0)
    points = jnp.select([ring == INNER_BULL, ring == OUTER_BULL], [50, 25], multiplier * sector)
    sector_out = jnp.select([ring == MISS, ring >= OUTER_BULL], [0, 25], sector)
    return points.astype(jnp.int32), sector_out.astype(jnp.int32), ring


def describe(points: int, sector: int, ring: int) -> str:
    """Human-readable score, e.g. 'T20 (60)', 'inner bull (50)', 'miss'."""
    ring = int(ring)
    if ring == MISS:
        return "miss"
    if ring in (INNER_BULL, OUTER_BULL):
        return f"{RING_NAMES[ring]} ({int(points)})"
    prefix = {SINGLE: "S", DOUBLE: "D", TREBLE: "T"}[ring]
    return f"{prefix}{int(sector)} ({int(points)})"
