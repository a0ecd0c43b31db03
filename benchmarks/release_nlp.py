"""Release NLP solves per second: mjxdart's batched solver against SciPy SLSQP per start, same run.

The problem: the seed paper's Eq. (2) for the default board with the speed bound at 5.5 rad/s (the
paper's 5 rad/s is infeasible, see experiments/release_feasibility.py). mjxdart: one jitted solve of
`--starts` starts (compile reported separately, median of repeats). SLSQP: `--slsqp-starts` starts of
the same problem with the same constraint functions (jitted, float64), timed per start.

Run: python benchmarks/release_nlp.py [--starts N] [--slsqp-starts M]; appends to benchmarks/release_nlp.csv.
"""

from __future__ import annotations

import argparse
import datetime
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np
from results_file import append_rows, git_commit  # noqa: I001 (benchmarks/ is the script dir)

from mjxdart import board as board_mod
from mjxdart import flight, kinematics, release
from mjxdart import scene as scene_mod
from mjxdart.limits import get_limits

RESULTS = pathlib.Path(__file__).resolve().parent / "release_nlp.csv"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--starts", type=int, default=None)
    ap.add_argument("--slsqp-starts", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    from scipy.optimize import minimize

    device = jax.devices()[0]
    n = args.starts or (4096 if device.platform == "gpu" else 64)
    sc = scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(sc), flight.dart_body_from_scene(sc)
    lim = get_limits("paper")
    prob = jax.tree.map(jnp.asarray, release.ReleaseProblem.from_limits(lim, v_max=np.full(7, 5.5)))
    target = release.ReleaseTarget(jax.tree.map(jnp.asarray, board_mod.default_board()), jnp.zeros(2))
    z0 = release.starts(jax.random.PRNGKey(0), prob, chain, target, n)
    solver = release.make_solver(chain, body)
    t = time.perf_counter()
    compiled = solver.lower(prob, target, z0).compile()
    compile_s = time.perf_counter() - t
    res = jax.block_until_ready(compiled(prob, target, z0))
    times = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        res = jax.block_until_ready(compiled(prob, target, z0))
        times.append(time.perf_counter() - t)
    run_s = statistics.median(times)
    _, ok, frac = release.pick_best(res, 1e-5)

    with jax.enable_x64(True):
        prob64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), prob)
        tgt64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), target)
        rows = jax.jit(lambda z: jnp.concatenate(release.constraint_rows(prob64, chain, body, tgt64, z)))
        jrows = jax.jit(jax.jacfwd(lambda z: jnp.concatenate(release.constraint_rows(prob64, chain, body, tgt64, z))))
        zs = np.asarray(z0[: args.slsqp_starts], np.float64)
        rows(jnp.asarray(zs[0]))
        jrows(jnp.asarray(zs[0]))
        hi = np.concatenate([lim.position, np.full(7, 5.5)])
        cons = [
            {"type": "ineq", "fun": lambda z: -np.asarray(rows(z))[:23], "jac": lambda z: -np.asarray(jrows(z))[:23]},
            {"type": "eq", "fun": lambda z: np.asarray(rows(z))[23:], "jac": lambda z: np.asarray(jrows(z))[23:]},
        ]
        t = time.perf_counter()
        for z in zs:
            minimize(lambda z: float(np.sum(z[7:] ** 2)), z, jac=lambda z: np.concatenate([np.zeros(7), 2 * z[7:]]),
                     bounds=list(zip(-hi, hi, strict=True)), constraints=cons, method="SLSQP",
                     options=dict(maxiter=500, ftol=1e-10))  # fmt: skip
        slsqp_per_solve = (time.perf_counter() - t) / len(zs)
    commit = git_commit()
    row = dict(
        date=datetime.date.today().isoformat(),
        commit=commit,
        device=device.device_kind,
        starts=n,
        compile_s=round(compile_s, 1),
        run_s=round(run_s, 3),
        solves_per_s=round(n / run_s, 1),
        feasible_fraction=round(frac, 4),
        slsqp_s_per_solve=round(slsqp_per_solve, 4),
        slsqp_solves_per_s=round(1 / slsqp_per_solve, 2),
        ratio_vs_slsqp=round((n / run_s) * slsqp_per_solve, 1),
    )
    print(row)
    append_rows(RESULTS, [row])


if __name__ == "__main__":
    main()
