"""Release NLP solves per second: mjxdart's batched solver against SciPy SLSQP per start, same run.

The problem: the seed paper's Eq. (2) for the default board with the speed bound at 5.5 rad/s (the
paper's 5 rad/s is infeasible, see experiments/release_feasibility.py). mjxdart: one jitted solve of
`--starts` starts (compile reported separately, median of repeats). SLSQP: `--slsqp-starts` starts of
the same problem with the same constraint functions (jitted, float64), timed per start.

`--problem search` solves the main job's problem instead (search.release_problem: ramp-room rows, the
search's speed bound and release box), `--linesearch` picks the L-BFGS line search, `--keys` repeats
the solve for other start keys (one row each, with the feasible count and the best |v|^2: the solver's
quality, not only its speed), `--parts` splits the starts over processes as the main job does on a
CPU (mjxdart.planning.nlp_processes; compile_s is this process's compile of the chunk's width; the untimed
first call starts the worker processes and compiles theirs, and they serve the timed calls: run_s is
what a later target of one process pays, a first target pays the workers' imports and compile too).

Run: python benchmarks/release_nlp.py [--starts N] [--slsqp-starts M] [--problem search] [--keys 0 1 2] [--parts auto];
appends to benchmarks/release_nlp.csv.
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

from mjxdart.io.results_file import append_rows, git_commit
from mjxdart.optim import search
from mjxdart.physics import board as board_mod
from mjxdart.physics import flight, kinematics
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import nlp_processes, release
from mjxdart.planning.limits import get_limits
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "release_nlp.csv"


def _problem(name: str, scene, lim):
    if name == "search":  # the main job's problem: ramp-room rows, the search's speed bound and box
        return search.release_problem(scene, lim, search.SearchOptions(kind="trapezoid"))  # the NLP without unloading rows
    return release.ReleaseProblem.from_limits(lim, v_max=np.full(7, 5.5))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--starts", type=int, default=None)
    ap.add_argument("--slsqp-starts", type=int, default=10, help="0: no SLSQP baseline")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--problem", choices=("paper", "search"), default="paper")
    ap.add_argument("--linesearch", choices=("backtracking", "zoom"), default=release.SolverOptions().linesearch)
    ap.add_argument("--keys", type=int, nargs="+", default=[0], help="PRNG keys of the starts, one row each")
    ap.add_argument("--parts", default="1", help="processes the starts are split over (mjxdart.planning.nlp_processes): "
                    "an integer dividing --starts, or 'auto' (release.cpu_parts: one per CPU core, 1 on a GPU)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    from scipy.optimize import minimize

    device = jax.devices()[0]
    n = args.starts or (4096 if device.platform == "gpu" else 64)
    sc = scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(sc), flight.dart_body_from_scene(sc)
    lim = get_limits("paper")
    prob = jax.tree.map(jnp.asarray, _problem(args.problem, sc, lim))
    target = release.ReleaseTarget(board_mod.as_device(board_mod.default_board()), jnp.zeros(2))
    options = release.SolverOptions(linesearch=args.linesearch)
    solver = release.make_solver(chain, body, options)
    parts = release.cpu_parts(n) if args.parts == "auto" else int(args.parts) if args.parts.isdigit() else 0
    if parts < 1 or n % parts:
        ap.error(f"--parts: {args.parts}, allowed 'auto' or an integer >= 1 dividing --starts ({n})")
    z0 = release.starts(jax.random.PRNGKey(args.keys[0]), prob, chain, target, n)
    t = time.perf_counter()
    one = solver.lower(prob, target, z0[: n // parts]).compile()  # one program of the chunk's width
    compiled = lambda p, tg, z: nlp_processes.solve_in_processes(chain, body, p, tg, z, parts, options, one)  # noqa: E731
    compile_s = time.perf_counter() - t

    slsqp_per_solve = float("nan")
    if args.slsqp_starts:
        with jax.enable_x64(True):
            prob64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), prob)
            tgt64 = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), target)
            both = lambda z: jnp.concatenate(release.constraint_rows(prob64, chain, body, tgt64, z))  # noqa: E731
            rows, jrows = jax.jit(both), jax.jit(jax.jacfwd(both))
            zs = np.asarray(z0[: args.slsqp_starts], np.float64)
            rows(jnp.asarray(zs[0]))
            jrows(jnp.asarray(zs[0]))
            hi = np.concatenate([np.asarray(prob.q_max, float), np.asarray(prob.v_max, float)])
            n_g = release.N_G
            cons = [
                {"type": "ineq", "fun": lambda z: -np.asarray(rows(z))[:n_g], "jac": lambda z: -np.asarray(jrows(z))[:n_g]},
                {"type": "eq", "fun": lambda z: np.asarray(rows(z))[n_g:], "jac": lambda z: np.asarray(jrows(z))[n_g:]},
            ]  # fmt: skip
            t = time.perf_counter()
            for z in zs:
                minimize(lambda z: float(np.sum(z[7:] ** 2)), z, jac=lambda z: np.concatenate([np.zeros(7), 2 * z[7:]]),
                         bounds=list(zip(-hi, hi, strict=True)), constraints=cons, method="SLSQP",
                         options=dict(maxiter=500, ftol=1e-10))  # fmt: skip
            slsqp_per_solve = (time.perf_counter() - t) / len(zs)

    rows_out = []
    for key in args.keys:
        z0 = release.starts(jax.random.PRNGKey(key), prob, chain, target, n)
        if key == args.keys[0]:  # one untimed call of the compiled program
            res = jax.block_until_ready(compiled(prob, target, z0))
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            res = jax.block_until_ready(compiled(prob, target, z0))
            times.append(time.perf_counter() - t)
        run_s = statistics.median(times)
        i, ok, frac = release.pick_best(res, 1e-5)
        best = float(res.cost[i]) if ok else float("inf")
        row = dict(
            date=datetime.date.today().isoformat(),
            commit=git_commit(),
            device=device.device_kind,
            starts=n,
            compile_s=round(compile_s, 1),
            run_s=round(run_s, 3),
            solves_per_s=round(n / run_s, 1),
            feasible_fraction=round(frac, 4),
            slsqp_s_per_solve=round(slsqp_per_solve, 4),
            slsqp_solves_per_s=round(1 / slsqp_per_solve, 2),
            ratio_vs_slsqp=round((n / run_s) * slsqp_per_solve, 1),
            problem=args.problem,
            linesearch=args.linesearch,
            key=key,
            feasible=round(frac * n),
            best_cost=round(best, 3),
            parts=parts,
        )
        print(row, flush=True)
        rows_out.append(row)
    append_rows(args.out, rows_out)


if __name__ == "__main__":
    main()
