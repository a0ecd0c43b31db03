"""The converged-physics check of a plan: does its hit hold when the physics step is refined?

A plan's command series has one row per control period (`actuator_commands.period`, the scene's 1 ms:
the iiwa's controller rate). A robot controller holds each row until the next (zero-order hold), and
the physics in between is continuous. The check replays the STORED series, nothing re-derived, in
plain C MuJoCo float64 (mjxdart.reference.c_reference.held_hits) with each row held over n physics steps of
period / n, for

* n = the plan's own physics substeps (`scene.physics_substeps`, the step the search simulated),
* 2 n (the step halved), and
* a reference count (REFERENCE_SUBSTEPS, at least 4 n): the converged model's hit.

A plan is `converged` when halving its step moves the hit by at most HALVING_TOL_M and the
reference step's hit is within RECORDED_TOL_M of the hit the plan records (`simulated.hit_board`).
Otherwise it is flagged `unconverged`, and no command reports it as within the goal: its recorded mm
are a property of the step, not of the throw. The check costs seconds on one CPU core (C MuJoCo, one
throw per step count), so `mjxdart throw`, every board of `mjxdart sweep` and `mjxdart simulate` run
it by default.

Beside the verdict it reports the plan's pad sensitivity: how far the hit at 2 n moves when the pad
contacts are twice as soft (solref time constant SOFT_PAD_TIME_CONSTANT_S against the scene's 2 ms).
A real gripper's pad stiffness is not known to that precision, so a throw whose hit moves more than
the inner bull's radius with it is one a real gripper need not reproduce (docs/converged-physics.md).
It is reported, not part of the verdict.
"""

from __future__ import annotations

import tempfile

import numpy as np

HALVING_TOL_M = 1e-3  # m: the hit may move at most this much when the physics step halves
RECORDED_TOL_M = 2e-3  # m: the reference step's hit may lie at most this far from the recorded hit
REFERENCE_SUBSTEPS = 16  # physics steps per control period of the reference (1/16 ms at 1 kHz)
SOFT_PAD_TIME_CONSTANT_S = 0.004  # s: the pad contacts' solref time constant of the sensitivity replay (scene: 0.002)


def step_counts(plan_substeps: int, reference_substeps: int = REFERENCE_SUBSTEPS) -> tuple[int, int, int]:
    """(n, 2 n, reference): the substep counts the check runs for a plan simulated with n substeps;
    the reference is raised to 4 n where the given one is not finer than the halved step."""
    n = int(plan_substeps)
    if n < 1 or int(reference_substeps) < 1:
        raise ValueError(f"substeps: plan {plan_substeps!r}, reference {reference_substeps!r}, allowed integers >= 1")
    return n, 2 * n, max(int(reference_substeps), 4 * n)


def check_plan(d: dict, reference_substeps: int = REFERENCE_SUBSTEPS, progress=None, pad_sensitivity: bool = True) -> dict:
    """The check of a validated plan dict (mjxdart.io.plan_io.read_plan). Returns a JSON-ready dict:

      model: what ran.  control_period_s: s.  plan_substeps, plan_step_s: the plan's physics step.
      hits: per substep count {"substeps", "step_s", "hit_board_m" (2,) m or NaN, "error_m", "points",
        "sector", "ring", "t_hit_s", "last_pad_contact_s"} (c_reference.held_hits).
      halving_shift_m: |hit(2 n) - hit(n)|, m (inf where either missed the board plane).
      reference_substeps, reference_step_s; converged_hit_board_m (2,), converged_error_m,
        converged_score: the reference step's hit, m.
      recorded_shift_m: |reference hit - recorded hit|, m (None: the plan records none).
      converged: bool (module docstring).
      pad_sensitivity (with pad_sensitivity; else None): {"substeps": 2 n, "pad_time_constant_s",
        "hit_board_m" (2,) or NaN, "shift_m": |that hit - hit(2 n)| (inf where either missed)}.
    """
    from mjxdart.physics import board as board_mod
    from mjxdart.reference import c_reference

    period = float(d["actuator_commands"].get("period", d["scene"]["timestep"]))
    n, n2, nr = step_counts(int(d["scene"].get("physics_substeps", 1)), reference_substeps)
    with tempfile.TemporaryDirectory() as tmp:
        rows = c_reference.held_hits(d, [n, n2, nr], tmp, progress=progress)
        soft = None
        if pad_sensitivity:
            if progress is not None:
                progress(f"pad sensitivity: the same at 1/{n2} of the period, pad contacts {SOFT_PAD_TIME_CONSTANT_S * 1e3:g} ms")
            soft = c_reference.held_hits(d, [n2], tmp, pad_time_constant=SOFT_PAD_TIME_CONSTANT_S)[0]
    hit = {r["substeps"]: np.asarray(r["hit_board_m"], float) for r in rows}

    def dist(a, b):
        x = float(np.linalg.norm(a - b))
        return x if np.isfinite(x) else float("inf")

    recorded = (d.get("simulated") or {}).get("hit_board")
    rec_shift = None if recorded is None else dist(hit[nr], np.asarray(recorded, float))
    halving = dist(hit[n2], hit[n])
    ref = next(r for r in rows if r["substeps"] == nr)
    converged = halving <= HALVING_TOL_M and rec_shift is not None and rec_shift <= RECORDED_TOL_M
    pads = None if soft is None else {
        "substeps": n2, "pad_time_constant_s": SOFT_PAD_TIME_CONSTANT_S, "hit_board_m": soft["hit_board_m"],
        "shift_m": dist(np.asarray(soft["hit_board_m"], float), hit[n2])}  # fmt: skip
    return {
        "model": "C MuJoCo float64, the stored commands held over each control period",
        "control_period_s": period,
        "plan_substeps": n,
        "plan_step_s": period / n,
        "hits": rows,
        "halving_shift_m": halving,
        "reference_substeps": nr,
        "reference_step_s": period / nr,
        "converged_hit_board_m": ref["hit_board_m"],
        "converged_error_m": ref["error_m"],
        "converged_score": board_mod.describe(ref["points"], ref["sector"], ref["ring"]),
        "recorded_shift_m": rec_shift,
        "converged": bool(converged),
        "tolerances_m": {"halving": HALVING_TOL_M, "recorded": RECORDED_TOL_M},
        "pad_sensitivity": pads,
    }


