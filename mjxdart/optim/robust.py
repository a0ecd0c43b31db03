"""Robust throws: a plan's error under execution noise, and CMA-ES that minimises it over full rollouts.

A nominal plan lands where the search put it only if the robot executes it exactly. The robust
objective of a throw is a risk measure of its radial error over noise draws (rollout.ThrowNoise:
gripper-opening timing and delay, relative joint-velocity error), each draw one full MJX rollout:

  risk = mean error over the draws ("mean": the expected error), or the mean of the worst
         (1 - alpha) share of them ("cvar": the tail), + PENALTY x the share of draws that saturate
         a servo or touch the dart again after release, + PENALTY (1 + excess) for a planned ramp
         beyond a limit of the preset (the search's CMA-ES fitness's form, a 20x larger PENALTY); inf if any draw misses the
         board plane or diverges.

`harden` searches x = (q_release (7), v_release (7), open_lead) around a plan with CMA-ES in scaled
coordinates (RobustOptions' sigma_*). Every generation draws `samples` fresh noise keys from its own
key (explicit PRNG keys: the same key reproduces the run) and evaluates every population member on
the same draws (common random numbers: members are ranked on the same noise, so the ranking's
variance is the members' difference, not the draws'). One generation is one batched rollout of
(popsize + 1) x samples throws (the members and the CMA mean). The result is chosen on `validation` draws
that no generation saw (same keys for the plan and each finalist), so what is reported about it
is not the optimiser's own noise: an out-of-sample estimate of the robust objective.

`screen` comes first when the search's lanes are at hand (harden_plan's `lanes`): the search keeps
the lane with the smallest noise-free error, but its lanes turn a timing error into a miss very
differently (lanes all within 5 mm noise-free can differ severalfold in their mean error under 1 ms
timing noise, the kept one not the best; experiments/robust_lanes.py),
so every accurate clean lane is ranked on one generation's draws, and where the best is not the
kept lane it is hardened too, with the same key, and the better of the two runs on their common
validation draws is kept (better_of). On 8 timing nodes the screen does not see the rare
saturating or recontacting draws that random draws find (a few % of the draws, none of the nodes;
experiments/robust_lanes.py --screens), so it ranks on the error alone where those are rare.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.modes import NODE_RULES, OBJECTIVES, NodeRule, RobustObjective
from mjxdart.optim import cmaes
from mjxdart.physics import rollout
from mjxdart.runtime import chunking
from mjxdart.runtime.precision import precise

# m per unit of penalised share (and per limit excess). 20x the search's CMA_PENALTY (0.05 m) on
# purpose: the robust fitness is a mean over draws, so with 0.05 m a member with 1 saturated draw of
# 8 would pay 6 mm and could buy spread with saturations; with 1 m it pays 125 mm, behind every clean
# member at the 10-50 mm a plan's noisy error has (every run in README was measured with it).
PENALTY = 1.0
# harden_plan keeps a finalist only if its noise-free replay in the recording program lands within this
# quantile of its validation draws' errors (verify_by_replay)
REPLAY_QUANTILE = 0.9
# RobustOptions fields added after sweep specs recorded the options, with the value such a spec implies
IMPLIED_BEFORE = {"node_rule": "gauss-hermite"}


@dataclasses.dataclass(frozen=True)
class RobustOptions:
    """Settings of `harden` (host, static).

    Attributes:
      samples: noise draws per member and generation (common to the population).
      popsize: CMA-ES population.
      generations: CMA-ES generations.
      validation: draws (keys no generation used) on which the plan, the best member and the final
        mean are compared to pick the result.
      objective: "mean" (expected radial error) or "cvar" (mean of the worst (1 - alpha) share).
      alpha: the cvar level, 0 <= alpha < 1.
      sigma_q, sigma_v, sigma_lead: initial CMA-ES step per coordinate: release angles rad, release
        speeds rad/s, gripper-open lead s.
      timing_quadrature: harden_plan evaluates the generations' gripper-timing error on `samples`
        Gauss-Hermite nodes (harden's quadrature) instead of random draws (experiments/
        robust_throw.py, 5 seeds, 1 ms noise, 256 test draws: test mean 8.2-11.0 mm against 8.5-18.4
        with random draws; README). The validation stays random.
      screen_lanes: harden_plan, given the search's lanes, first ranks its accurate clean lanes on one
        generation's draws (the quadrature nodes where on); where the least noise-sensitive one is not
        the search's, it is hardened too (same key) and the better run on the validation kept.
      screen_nodes: with the timing quadrature, the screen ranks on this many equal-mass timing nodes
        (equal_mass_nodes: they see narrow windows of flagged openings); 0: on the generations'
        nodes (node_rule). experiments/robust_lanes.py --screens, 3 seeds, 8-16 lanes
        against 256 test draws each: 32 equal-mass nodes estimate a lane's test fitness within a
        median 0.3-7.6 mm (rank correlation 0.99 / 0.71 / 0.97), 8 Gauss-Hermite nodes within
        1.6-38 mm (0.97 / 0.12 / 0.69); README.
      node_rule: the generations' `samples` timing nodes with the timing quadrature: "gauss-hermite"
        (timing_nodes) or "equal-mass" (equal_mass_nodes). experiments/robust_throw.py, 5 seeds, 1 ms
        noise, 256 test draws: test mean 8.4-10.3 mm (Gauss-Hermite) against 8.9-13.5 (equal-mass,
        worse on 4 seeds of 5); README.
    """

    samples: int = 8
    popsize: int = 8
    generations: int = 10
    validation: int = 64
    objective: RobustObjective = "mean"
    alpha: float = 0.75
    sigma_q: float = 2e-3
    sigma_v: float = 2e-2
    sigma_lead: float = 1e-3
    timing_quadrature: bool = True
    screen_lanes: bool = True
    screen_nodes: int = 32
    node_rule: NodeRule = "gauss-hermite"

    def __post_init__(self):
        for name, lo in (("samples", 1), ("popsize", 2), ("generations", 0), ("validation", 1), ("screen_nodes", 0)):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= lo):
                raise ValueError(f"RobustOptions.{name}: {v!r}, allowed an integer >= {lo}")
        if self.node_rule not in NODE_RULES:
            raise ValueError(f"RobustOptions.node_rule: {self.node_rule!r}, allowed {', '.join(NODE_RULES)}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"RobustOptions.objective: {self.objective!r}, allowed {', '.join(OBJECTIVES)}")
        if not 0.0 <= self.alpha < 1.0:
            raise ValueError(f"RobustOptions.alpha: {self.alpha}, allowed 0 <= alpha < 1")
        for name in ("sigma_q", "sigma_v", "sigma_lead"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RobustOptions.{name}: {v}, allowed > 0")

    @property
    def width(self) -> int:
        """Throws per `harden` call: the members and the CMA mean on `samples` draws ((popsize + 1) x
        samples), the one compiled width of the generations, the validation and the lane screen."""
        return (self.popsize + 1) * self.samples

    def spec(self) -> dict:
        """The options as a sweep spec records them: every field, less those added later (IMPLIED_BEFORE)
        where they hold the value a spec written before them implies, so that such a sweep still resumes."""
        return {k: v for k, v in dataclasses.asdict(self).items() if IMPLIED_BEFORE.get(k, object()) != v}

    def scale(self) -> np.ndarray:
        """(15,) the unit of each search coordinate: q (7) rad, v (7) rad/s, open_lead s."""
        return np.concatenate([np.full(7, self.sigma_q), np.full(7, self.sigma_v), [self.sigma_lead]])


def risk(errors, objective: RobustObjective = "mean", alpha: float = 0.75, weights=None) -> np.ndarray:
    """(P, S) radial errors, m -> (P,) risk: the mean over the S draws, or the CVaR_alpha (the mean of
    the ceil((1 - alpha) S) largest). A non-finite draw makes its row inf. weights: None (the draws
    are samples) or (S,) probabilities of quadrature nodes (summing to 1): the weighted mean, or the
    weighted mean of the largest errors that carry the top (1 - alpha) of the probability."""
    e = np.asarray(errors, np.float64)
    if e.ndim != 2:
        raise ValueError(f"errors: shape {e.shape}, expected (P, S)")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective: {objective!r}, allowed {', '.join(OBJECTIVES)}")
    finite = np.all(np.isfinite(e), axis=1)
    e0 = np.where(np.isfinite(e), e, 0.0)
    if weights is None:
        if objective == "mean":
            r = e0.mean(axis=1)
        else:
            n = max(1, math.ceil((1.0 - alpha) * e.shape[1]))
            r = -np.sort(-e0, axis=1)[:, :n].mean(axis=1)
        return np.where(finite, r, np.inf)
    w = np.broadcast_to(np.asarray(weights, np.float64), e.shape)
    if objective == "mean":
        r = (w * e0).sum(axis=1)
    else:  # the top (1 - alpha) of the mass, the boundary node counted by the part of it inside
        order = np.argsort(-e0, axis=1)
        es, ws = np.take_along_axis(e0, order, 1), np.take_along_axis(w, order, 1)
        tail = 1.0 - alpha
        taken = np.clip(tail - (np.cumsum(ws, axis=1) - ws), 0.0, ws)
        r = (taken * es).sum(axis=1) / tail
    return np.where(finite, r, np.inf)


def fitness(results, P: int, S: int, options: RobustOptions, limit_excess=None, weights=None) -> np.ndarray:
    """(P,) robust fitness, m, of P members x S draws of rollout results laid out member-major
    (row p = draws p*S .. p*S + S - 1): risk of the errors (inf where a draw is not valid), + PENALTY x
    the penalised share (saturation or recontact), + PENALTY (1 + excess) where limit_excess (P,) > 0.
    weights: None (samples) or (S,) quadrature probabilities, for the risk and the share alike."""
    err = np.where(np.asarray(results.valid), np.asarray(results.error, np.float64), np.inf).reshape(P, S)
    bad = (np.asarray(results.torque_saturated) | np.asarray(results.contact_after_release)).reshape(P, S)
    share = bad.mean(axis=1) if weights is None else (bad * np.asarray(weights, np.float64)).sum(axis=1)
    f = risk(err, options.objective, options.alpha, weights) + PENALTY * share
    if limit_excess is not None:
        ex = np.asarray(limit_excess, np.float64)
        f = f + np.where(ex > 0, PENALTY * (1.0 + ex), 0.0)
    return f


def noisy_program(scene, chain, cfg: rollout.RolloutConfig, drag, n_steps: int | None = None):
    """jit: (params (B, ...), boards (B, ...), keys (B, 2), noise: rollout.ThrowNoise) -> ThrowResult of
    B noisy rollouts (one draw per key, rollout.simulate_throws). The noise levels are traced: one
    compile serves every level, zero included. harden takes it with the noise bound, e.g.
    `lambda p, b, k: program(p, b, k, noise)`."""
    return jax.jit(lambda p, b, k, nz: rollout.simulate_throws(scene, chain, cfg, p, b, drag, k, nz, n_steps=n_steps))


def _members(base: rollout.trajectory.ThrowParams, X: np.ndarray, S: int):
    """(P*S,) batched params: member p's (q, v, open_lead) = X[p] repeated for its S draws."""
    X = np.repeat(np.asarray(X), S, axis=0)
    wide = rollout.widen(base, len(X))
    dtype = wide.q_release.dtype
    return wide.replace(q_release=jnp.asarray(X[:, :7], dtype), v_release=jnp.asarray(X[:, 7:14], dtype),
                        open_lead=jnp.asarray(X[:, 14], dtype))  # fmt: skip


