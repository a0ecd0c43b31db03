"""Cost of the closed loop's rollout calls on one new target (2.2, -0.5, 1.4), 32 lanes: each trial
batch as run, the same batch with every lane a copy of its best lane, with the lanes > 50 mm off
replaced by that copy, and (middle call) every lane alone (32 copies). Finds a lane that makes every
call of the batch expensive (a diverging lane keeps MJX's vmapped solver at its iteration caps).

    python benchmarks/loop_cost.py [WARM_STATES.npy]   # (m, 14) release states, else the NLP runs

Writes loop_cost.json ($OUT or benchmarks/)."""

import dataclasses
import json
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.io.results_file import git_commit
from mjxdart.optim import search
from mjxdart.physics import board as board_mod
from mjxdart.planning.limits import get_limits
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

out = os.environ.get("OUT", str(pathlib.Path(__file__).resolve().parent))
W = np.load(sys.argv[1]) if len(sys.argv) > 1 else None
k = 32
opts = dataclasses.replace(search.SearchOptions(kind="trapezoid", physics_substeps=1), candidates=k, n_starts=4096)
t0 = time.perf_counter()
c = search.first_rollout(
    jax.random.PRNGKey(2),
    board_mod.board_at((2.2, -0.5, 1.4)),
    get_limits("paper"),
    opts,
    warm_states=W,
    progress=lambda s: print(f"[{time.perf_counter() - t0:6.1f}] {s}", flush=True),
)
print("n_steps", c.n_steps, "grid", c.cfg.trajectory.steps, flush=True)
sim0 = c.sim
calls = []


def timed(p, b):
    t = time.perf_counter()
    r = jax.block_until_ready(sim0(p, b))
    calls.append((time.perf_counter() - t, p, r))
    return r


c.sim = timed


def T(p, reps=2):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(sim0(p, c.boards))
        ts.append(time.perf_counter() - t)
    return min(ts)


copy = lambda p, j: jax.tree.map(lambda x: jnp.broadcast_to(x[j], x.shape), p)
np.set_printoptions(precision=3, suppress=True, linewidth=250)
print("first batch", T(c.params_k), "first copies of lane 0", T(copy(c.params_k, 0)), flush=True)
params_k, results, err, reps = search.refine(c, progress=lambda s: print(s[:200], flush=True))
rec = dict(device=jax.devices()[0].device_kind, commit=git_commit(), n_steps=int(c.n_steps),
           warm_states=sys.argv[1] if W is not None else "none (multi-start NLP)", loop_call_s=[x[0] for x in calls])
print("loop call times", np.array(rec["loop_call_s"]), flush=True)
for i in sorted({0, len(calls) // 2, len(calls) - 1}):
    dt, p, r = calls[i]
    e = np.asarray(r.error)
    j = int(np.nanargmin(np.where(np.isfinite(e), e, np.inf)))
    far = ~(np.isfinite(e) & (e < 0.05))
    pf = search._take(jnp.asarray(~far), p, copy(p, j))
    line = dict(
        call=i,
        as_run=dt,
        again=T(p),
        copies_best=T(copy(p, j)),
        far_replaced=T(pf),
        n_far=int(far.sum()),
        sat=int(np.asarray(r.torque_saturated).sum()),
        touch=int(np.asarray(r.contact_after_release).sum()),
        invalid=int((~np.asarray(r.valid)).sum()),
    )
    print(line, flush=True)
    rec[f"call{i}"] = line
    if i == len(calls) // 2:
        per = [T(copy(p, jj), 1) for jj in range(k)]
        print(
            "per-lane copies s",
            np.array(per),
            "\nerrors mm",
            e * 1e3,
            "\nsat",
            np.asarray(r.torque_saturated).astype(int),
            flush=True,
        )
        rec["per_lane"] = per
        rec["per_lane_err_mm"] = [float(x) for x in e * 1e3]
json.dump(rec, open(f"{out}/loop_cost.json", "w"), indent=1)