def prefetch_checks(ds: list[dict], reference_substeps: int = REFERENCE_SUBSTEPS, pad_sensitivity: bool = True,
                    workers: int | None = None) -> int:  # fmt: skip
    """Runs the replays that check_plan of each plan dict in `ds` will need, in worker processes at
    once (mjxdart.reference.replay_pool, up to `workers`, default the available cores), so that
    those checks then read them from held_hits' memo. Returns how many replays ran there (0: the
    checks will step them here, as without it)."""
    from mjxdart.reference import c_reference, replay_pool

    jobs, keys = [], set()
    for d in ds:
        n, n2, nr = step_counts(int(d["scene"].get("physics_substeps", 1)), reference_substeps)
        wanted = c_reference.missing_replays(d, [n, n2, nr])
        if pad_sensitivity:
            wanted += c_reference.missing_replays(d, [n2], pad_time_constant=SOFT_PAD_TIME_CONSTANT_S)
        for key, args in wanted:
            if key not in keys:
                keys.add(key)
                jobs.append((key, args))
    return replay_pool.prefetch(jobs, workers)


def pad_sensitivity_mm(check: dict) -> float | None:
    """A check's pad sensitivity (the soft-pad replay's shift), mm; None where it was not run or a
    replay missed the board."""
    pads = check.get("pad_sensitivity")
    if not pads or pads["shift_m"] is None or not np.isfinite(pads["shift_m"]):
        return None
    return pads["shift_m"] * 1e3


def worst_pad_miss_m(check: dict) -> float:
    """The larger miss of a check's two pad models, m: the nominal pads' converged hit and the 4 ms
    pads' hit at the halved step (inf where either missed the board or the soft replay was not run).
    A throw a gripper with other pads still lands has both small."""
    pads = check.get("pad_sensitivity")
    if not pads:
        return float("inf")
    misses = np.array([check["converged_error_m"], np.linalg.norm(np.asarray(pads["hit_board_m"], float))], float)
    return float(misses.max()) if np.all(np.isfinite(misses)) else float("inf")  # max() of Python skips a NaN


def annotate(d: dict, check: dict) -> dict:
    """d (a plan dict) with the check stored as `simulated.convergence` and the flag
    `simulated.unconverged`; returns d."""
    sim = d.setdefault("simulated", {})
    sim["convergence"] = finite_json(check)
    sim["unconverged"] = not check["converged"]
    return d


def check_plan_file(path, d: dict, reference_substeps: int = REFERENCE_SUBSTEPS, progress=None) -> dict:
    """check_plan of the plan dict `d` written at `path` (plan.json), the file then rewritten atomically
    with the check recorded (annotate). Returns the check."""
    import json

    from mjxdart.io import plan_io

    check = check_plan(d, reference_substeps, progress=progress)
    plan_io.atomic_write_text(path, json.dumps(annotate(d, check), indent=1, allow_nan=True))
    return check


def describe(check: dict) -> str:
    """One line for a person (at most ~140 characters): the converged hit, the verdict and what moves it."""
    e = check["converged_error_m"]
    err = "no board crossing" if not np.isfinite(e) else f"{e * 1e3:.1f} mm, {check['converged_score']},"
    verdict = "converged" if check["converged"] else "UNCONVERGED"
    period = f"{check['control_period_s'] * 1e3:g}"
    rec = check["recorded_shift_m"]
    pads = check.get("pad_sensitivity")
    return (f"{verdict}: {err} at {period}/{check['reference_substeps']} ms (C float64, {period} ms hold); "
            f"step halved {_mm(check['halving_shift_m'])}, recorded hit {'-' if rec is None else _mm(rec)}"
            + ("" if not pads else f", 2x softer pads {_mm(pads['shift_m'])}"))  # fmt: skip


def _mm(x) -> str:
    """A hit's shift, m, as 'x.x mm' ('off the board' where a replay missed it)."""
    return "off the board" if x is None or not np.isfinite(x) else f"{x * 1e3:.1f} mm"


def finite_json(x):
    """x with every non-finite float as None (plan.json and summaries stay strict JSON)."""
    if isinstance(x, dict):
        return {k: finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [finite_json(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x