def _x_of(params) -> np.ndarray:
    return np.concatenate([np.asarray(params.q_release, np.float64), np.asarray(params.v_release, np.float64),
                           [float(params.open_lead)]])  # fmt: skip


def timing_nodes(std: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (n,) s, probabilities (n,)): Gauss-Hermite quadrature of a N(0, std^2) gripper-timing
    error (the n-point rule, exact for polynomials of degree 2n - 1)."""
    x, w = np.polynomial.hermite_e.hermegauss(n)
    return std * x, w / w.sum()


def evaluate(program, base, X: np.ndarray, board, keys: jax.Array, options: RobustOptions, limit_excess=None,
             width: int | None = None, timing=None):  # fmt: skip
    """Robust fitness (P,) and the raw results of members X (P, 15) on the draws `keys` (S, 2), the
    same draws for every member, run `width` throws at a time (None: all P*S at once).
    limit_excess: None or a batched params -> (k,) function.
    timing: None, or (offsets (S,) s, probabilities (S,)) of timing quadrature nodes (timing_nodes):
    draw i then opens the gripper offsets[i] later (open_lead - offsets[i], as rollout.ThrowNoise's
    timing error enters) and weighs probabilities[i]; `program` must then add no timing noise of its
    own (its keys still draw the other noise)."""
    return evaluate_throws(program, _members(base, X, 1), board, keys, options, limit_excess, width, timing)


def evaluate_throws(program, params, board, keys: jax.Array, options: RobustOptions, limit_excess=None,
                    width: int | None = None, timing=None):  # fmt: skip
    """evaluate for P whole throws: params batched (P, ...) ThrowParams (each its own ramp times),
    every throw on the same S draws `keys` (S, 2). Returns (fitness (P,), results of P*S rollouts,
    throw-major)."""
    P, S = int(np.shape(params.q_release)[0]), int(keys.shape[0])
    params = jax.tree.map(lambda a: jnp.broadcast_to(a, (P,)) if jnp.ndim(a) == 0 else a, params)  # scalar fields
    ex = None if limit_excess is None else np.asarray(limit_excess(params))
    params = jax.tree.map(lambda a: jnp.repeat(a, S, axis=0), params)
    weights = None
    if timing is not None:
        offsets, weights = (np.asarray(a, np.float64) for a in timing)
        if offsets.shape != (S,) or weights.shape != (S,):
            raise ValueError(f"timing: {offsets.shape} offsets and {weights.shape} probabilities for {S} draws")
        params = params.replace(open_lead=params.open_lead - jnp.asarray(np.tile(offsets, P), params.open_lead.dtype))
    res = chunking.map_in_chunks(program, width or P * S, params, rollout.widen(board, P * S), jnp.tile(keys, (P, 1)))
    return fitness(res, P, S, options, ex, weights), res


def harden(program, base, board, key: jax.Array, options: RobustOptions = RobustOptions(), limit_excess=None,
           v_max=None, progress=print, quadrature=None, base_name: str = "plan") -> dict:  # fmt: skip
    """CMA-ES on the robust fitness around the throw `base` (rollout.trajectory.ThrowParams of one
    throw; its ramp times are kept), with `program` (p, b, k) -> ThrowResult (noisy_program's with
    the noise bound), always called at the width (popsize + 1) x samples (the members and the CMA
    mean; the validation in chunks of it).

    key: split into the validation keys and one key per generation (ask, then the draws).
    v_max: None or (7,) |release speed| bound, rad/s (members are clipped to it).
    quadrature: None, or (program without the timing noise, timing std s): the generations then
    evaluate every member on options.samples timing nodes of options.node_rule (generation_nodes)
    instead of random timing draws, the same nodes every generation, so CMA-ES ranks on a deterministic
    expectation of the timing error (the other noise still drawn per generation); the validation
    keeps `program`'s random draws of all the noise.
    base_name: the name of `base` among the finalists (a tie keeps it).
    Returns {"params": the chosen ThrowParams, "choice": base_name | "best member" | "final mean",
    "validation": {name: fitness on the validation draws, m}, "history": per-generation dicts
    (mean-member fitness on that generation's draws, best member's, sigma), "rollouts" (throws
    simulated, padding included), "wall_s", "finalists": {name: ThrowParams}, "validation_errors":
    {name: (validation,) radial error of each draw, m, inf where the draw was not valid}}."""
    t0 = time.perf_counter()
    scale = options.scale()
    x0 = _x_of(base)
    dim = len(x0)
    cfg = cmaes.CMAConfig.default(dim, options.popsize)
    state = cmaes.init(jnp.zeros(dim, jnp.float32), 1.0)
    k_val, k_run = jax.random.split(key)
    val_keys = jax.random.split(k_val, options.validation)
    hi = None if v_max is None else np.asarray(v_max, np.float64)
    width = options.width  # one compiled width for the generations and validation

    def to_x(Y):  # scaled coordinates -> (q, v, lead), clipped to the speed bound and lead >= 0
        X = x0 + np.asarray(Y, np.float64) * scale
        if hi is not None:
            X[:, 7:14] = np.clip(X[:, 7:14], -hi, hi)
        X[:, 14] = np.maximum(X[:, 14], 0.0)
        return X

    gen_program, nodes = program, None
    if quadrature is not None and float(quadrature[1]) > 0:
        gen_program, nodes = quadrature[0], generation_nodes(float(quadrature[1]), options)
    best_x, best_f, history = x0[None], np.inf, []
    for g in range(options.generations):
        k_ask, k_draw = jax.random.split(jax.random.fold_in(k_run, g))
        Y = np.asarray(cmaes.ask(cfg, state, k_ask))
        X = to_x(np.concatenate([Y, np.asarray(state.mean)[None]]))  # the members and the current mean
        f, _ = evaluate(gen_program, base, X, board, jax.random.split(k_draw, options.samples), options, limit_excess,
                        width, nodes)  # fmt: skip
        state = cmaes.tell(cfg, state, jnp.asarray(Y, jnp.float32), jnp.asarray(f[:-1], jnp.float32))
        i = int(np.argmin(f[:-1]))
        if f[i] < best_f:
            best_x, best_f = X[i : i + 1], float(f[i])
        history.append({"generation": g + 1, "mean_fitness_m": float(f[-1]), "best_member_m": float(f[i]),
                        "sigma": float(state.sigma)})  # fmt: skip
        over = f"{options.samples} {options.node_rule + ' timing nodes' if nodes is not None else 'draws'}"
        progress(f"robust cma-es {g + 1}/{options.generations}: mean {f[-1] * 1e3:.1f} mm, best member {f[i] * 1e3:.1f} mm "
                 f"({options.objective} over {over}), sigma {float(state.sigma):.3g}")  # fmt: skip
    finalists = {base_name: x0[None], "best member": best_x, "final mean": to_x(np.asarray(state.mean)[None])}
    val, val_errors = {}, {}
    rollouts = options.generations * width + len(finalists) * -(-options.validation // width) * width
    for name, X in finalists.items():
        f, res = evaluate(program, base, X, board, val_keys, options, limit_excess, width)
        val[name] = float(f[0])
        val_errors[name] = np.where(np.asarray(res.valid), np.asarray(res.error, np.float64), np.inf)
    choice = min(val, key=lambda n: (val[n], n != base_name))  # a tie keeps the base
    dtype = jnp.asarray(base.q_release).dtype
    as_params = lambda x: base.replace(q_release=jnp.asarray(x[:7], dtype), v_release=jnp.asarray(x[7:14], dtype),  # noqa: E731
                                       open_lead=float(x[14]))  # fmt: skip
    params = {name: as_params(X[0]) for name, X in finalists.items()}
    progress(f"robust: validation ({options.validation} draws) " + ", ".join(f"{n} {v * 1e3:.1f} mm" for n, v in val.items())
             + f"; keeping the {choice}")  # fmt: skip
    return {"params": params[choice], "choice": choice, "validation": val, "history": history, "rollouts": rollouts,
            "wall_s": time.perf_counter() - t0, "finalists": params, "validation_errors": val_errors}


def better_of(a: dict, b: dict, name: str) -> dict:
    """Two `harden` runs with the same key (so the same validation draws), b's base named `name` ->
    one harden-like dict: the run whose kept throw has the lower validation fitness (a tie keeps
    a's); the validation holds both runs' finalists, b's others prefixed with `name` ("lane 6 best
    member"); rollouts and wall time add up; "history" is a's, "history_b" b's."""
    rename = lambda n: n if n == name else f"{name} {n}"  # noqa: E731
    val = dict(a["validation"])
    clash = set(val) & {rename(n) for n in b["validation"]}
    if clash:
        raise ValueError(f"better_of: finalists {sorted(clash)} in both runs")
    val.update({rename(n): v for n, v in b["validation"].items()})
    take_b = b["validation"][b["choice"]] < a["validation"][a["choice"]]
    merged = {"params": b["params"] if take_b else a["params"], "choice": rename(b["choice"]) if take_b else a["choice"],
              "validation": val, "history": a["history"], "history_b": b["history"],
              "rollouts": a["rollouts"] + b["rollouts"], "wall_s": a["wall_s"] + b["wall_s"]}  # fmt: skip
    for field in ("finalists", "validation_errors"):
        if field in a and field in b:
            merged[field] = {**a[field], **{rename(n): v for n, v in b[field].items()}}
    return merged


def verify_by_replay(out: dict, replay, base_name: str = "plan", quantile: float = REPLAY_QUANTILE, progress=print):
    """Guard a harden (or better_of) result against a rounding-fragile throw: walk its finalists from
    the lowest validation fitness up to the base, replay each noise-free in the program that records
    the plan (`replay`: ThrowParams -> unbatched ThrowResult), and keep the first whose replay is valid
    and within the `quantile` of its own validation draws' errors. A finalist whose recorded outcome
    is worse than that (its compiled replay flips a contact event the noisy program did not) is
    rejected; the base is never replayed (its outcome is the plan's record).
    Returns (name kept, its replay result or None for the base, checks: [{"name", "replay_error_m",
    "bound_m", "kept"}] of every finalist replayed, in order: the rejected ones, then the kept one)."""
    val = out["validation"]
    checks = []
    for name in sorted(val, key=lambda n: (val[n], n != base_name)):
        if name == base_name:
            break
        errs = np.asarray(out["validation_errors"][name], np.float64)
        finite = errs[np.isfinite(errs)]
        bound = float(np.quantile(finite, quantile)) if finite.size else -math.inf
        res = replay(out["finalists"][name])
        err = float(res.error) if bool(res.valid) else math.inf
        checks.append({"name": name, "replay_error_m": err, "bound_m": bound, "kept": err <= bound})
        if err <= bound:
            progress(f"robust: the {name}'s noise-free replay misses by {err * 1e3:.1f} mm, within {bound * 1e3:.1f} mm "
                     f"(the {quantile:.0%} quantile of its validation draws)")  # fmt: skip
            return name, res, checks
        progress(f"robust: the {name} rejected: its noise-free replay misses by {err * 1e3:.1f} mm, beyond "
                 f"{bound * 1e3:.1f} mm (the {quantile:.0%} quantile of its validation draws)")  # fmt: skip
    return base_name, None, checks


def _one(params, i):
    """Throw i (an int), or throws i (an index array), of batched ThrowParams (unbatched scalar fields kept)."""
    return jax.tree.map(lambda a: a[i] if jnp.ndim(a) > 0 else a, params)


def equal_mass_nodes(std: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(offsets (n,) s, probabilities (n,) = 1/n): the midpoints in probability of n equal-mass slices
    of a N(0, std^2) gripper-timing error (offset i at the (i + 1/2)/n quantile). Unlike Gauss-Hermite
    nodes, which leave gaps of up to ~1 std near the mean, these put a node in every slice of mass 1/n,
    so a window of offsets that flags the throw (recontact) with probability above 1/n holds a node."""
    inv = statistics.NormalDist().inv_cdf
    return std * np.array([inv((i + 0.5) / n) for i in range(n)]), np.full(n, 1.0 / n)


def generation_nodes(std: float, options: RobustOptions) -> tuple[np.ndarray, np.ndarray]:
    """The generations' timing nodes (offsets (samples,) s, probabilities (samples,)) of a N(0, std^2)
    timing error: options.samples nodes of options.node_rule (timing_nodes or equal_mass_nodes)."""
    rule = equal_mass_nodes if options.node_rule == "equal-mass" else timing_nodes
    return rule(std, options.samples)


def screened_lanes(lanes: dict) -> np.ndarray:
    """The lanes `screen` compares: (n,) sorted indices of the eligible lanes and the search's kept one."""
    return np.union1d(np.flatnonzero(np.asarray(lanes["eligible"], bool)), [int(lanes["chosen"])]).astype(int)


def screen(program, lanes: dict, board, key: jax.Array, options: RobustOptions, limit_excess=None, quadrature=None,
           width: int | None = None) -> dict | None:  # fmt: skip
    """Rank the search's lanes (search.solve_throw's stats["lanes"]) by their robust fitness: the
    eligible ones and the kept one, each on the same draws (split from `key`): options.samples random
    draws, or with `quadrature` (harden's) on timing nodes: options.screen_nodes equal-mass nodes
    (equal_mass_nodes), or where that is 0 the generations' nodes (generation_nodes). None
    when fewer than two lanes are to be compared.
    Returns {"lanes": (n,) indices, "fitness": (n,) m, "picked": the lane of the lowest fitness,
    "chosen": the search's kept lane, "rollouts"}."""
    chosen = int(lanes["chosen"])
    idx = screened_lanes(lanes)
    if len(idx) < 2:
        return None
    params = _one(lanes["params"], idx)
    prog, nodes, draws = program, None, options.samples
    if quadrature is not None and float(quadrature[1]) > 0:
        std = float(quadrature[1])
        draws = options.screen_nodes or options.samples
        prog = quadrature[0]
        nodes = equal_mass_nodes(std, draws) if options.screen_nodes else generation_nodes(std, options)
    f, _ = evaluate_throws(prog, params, board, jax.random.split(key, draws), options, limit_excess, width, nodes)
    n = len(idx) * draws
    picked = min(range(len(idx)), key=lambda i: (f[i], idx[i] != chosen))  # a tie keeps the search's lane
    return {"lanes": idx, "fitness": f, "picked": int(idx[picked]), "chosen": chosen,
            "rollouts": n if width is None else -(-n // width) * width}  # fmt: skip


def timing_quadrature(program, noise: rollout.ThrowNoise, options: RobustOptions):
    """harden's `quadrature` for a noisy_program and its noise: (the program without the timing noise,
    the timing std s) when options.timing_quadrature and the noise has a timing part, else None."""
    if not (options.timing_quadrature and float(noise.release_timing) > 0):
        return None
    untimed = dataclasses.replace(noise, release_timing=0.0)
    return (lambda p, b, k: program(p, b, k, untimed)), float(noise.release_timing)


class PlanSetting(NamedTuple):
    """What a saved search's throw is hardened with (plan_setting)."""

    scene: object
    drag: object
    chain: object
    v_max: np.ndarray  # (7,) the release NLP's speed bound, rad/s
    plan_limits: object  # limits.JointLimits: the preset with v_max
    traj: object  # trajectory.TrajectoryConfig of the search's program grid
    cfg: rollout.RolloutConfig
    limit_excess: object  # batched params -> (k,) sum of the planned ramps' limit-ratio excesses
    program: object  # noisy_program (params, boards, keys, noise) -> ThrowResult
    board: object  # the plan's board, on the device with the search's avals


def plan_setting(plan, scene=None, drag=None) -> PlanSetting:
    """The noisy program, limits and board of a search.ThrowPlan, as the search planned it (the preset
    with the NLP's speed bound, the program's static grid); scene and drag default to the scene file
    and WeathervaneDrag."""
    from mjxdart.optim import search
    from mjxdart.physics import board as board_mod
    from mjxdart.physics import drag as drag_mod
    from mjxdart.physics import kinematics
    from mjxdart.physics import scene as scene_mod
    from mjxdart.planning import trajectory
    from mjxdart.planning.limits import get_limits

    scene = scene if scene is not None else scene_mod.load_scene()
    drag = drag if drag is not None else drag_mod.WeathervaneDrag()
    chain = kinematics.chain_from_scene(scene)
    v_max = np.asarray(plan.problem.v_max, np.float64)
    plan_limits = search.planning_limits(get_limits(plan.limits_name), v_max)
    traj = trajectory.TrajectoryConfig(kind=plan.kind, dt=plan.dt, steps=int(plan.grid_steps or plan.steps),
                                       position_limit=plan.position_limit)  # fmt: skip
    cfg = rollout.RolloutConfig(trajectory=traj, physics_substeps=int(plan.physics_substeps))
    limit_excess = rollout.batched_limit_excess(scene, plan_limits, plan.kind, plan.position_limit)
    program = noisy_program(scene, chain, cfg, drag)
    board = board_mod.as_device(plan.board)
    return PlanSetting(scene, drag, chain, v_max, plan_limits, traj, cfg, limit_excess, program, board)


@precise
def harden_plan(plan, result, noise: rollout.ThrowNoise, key: jax.Array, options: RobustOptions = RobustOptions(),
                scene=None, drag=None, progress=print, lanes=None, setting: PlanSetting | None = None):  # fmt: skip
    """A search.ThrowPlan (and its ThrowResult) -> (ThrowPlan, ThrowResult, info): `harden` around the
    plan under `noise`, against the limits the search planned with (the preset with the NLP's speed
    bound). If the validation keeps the plan, it is returned unchanged; else the hardened throw with
    its command series, limit report, predicted hit and its noise-free result from the search's own
    program (rollout.shared_throw_program at the plan's batch width and horizon), so that `mjxdart
    simulate` reproduces it. info: harden's dict less the params, plus "noise" and "options".
    lanes: None or the search's stats["lanes"]: with options.screen_lanes they are screened first
    (`screen`, draws from fold_in(key, 2)); if the least noise-sensitive lane is not the plan's, it
    is hardened too, with the same key, and the better of the two runs on their common validation
    draws is kept (better_of; info["screen"] records the ranking). setting: plan_setting's of this plan (its compiled program reused), or None.
    The kept finalist must pass verify_by_replay (its noise-free replay in the recording program within
    its validation draws' REPLAY_QUANTILE); a rejected one gives way to the next, down to the plan
    itself (info["replay_checks"]: verify_by_replay's checks; info["rollouts"] counts the replays, plan.sim_batch
    throws each, and the screen's)."""
    import dataclasses as dc

    from mjxdart.optim import search
    from mjxdart.physics import flight
    from mjxdart.planning import trajectory

    setting = setting or plan_setting(plan, scene, drag)
    scene, drag, chain, program, board = setting.scene, setting.drag, setting.chain, setting.program, setting.board
    v_max, plan_limits, limit_excess, traj, cfg = setting.v_max, setting.plan_limits, setting.limit_excess, setting.traj, setting.cfg
    noisy = lambda p, b, k: program(p, b, k, noise)  # noqa: E731
    quadrature = timing_quadrature(program, noise, options)
    width = options.width
    screened = None
    t_screen = time.perf_counter()
    if lanes is not None and options.screen_lanes:
        screened = screen(noisy, lanes, board, jax.random.fold_in(key, 2), options, limit_excess, quadrature, width)
    if screened is not None:
        ranked = ", ".join(f"#{i} {f * 1e3:.1f}" for i, f in zip(screened["lanes"], screened["fitness"], strict=True))
        also = "" if screened["picked"] == screened["chosen"] else f" and lane #{screened['picked']}"
        progress(f"robust: lanes screened ({options.objective}, mm): {ranked}; hardening the search's #{screened['chosen']}{also}")
    t_screen = time.perf_counter() - t_screen
    out = harden(noisy, plan.params, board, key, options, limit_excess, v_max, progress, quadrature)
    if screened is not None and screened["picked"] != screened["chosen"]:
        name = f"lane {screened['picked']}"
        lane = harden(noisy, _one(lanes["params"], screened["picked"]), board, key, options, limit_excess, v_max, progress,
                      quadrature, base_name=name)  # fmt: skip
        out = better_of(out, lane, name)
        progress(f"robust: keeping the {out['choice']}")
    # the recording program and horizon of a kept throw (plan.json's noise-free result, what `simulate` replays)
    sim = rollout.shared_throw_program(scene, chain, cfg, dynamic_horizon=True)

    def horizon(params):  # a later opening releases later: the horizon it needs, within the program's grid
        clear = search.rollout_config(float(trajectory.release_clear_time(params, plan.kind)), plan.kind, plan.dt,
                                      physics_substeps=int(plan.physics_substeps))
        return min(max(int(plan.steps), clear.trajectory.steps), traj.steps)

    def replay(params):
        res = sim(rollout.widen(params, int(plan.sim_batch)), rollout.widen(board, int(plan.sim_batch)), drag, horizon(params))
        return jax.tree.map(lambda x: x[0], res)

    choice, res, checks = verify_by_replay(out, replay, progress=progress)
    if choice != out["choice"]:
        progress(f"robust: keeping the {choice}")
    info = {k: v for k, v in out.items() if k not in ("params", "finalists", "validation_errors")}
    info["choice"], info["replay_checks"] = choice, checks
    info["rollouts"] += len(checks) * int(plan.sim_batch)  # each replay runs the recording program's width
    if screened is not None:
        info["rollouts"] += screened["rollouts"]
        info["wall_s"] += t_screen
        info["screen"] = {"lanes": [int(i) for i in screened["lanes"]], "picked": screened["picked"],
                          "chosen": screened["chosen"], "fitness_m": [float(f) for f in screened["fitness"]]}  # fmt: skip
    info["noise"] = {"release_timing_s": float(noise.release_timing), "joint_velocity": float(noise.joint_velocity),
                     "gripper_delay_s": float(noise.gripper_delay)}  # fmt: skip
    info["options"] = dc.asdict(options)
    if choice == "plan":
        return plan, result, info
    params = out["finalists"][choice]
    n_steps = horizon(params)
    _, ctrl, qpos0 = rollout.shared_commands(scene, chain, traj)(params)
    body = flight.dart_body_from_scene(scene)
    hit_pred = np.asarray(jax.jit(lambda q, v: search._predicted_hit(chain, body, drag, board, q, v))(params.q_release, params.v_release))
    release = dc.replace(plan.release, q=np.asarray(params.q_release, float), v=np.asarray(params.v_release, float),
                         hit_board=hit_pred, drag_hit_board=hit_pred,
                         message=f"hardened against execution noise (mjxdart.optim.robust, {options.objective} error)")  # fmt: skip
    new = dc.replace(plan, params=params, steps=n_steps, release=release, ctrl=np.asarray(ctrl[:n_steps]),
                     qpos0=np.asarray(qpos0),
                     limit_report=rollout.ramp_limit_report(scene, params, plan_limits, plan.kind, plan.position_limit))  # fmt: skip
    return new, res, info


def report(info: dict, options: RobustOptions, search_error_m: float) -> dict:
    """The JSON record of one harden_plan run (summary.json's and a sweep journal's "robust"): which
    throw was kept, the noise, the objective, the validation fitness of plan / best member / final mean
    in mm (None where a draw missed: finite JSON), the noise-free error the search had found, mm, and
    the hardening's rollouts and wall time; where finalists were replayed (verify_by_replay),
    "replay_checks" (name, noise-free replay error and bound mm, kept); with a lane screen, "screen": the lanes compared, their
    fitness mm, the lane picked and the search's own."""
    mm = lambda v: float(v) * 1e3 if math.isfinite(float(v)) else None  # noqa: E731
    out = {"choice": info["choice"], "noise": info["noise"], "objective": options.objective,
            "validation_draws": options.validation,
            "validation_fitness_mm": {k: mm(v) for k, v in info["validation"].items()},
            "search_error_mm": mm(search_error_m), "rollouts": int(info["rollouts"]),
            "wall_s": round(float(info["wall_s"]), 1)}  # fmt: skip
    if info.get("replay_checks"):
        out["replay_checks"] = [{"name": r["name"], "replay_error_mm": mm(r["replay_error_m"]), "bound_mm": mm(r["bound_m"]),
                                 "kept": bool(r["kept"])} for r in info["replay_checks"]]  # fmt: skip
    sc = info.get("screen")
    if sc is not None:
        out["screen"] = {"lanes": sc["lanes"], "fitness_mm": [mm(f) for f in sc["fitness_m"]], "picked": sc["picked"],
                         "chosen": sc["chosen"]}  # fmt: skip
    return out
