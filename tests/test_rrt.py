"""RRT* finds a detour around a wall within its fixed memory, and fails honestly when there is none."""

import numpy as np

from mjxdart.planning import rrt


def _wall(gap: bool):
    """Valid unless inside the wall x in [0.45, 0.55], y < 0.8 (or the whole height without a gap)."""

    def valid(q):
        q = np.atleast_2d(q)
        inside = (q[:, 0] > 0.45) & (q[:, 0] < 0.55) & ((q[:, 1] < 0.8) | (not gap))
        return ~inside

    return valid


def test_detour_around_a_wall():
    start, goal = np.array([0.1, 0.1]), np.array([0.9, 0.1])
    r = rrt.plan(start, goal, np.zeros(2), np.ones(2), _wall(True), np.random.default_rng(0), max_nodes=1500, step=0.1)
    assert r.found
    np.testing.assert_allclose(r.path[0], start)
    np.testing.assert_allclose(r.path[-1], goal)
    assert np.max(r.path[:, 1]) >= 0.8  # it went over the wall through the gap
    assert np.all(_wall(True)(r.path))
    assert r.length >= 2 * np.hypot(0.4, 0.7) - 1e-9  # no shorter than the straight lines via the gap's corner
    assert r.nodes <= 1500 and r.memory_bytes <= 1500 * (2 * 8 + 8 + 8)


def test_no_path_is_reported_not_invented():
    r = rrt.plan(np.array([0.1, 0.1]), np.array([0.9, 0.1]), np.zeros(2), np.ones(2), _wall(False),
                 np.random.default_rng(0), max_nodes=300, step=0.1)  # fmt: skip
    assert not r.found and np.isinf(r.length) and r.nodes == 300


def test_batched_edge_check_matches_one_edge_at_a_time():
    rng = np.random.default_rng(1)
    a, b = rng.uniform(0, 1, (40, 2)), rng.uniform(0, 1, (40, 2))
    valid = _wall(True)
    one_by_one = [bool(np.all(valid(x + np.linspace(0, 1, max(2, int(np.ceil(np.linalg.norm(y - x) / 0.05)) + 1))[:, None] * (y - x))))
                  for x, y in zip(a, b, strict=True)]  # fmt: skip
    np.testing.assert_array_equal(rrt._edges_ok(valid, a, b, 0.05), one_by_one)
    assert 0 < sum(one_by_one) < 40  # both outcomes occur
