"""One batched factor-and-solve of small SPD matrices: jax.scipy.linalg.cho_factor / cho_solve against
mjxdart.physics.small_cholesky (the factorization the throw program's step uses since it came).

The matrices are the size of the scene's (15 x 15: the mass matrix, the Newton Hessian), vmapped over
a batch as the throw program vmaps its lanes. Each timing is the best of 5 runs of a
lax.scan of 20 factor-and-solves (the scan keeps XLA from hoisting them), divided by 20.

Run: python benchmarks/small_cholesky.py [--batches 1024 8192 32768] [--n 15]
Appends one row per batch to benchmarks/small_cholesky.csv (date, commit, device, batch, n, the two
times in microseconds, their ratio, the largest relative difference of the two solutions).
"""

from __future__ import annotations

import argparse
import datetime
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.io.results_file import append_rows, git_commit
from mjxdart.physics import small_cholesky
from mjxdart.runtime.process import configure_process

configure_process()
RESULTS = pathlib.Path(__file__).resolve().parent / "small_cholesky.csv"
REPS = 20


def _library(a, b):
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b)


def _unrolled(a, b):
    return small_cholesky.solve(small_cholesky.factor(a), b)


def _best_us(one, a, b) -> float:
    batched = jax.vmap(one)

    def many(a, b):
        def body(c, _):
            x = batched(a + c[:, None, None] * 1e-6, b)
            return c + x[:, 0] * 1e-9, None

        return jax.lax.scan(body, jnp.zeros(a.shape[0], a.dtype), None, length=REPS)[0]

    run = jax.jit(many)
    run(a, b).block_until_ready()
    times = []
    for _ in range(5):
        t = time.perf_counter()
        run(a, b).block_until_ready()
        times.append(time.perf_counter() - t)
    return min(times) / REPS * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1024, 8192, 32768])
    ap.add_argument("--n", type=int, default=15)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    device = jax.devices()[0].device_kind
    rows = []
    for batch in args.batches:
        g = rng.normal(size=(batch, args.n, args.n)).astype(np.float32)
        a = jnp.asarray(g @ g.transpose(0, 2, 1) + args.n * np.eye(args.n, dtype=np.float32))
        b = jnp.asarray(rng.normal(size=(batch, args.n)).astype(np.float32))
        x_lib, x_own = jax.jit(jax.vmap(_library))(a, b), jax.jit(jax.vmap(_unrolled))(a, b)
        diff = float(jnp.max(jnp.abs(x_lib - x_own)) / jnp.max(jnp.abs(x_lib)))
        lib, own = _best_us(_library, a, b), _best_us(_unrolled, a, b)
        print(f"batch {batch}, {args.n} x {args.n}: cho_factor + cho_solve {lib:.1f} us, small_cholesky {own:.1f} us "
              f"({lib / own:.2f}x), largest relative difference {diff:.1e} ({device})")
        rows.append(dict(date=datetime.date.today().isoformat(), commit=git_commit(), device=device, batch=batch, n=args.n,
                         library_us=round(lib, 1), small_cholesky_us=round(own, 1), ratio=round(lib / own, 2),
                         max_rel_diff=f"{diff:.1e}"))  # fmt: skip
    append_rows(pathlib.Path(args.out), rows)
    print(f"appended {len(rows)} rows to {args.out}")


if __name__ == "__main__":
    main()
