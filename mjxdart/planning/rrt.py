"""RRT* in configuration space (the seed paper's second trajectory method), as a bounded CPU baseline.

The paper's RRT* ran out of memory and produced sudden turns before the release. This one keeps the
tree in preallocated arrays of `max_nodes` (memory is O(max_nodes * dim), fixed before the search
starts), samples the goal with probability `goal_bias`, and rewires within the shrinking RRT* radius.
Edges are checked by sampling at `edge_step` spacing with a user `valid(q_batch) -> bool array`
callback. All edges one iteration needs (the extension, then every candidate parent, then every
rewire) go to the callback as one batch each, padded to a power-of-two length, so a jitted JAX
check (mjxdart.physics.collision) is called at most three times per new node and compiles a handful of
shapes, not one call per edge.

`plan(...)` returns an RRTResult with the path (K, dim) from start to goal, its length, the tree size
and the planning time; `found` is False when max_nodes were spent without reaching the goal.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np


@dataclasses.dataclass(frozen=True)
class RRTResult:
    """found: bool; path: (K, dim) rad (empty if not found); length: rad (inf if not found);
    nodes: tree size used; seconds: wall time; memory_bytes: size of the preallocated tree arrays."""

    found: bool
    path: np.ndarray
    length: float
    nodes: int
    seconds: float
    memory_bytes: int


def _edges_ok(valid, a: np.ndarray, b: np.ndarray, step: float) -> np.ndarray:
    """(E,) bool: is every point at <= `step` spacing on each segment a[e] -> b[e] (E, dim) valid?

    One `valid` call for all E edges; the batch is padded (with a[0]) to a power of two >= 8."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    if len(a) == 0:
        return np.zeros(0, bool)
    counts = np.maximum(2, np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(int) + 1)
    pts = np.concatenate([a[e] + np.linspace(0.0, 1.0, c)[:, None] * (b[e] - a[e]) for e, c in enumerate(counts)])
    size = max(8, 1 << int(np.ceil(np.log2(len(pts)))))
    padded = np.concatenate([pts, np.repeat(a[:1], size - len(pts), axis=0)])
    ok = np.asarray(valid(padded), bool)[: len(pts)]
    return np.logical_and.reduceat(ok, np.concatenate([[0], np.cumsum(counts)[:-1]]))


def plan(
    start: np.ndarray,
    goal: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    valid,
    rng: np.random.Generator,
    max_nodes: int = 2000,
    step: float = 0.3,
    goal_bias: float = 0.1,
    edge_step: float = 0.05,
    gamma: float = 2.0,
    goal_tol: float = 1e-9,
) -> RRTResult:
    """RRT* from start to goal inside the box [lower, upper] (dim,), steering at most `step` per edge."""
    t0 = time.perf_counter()
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    dim = start.size
    nodes = np.zeros((max_nodes, dim))
    parent = np.full(max_nodes, -1, np.int64)
    cost = np.full(max_nodes, np.inf)
    memory = nodes.nbytes + parent.nbytes + cost.nbytes
    nodes[0], cost[0] = start, 0.0
    n = 1
    goal_node = -1
    if not bool(np.all(valid(start[None]))) or not bool(np.all(valid(goal[None]))):
        return RRTResult(False, np.zeros((0, dim)), np.inf, n, time.perf_counter() - t0, memory)
    while n < max_nodes:
        x = goal if rng.uniform() < goal_bias else rng.uniform(lower, upper)
        d = np.linalg.norm(nodes[:n] - x, axis=1)
        near_i = int(np.argmin(d))
        direction = x - nodes[near_i]
        dist = float(d[near_i])
        new = x if dist <= step else nodes[near_i] + direction * (step / dist)
        if not _edges_ok(valid, nodes[near_i], new, edge_step)[0]:
            continue
        radius = min(step * 1.5, gamma * (np.log(n + 1) / (n + 1)) ** (1.0 / dim) * np.linalg.norm(upper - lower))
        dn = np.linalg.norm(nodes[:n] - new, axis=1)
        near = np.nonzero(dn <= max(radius, 1e-12))[0]
        best, best_cost = near_i, cost[near_i] + np.linalg.norm(new - nodes[near_i])
        cand = near[(near != near_i) & (cost[near] + dn[near] < best_cost)]  # cheaper parents, one batched check
        if cand.size:
            cand = cand[_edges_ok(valid, nodes[cand], np.broadcast_to(new, (cand.size, dim)), edge_step)]
        if cand.size:
            best = int(cand[np.argmin(cost[cand] + dn[cand])])
            best_cost = cost[best] + dn[best]
        nodes[n], parent[n], cost[n] = new, best, best_cost
        rew = near[best_cost + dn[near] < cost[near]]  # rewire, one batched check
        if rew.size:
            rew = rew[_edges_ok(valid, np.broadcast_to(new, (rew.size, dim)), nodes[rew], edge_step)]
            parent[rew], cost[rew] = n, best_cost + dn[rew]
        if np.linalg.norm(new - goal) <= goal_tol and (goal_node < 0 or best_cost < cost[goal_node]):
            goal_node = n
        n += 1
        if goal_node >= 0 and n >= min(max_nodes, 4 * goal_node + 50):
            break  # found; a little extra rewiring, then stop (the bound is the node budget)
    if goal_node < 0:
        return RRTResult(False, np.zeros((0, dim)), np.inf, n, time.perf_counter() - t0, memory)
    path, i = [], goal_node
    while i >= 0:
        path.append(nodes[i])
        i = parent[i]
    path = np.array(path[::-1])
    length = float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
    return RRTResult(True, path, length, n, time.perf_counter() - t0, memory)
