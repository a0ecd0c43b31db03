"""A per-lane while loop whose batch finishes its slow lanes on a gathered sub-batch.

Under `jax.vmap` a `lax.while_loop` runs until its slowest lane stops, and every lane pays for every
iteration (the finished ones are masked, not skipped). Where most lanes stop after one or two
iterations and a few run on, that lockstep costs the batch the few's count. The full-scene step's
Newton solve is such a loop: at the 1/8 ms step ~80 % of a lane's solves take one iteration and ~1 %
three or more (docs/converged-physics.md, "Fewer Newton iterations"), so a batch of 32768 lanes runs
the slowest lane's three or four on nearly every step.

`while_loop(cond, body, init, aux, policy)` is `lax.while_loop(lambda c: cond(aux, c), lambda c:
body(aux, c), init)` for ONE lane. Vmapped over a batch of at least `policy.min_lanes`, it runs the
whole batch in lockstep for at most `policy.lockstep` iterations, then in rounds: each round gathers
up to ceil(policy.round_share * batch) of the lanes still running (`jnp.nonzero` with a fixed size),
runs that sub-batch's loop to its own stop and scatters it back, until no lane runs. Each lane goes
through the same iterations with the same operations as in the plain loop, so its result is the
plain loop's (to the rounding of a different fusion; tests/test_straggler_loop.py).

On a GPU every iteration of a `lax.while_loop` copies its predicate to the host and waits for it
before the next iteration is launched, so the device idles for a round trip per iteration. Two
options trade that for masked work: `unrolled` writes the lockstep iterations out as straight-line
code (every lane pays all of them, even where the whole batch stopped earlier), and
`round_iterations=k` runs each round k masked iterations, straight-line, then gathers the lanes
still running again (one predicate per round instead of one per iteration). Either way each lane's
iterates are the plain loop's. On one H100 at 32768 lanes those round trips were ~2 % of the
full-scene step (the device busy 98 % of it; benchmarks/README.md), so the default keeps the while
loops; the options are there to measure where launches weigh more (smaller batches, other loops).

Semantics the rule relies on: `cond` and `body` are pure per-lane functions; a lane whose `cond` is
False is left as it is (gathering it again, as the fixed-size gather's filler does, changes nothing).
Everything per-lane that they read goes through `init` and `aux`: `custom_vmap` requires the values
they close over to be unbatched (newton.solve passes the model and the data as `aux`). Smaller
batches run the plain vmapped loop.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class StragglerPolicy:
    """How a vmapped batch runs a per-lane while loop (module docstring).

    Attributes:
      lockstep: iterations the whole batch runs together before the rounds begin (>= 1).
      round_share: the fraction of the batch's lanes one round gathers (0 < round_share <= 1).
      min_lanes: batches of fewer lanes run the plain lockstep loop (>= 1): a round's gather and
        scatter cost more than they save where every iteration is launch-bound (a search's 16-32
        lanes), and they lengthen the compile.
      unrolled: the lockstep iterations as straight-line masked code instead of a capped while loop
        (no predicate read back by the host; the batch always pays `lockstep` iterations).
      round_iterations: None: each round runs its sub-batch's loop to its own stop; k >= 1: each
        round runs k masked iterations, straight-line, and the rounds go on while any lane runs.
      first_round_share: the first round's share of the batch, where it differs from round_share
        (None: the same): a wide first round, then narrow ones, for a loop where many lanes need
        one iteration more than the lockstep and few need several. For the Newton solve at 1/8 ms
        (1 lockstep, 1/4 then 1/32, one iteration a round) it was 0.87x the default on one H100.
    """

    lockstep: int = 2
    round_share: float = 1 / 16
    min_lanes: int = 1024
    unrolled: bool = False
    round_iterations: int | None = None
    first_round_share: float | None = None

    def __post_init__(self):
        if not isinstance(self.lockstep, int) or isinstance(self.lockstep, bool) or self.lockstep < 1:
            raise ValueError(f"StragglerPolicy.lockstep: {self.lockstep!r}, allowed an integer >= 1")
        if not isinstance(self.round_share, (int, float)) or not 0.0 < self.round_share <= 1.0:
            raise ValueError(f"StragglerPolicy.round_share: {self.round_share!r}, allowed 0 < round_share <= 1")
        if not isinstance(self.min_lanes, int) or isinstance(self.min_lanes, bool) or self.min_lanes < 1:
            raise ValueError(f"StragglerPolicy.min_lanes: {self.min_lanes!r}, allowed an integer >= 1")
        if not isinstance(self.unrolled, bool):
            raise ValueError(f"StragglerPolicy.unrolled: {self.unrolled!r}, allowed True or False")
        first = self.first_round_share
        if first is not None and (not isinstance(first, (int, float)) or not 0.0 < first <= 1.0):
            raise ValueError(f"StragglerPolicy.first_round_share: {first!r}, allowed None or 0 < share <= 1")
        k = self.round_iterations
        if k is not None and (not isinstance(k, int) or isinstance(k, bool) or k < 1):
            raise ValueError(f"StragglerPolicy.round_iterations: {k!r}, allowed None or an integer >= 1")

    def round_lanes(self, batch: int, first: bool = False) -> int:
        """Lanes one round (first: the first round) gathers from a batch of `batch` (1 .. batch)."""
        share = self.first_round_share if first and self.first_round_share is not None else self.round_share
        return max(1, min(batch, math.ceil(share * batch)))


def while_loop(cond: Callable[[Any, Any], jax.Array], body: Callable[[Any, Any], Any], init: Any, aux: Any,
               policy: StragglerPolicy | None) -> Any:  # fmt: skip
    """`lax.while_loop` of one lane: iterate c = body(aux, c) while cond(aux, c) (a scalar bool).

    Args:
      cond, body: per-lane functions of (aux, carry); body returns a carry of init's structure.
      init: the lane's first carry (a pytree of arrays).
      aux: the lane's read-only inputs (a pytree of arrays; under vmap each leaf batched or not).
      policy: how a vmapped batch runs the loop (StragglerPolicy); None: the plain lockstep loop.
    Returns:
      The carry where cond first holds False, as lax.while_loop's.
    """

    def plain(init, aux):
        return jax.lax.while_loop(lambda c: cond(aux, c), lambda c: body(aux, c), init)

    def masked(init, aux, iterations: int):  # `iterations` of the loop, straight-line, a stopped lane kept
        c = init
        for _ in range(iterations):
            go = cond(aux, c)
            c = jax.tree.map(lambda new, old, go=go: jnp.where(go, new, old), body(aux, c), c)
        return c

    if policy is None:
        return plain(init, aux)
    looped = jax.custom_batching.custom_vmap(plain)

    @looped.def_vmap
    def _batched(batch: int, in_batched: list, init, aux):
        init_axes, aux_axes = (jax.tree.map(lambda b: 0 if b else None, t) for t in in_batched)
        if batch < policy.min_lanes:
            out = jax.vmap(plain, in_axes=(init_axes, aux_axes))(init, aux)
            return out, jax.tree.map(lambda _: True, out)
        init = jax.tree.map(lambda x, b: x if b else jnp.broadcast_to(x, (batch, *jnp.shape(x))), init, in_batched[0])
        running = jax.vmap(cond, in_axes=(aux_axes, 0))

        def first(init, aux):  # the first policy.lockstep iterations of a lane (vmapped: every lane at once)
            if policy.unrolled:
                return masked(init, aux, policy.lockstep)
            capped = lambda kc: (kc[0] < policy.lockstep) & cond(aux, kc[1])  # noqa: E731
            return jax.lax.while_loop(capped, lambda kc: (kc[0] + 1, body(aux, kc[1])), (jnp.zeros((), jnp.int32), init))[1]

        def to_stop(init, aux):  # one gathered lane's round: to its stop, or round_iterations of it
            if policy.round_iterations is None:
                return plain(init, aux)
            return masked(init, aux, policy.round_iterations)

        c = jax.vmap(first, in_axes=(0, aux_axes))(init, aux)

        def one_round(c, n):  # the first n running lanes (filled with lane 0), each through to_stop
            idx = jnp.nonzero(running(aux, c), size=n, fill_value=0)[0]
            sub_aux = jax.tree.map(lambda x, b: x[idx] if b else x, aux, in_batched[1])
            sub = jax.vmap(to_stop, in_axes=(0, aux_axes))(jax.tree.map(lambda x: x[idx], c), sub_aux)
            return jax.tree.map(lambda x, s: x.at[idx].set(s), c, sub)

        n = policy.round_lanes(batch)
        if policy.first_round_share is not None:  # the first round apart, at its own width
            c = jax.lax.cond(jnp.any(running(aux, c)), lambda c: one_round(c, policy.round_lanes(batch, True)),
                             lambda c: c, c)  # fmt: skip
        out = jax.lax.while_loop(lambda c: jnp.any(running(aux, c)), lambda c: one_round(c, n), c)
        return out, jax.tree.map(lambda _: True, out)

    return looped(init, aux)
