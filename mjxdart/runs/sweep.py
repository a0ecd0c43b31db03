"""Board sweeps: the throw search (search.solve_throw) for many board poses, split over devices and
machines, resumable on disk.

A sweep is a fixed list of board centres (n, 3) m, stored with its settings in `OUT/sweep.json`. The
boards are ordered along a nearest-neighbour path (`chain_order`) and the path is cut into `shards`
contiguous pieces (`shard_indices`): one per worker process, each pinned to one GPU, or one per host
(`--shard I/N`). Along its piece a worker warm-starts each board from the release states of the
nearest board already solved (search.solve_throw's `warm_states`; a warm result above
SearchOptions.warm_accept falls back to the multi-start NLP), so neighbours share the NLP's work.

Why processes and not one program sharded over `jax.devices()`: a board's search is a host-driven
loop of batched device calls (NLP over starts, rollouts over lanes, Gauss-Newton and CMA-ES steps
that decide on the host), and boards are independent. One process per device runs boards with no
cross-device synchronisation and no contention for one Python interpreter; the persistent compilation
cache (mjxdart.runtime.compile_cache) lets every worker on identical devices load what the first one compiled;
and the same `--shard I/N` that splits a host's GPUs splits hosts, without jax.distributed.

Every board's PRNG key is `fold_in(PRNGKey(seed), index)`: a board gets the same key whatever shard,
worker or restart solves it. Its result also depends on which warm start it got (the nearest board
solved before it in its shard, or found in the journals when the shard started), so a sweep is
reproducible for the same (boards, settings, shards) and a fresh output directory.

Each finished board is one line in its shard's journal `OUT/sweep-I-of-N.jsonl` (mjxdart.io.journal:
appended and fsynced when the board is done; a torn last line is ignored), with its plan in
`OUT/boards/NNNN/plan.json`. A rerun with the same settings skips every board found in any journal
of OUT, so an interrupted sweep loses at most the boards in progress. `OUT/sweep_summary.json` and
the error maps `OUT/sweep_z*.png` are rewritten from all journals at the end of each process.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shlex
import subprocess
import sys
import time
from collections.abc import Callable, Sequence

import numpy as np

from mjxdart.io import journal, plan_io
from mjxdart.runtime import cpu_cores
from mjxdart.runtime.progress import bar

SPEC_FILE = "sweep.json"
SUMMARY_FILE = "sweep_summary.json"
SPEC_SCHEMA = 1
WARM_RADIUS = 0.75  # m: a board warm-starts only from a solved board at most this far away
MAX_WARM_STATES = 32  # release states kept per board in its journal line (cheapest first)
GOAL_MM = 5.0  # the error a solved board must reach to count as within the goal (issue 7's 5 mm)


class SweepError(ValueError):
    """A sweep specification or output directory that cannot be used (the message names the field)."""


def axis_values(name: str, spec: Sequence[float]) -> np.ndarray:
    """One grid axis from `START` or `START STOP COUNT` (COUNT 1..1000 evenly spaced values, m)."""
    try:
        vals = [float(v) for v in spec]
    except (TypeError, ValueError):
        raise SweepError(f"{name}: {list(spec)} are not all numbers") from None
    if not all(np.isfinite(vals)):
        raise SweepError(f"{name}: {list(spec)} must be finite")
    if len(vals) == 1:
        return np.asarray(vals)
    if len(vals) != 3:
        raise SweepError(f"{name}: expected START or START STOP COUNT, got {len(vals)} numbers")
    start, stop, count = vals
    if count != int(count) or not 1 <= count <= 1000:
        raise SweepError(f"{name}: COUNT {spec[2]}, allowed an integer 1 .. 1000")
    if count == 1 and start != stop:
        raise SweepError(f"{name}: COUNT 1 needs START == STOP (got {start} and {stop})")
    return np.linspace(start, stop, int(count))


def grid(x: Sequence[float], y: Sequence[float], z: Sequence[float]) -> np.ndarray:
    """(n, 3) board centres, m: every combination of the three axes (axis_values), x slowest."""
    xs, ys, zs = axis_values("--x", x), axis_values("--y", y), axis_values("--z", z)
    centres = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1).reshape(-1, 3)
    return validate_centres(centres, "--x/--y/--z")


def validate_centres(centres, field: str) -> np.ndarray:
    """(n, 3) finite board centres the arm could face (plan_io.board_centre_problem), no duplicates."""
    c = np.asarray(centres, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3 or len(c) == 0:
        raise SweepError(f"{field}: expected a non-empty list of [x, y, z] board centres, got shape {c.shape}")
    if len(c) > 100_000:
        raise SweepError(f"{field}: {len(c)} boards, allowed 1 .. 100000")
    for i, (x, y, z) in enumerate(c):
        problem = plan_io.board_centre_problem(float(x), float(y), float(z)) if np.all(np.isfinite((x, y, z))) else "not finite"
        if problem:
            raise SweepError(f"{field}: board {i} at ({x:g}, {y:g}, {z:g}) m: {problem}")
    rounded = {tuple(np.round(r, 9)) for r in c}
    if len(rounded) != len(c):
        raise SweepError(f"{field}: {len(c) - len(rounded)} board centre(s) listed twice")
    return c


def read_boards_file(path: str | os.PathLike) -> np.ndarray:
    """Board centres from a JSON file: a list of [x, y, z] in m (or {"centres": [...]})."""
    try:
        data = json.loads(pathlib.Path(path).read_text())
    except (OSError, ValueError) as e:
        raise SweepError(f"--boards: cannot read {str(path)!r} as JSON ({e})") from None
    if isinstance(data, dict):
        data = data.get("centres")
    try:
        return validate_centres(np.asarray(data, dtype=float), "--boards")
    except (TypeError, ValueError) as e:
        if isinstance(e, SweepError):
            raise
        raise SweepError(f"--boards: {str(path)!r}: expected a list of [x, y, z] numbers, m (each board three numbers)") from None


def chain_order(centres: np.ndarray) -> list[int]:
    """Board indices along a greedy nearest-neighbour path from board 0 (ties: lower index), so that
    each board's predecessor is a near one to warm-start from."""
    c = np.asarray(centres, float)
    left = list(range(1, len(c)))
    order = [0]
    while left:
        d = np.linalg.norm(c[left] - c[order[-1]], axis=1)
        order.append(left.pop(int(np.argmin(d))))
    return order


def shard_indices(centres: np.ndarray, shard: int, shards: int) -> list[int]:
    """Shard `shard` (0-based) of `shards`: its contiguous piece of chain_order (piece sizes differ by at
    most one; together the pieces hold every board once)."""
    if not (1 <= shards and 0 <= shard < shards):
        raise SweepError(f"--shard: {shard + 1}/{shards}, allowed I/N with 1 <= I <= N")
    order = chain_order(centres)
    bounds = np.linspace(0, len(order), shards + 1).round().astype(int)
    return order[bounds[shard] : bounds[shard + 1]]


def journal_path(out: pathlib.Path, shard: int, shards: int) -> pathlib.Path:
    return out / f"sweep-{shard + 1}-of-{shards}.jsonl"


def records(out: str | os.PathLike) -> dict[int, dict]:
    """Every finished board in OUT's journals, by board index (a board in two journals: the first one
    in file-name order)."""
    found: dict[int, dict] = {}
    for path in sorted(pathlib.Path(out).glob("sweep-*-of-*.jsonl")):
        for rec in journal.read(path):
            found.setdefault(int(rec["index"]), rec)
    return found


def write_spec(out: str | os.PathLike, spec: dict) -> None:
    """Stores the sweep's boards and settings in OUT/sweep.json, or checks that the stored ones are
    these (a rerun must not mix the journal lines of two sweeps)."""
    out = pathlib.Path(out)
    spec = dict(spec, schema=SPEC_SCHEMA)
    path = out / SPEC_FILE
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            old = None
        if old != json.loads(json.dumps(spec)):
            raise SweepError(f"--out: {str(out)!r} holds another sweep ({SPEC_FILE}: other boards or settings); "
                             "use another --out, or remove it to start over")  # fmt: skip
        return
    plan_io.atomic_write_text(path, json.dumps(spec, indent=1))


def warm_source(index: int, centres: np.ndarray, solved: dict[int, dict]) -> int | None:
    """The solved board nearest to board `index` that has release states, within WARM_RADIUS (None: cold)."""
    near = [(float(np.linalg.norm(np.subtract(centres[j], centres[index]))), j)
            for j, rec in solved.items() if rec.get("release_states")]  # fmt: skip
    near = [(d, j) for d, j in near if d <= WARM_RADIUS]
    return min(near)[1] if near else None  # ties: the lower index


# solve_board(index, centre (3,), warm_states (m, 14) or None, board_dir) -> outcome dict (the
# journal fields of `outcome`, and "release_states"); it writes board_dir/plan.json.
SolveBoard = Callable[[int, np.ndarray, "np.ndarray | None", pathlib.Path], dict]


def remaining_seconds(walls: Sequence[float], boards_left: int) -> float | None:
    """A guess of the seconds the shard still needs: boards_left times the median wall time of its
    finished boards after the first (which compiles), or of the first alone. None when none is left."""
    if boards_left <= 0 or not walls:
        return None
    typical = float(np.median(walls[1:] if len(walls) > 1 else walls))
    return boards_left * typical


def run_shard(centres: np.ndarray, out: str | os.PathLike, solve_board: SolveBoard, shard: int = 0, shards: int = 1,
              progress: Callable[[str], None] = print) -> list[dict]:  # fmt: skip
    """Solves this shard's boards that no journal of OUT holds yet, in chain order, appending one
    journal line per finished board. Returns the records it appended."""
    out = pathlib.Path(out)
    mine = shard_indices(centres, shard, shards)
    solved = records(out)
    todo = [i for i in mine if i not in solved]
    tag = f"shard {shard + 1}/{shards}"
    progress(f"{tag}: {len(mine)} boards, {len(mine) - len(todo)} already in the journals, {len(todo)} to solve")
    new = []
    for n, i in enumerate(todo):
        src = warm_source(i, centres, solved)
        warm = None if src is None else np.asarray(solved[src]["release_states"], float)
        t0 = time.perf_counter()
        outcome = solve_board(i, np.asarray(centres[i]), warm, out / "boards" / f"{i:04d}")
        rec = board_record(i, centres, outcome, f"{shard + 1}/{shards}", src)
        rec.setdefault("wall_s", round(time.perf_counter() - t0, 1))
        journal.append(journal_path(out, shard, shards), rec)
        solved[i] = rec
        new.append(rec)
        left = remaining_seconds([r["wall_s"] for r in new], len(todo) - n - 1)
        progress(f"{tag}: {bar(n + 1, len(todo), 12)} {board_line(rec, centres)}{'' if left is None else f'; ~{left:.0f} s left'}")
    return new


def board_record(index: int, centres: np.ndarray, outcome: dict, shard: str, warm_from: int | None) -> dict:
    """The journal line of a solved board: its index, centre (m), who solved it (`shard`), its warm
    source and the solver's outcome, with at most MAX_WARM_STATES release states as plain lists."""
    rec = dict(index=index, centre=[float(v) for v in centres[index]], shard=shard, warm_from=warm_from, **outcome)
    states = np.asarray(rec.get("release_states", []), float).reshape(-1, 14)[:MAX_WARM_STATES]
    rec["release_states"] = [[float(v) for v in s] for s in states]
    return rec


def board_line(rec: dict, centres: np.ndarray) -> str:
    """One progress line's worth of a journal record: the board, its error at the search's step, the
    converged verdict and hit, the pad sensitivity (2x softer pads), flags, warm source and wall time."""
    i, src = rec["index"], rec.get("warm_from")
    err, cerr, pads = rec.get("error_mm"), rec.get("converged_error_mm"), rec.get("pad_sensitivity_mm")
    verdict = "" if rec.get("converged") is None else ("converged" if rec["converged"] else "UNCONVERGED")
    conv = "" if cerr is None and not verdict else f"; {verdict} {'miss' if cerr is None else f'{cerr:.1f} mm'}"
    soft = "" if pads is None else f", soft pads {pads:.1f} mm"
    return (f"#{i} ({', '.join(f'{v:g}' for v in centres[i])}) m: search {'miss' if err is None else f'{err:.1f} mm'}"
            f"{conv}{soft}{'' if rec.get('clean', True) else ' (flagged)'}; warm "
            f"{'none' if src is None else f'#{src}'}; {rec.get('wall_s', 0.0):.0f} s")  # fmt: skip


def summarise(centres: np.ndarray, out: str | os.PathLike, recs: dict[int, dict] | None = None) -> dict:
    """The sweep so far from all of OUT's journals (or `recs`, records(out) already read): counts,
    error percentiles over solved boards (mm), and how many are within GOAL_MM and clean."""
    recs = records(out) if recs is None else recs
    errs = np.array([np.inf if r.get("error_mm") is None else r["error_mm"] for r in recs.values()], float)
    finite = errs[np.isfinite(errs)]
    clean = np.array([bool(r.get("clean")) for r in recs.values()], bool)
    # a board counts within the goal only with its converged-physics check passed, at the converged hit
    conv = np.array([bool(r.get("converged")) for r in recs.values()], bool)
    cerr = np.array([np.inf if r.get("converged_error_mm") is None else r["converged_error_mm"] for r in recs.values()], float)
    pct = lambda q: None if len(finite) == 0 else round(float(np.percentile(finite, q)), 3)  # noqa: E731
    return {
        "boards": int(len(centres)),
        "done": int(len(recs)),
        "hit_board": int(len(finite)),
        "within_goal_clean": int(np.sum((cerr <= GOAL_MM) & clean & conv)),
        "checked": int(sum("converged" in r for r in recs.values())),
        "converged": int(conv.sum()),
        "within_goal_at_search_step": int(np.sum((errs <= GOAL_MM) & clean)),
        "converged_error_mm_median": None if not np.isfinite(cerr).any() else round(float(np.median(cerr[np.isfinite(cerr)])), 3),
        "converged_error_mm_p90": None if not np.isfinite(cerr).any() else round(float(np.percentile(cerr[np.isfinite(cerr)], 90)), 3),
        "goal_mm": GOAL_MM,
        **_pad_summary(recs),
        "error_mm_median": pct(50),
        "error_mm_p90": pct(90),
        "error_mm_max": None if len(finite) == 0 else round(float(finite.max()), 3),
        "wall_s_total": round(float(sum(r.get("wall_s", 0.0) for r in recs.values())), 1),
        "rollouts_total": int(sum(r.get("rollouts", 0) for r in recs.values())),
        "warm_started": int(sum(r.get("warm_start") is True for r in recs.values())),
        "devices": sorted({str(r.get("device")) for r in recs.values()}),
        "missing": [i for i in range(len(centres)) if i not in recs],
        **_robust_summary(recs),
    }


def noisy_error_mm(rec: dict) -> float:
    """A hardened board's kept throw's validation fitness under the noise, mm (its "robust" record);
    NaN where the board was not hardened, inf where a validation draw missed."""
    rb = rec.get("robust")
    if rb is None:
        return float("nan")
    v = rb["validation_fitness_mm"][rb["choice"]]
    return float("inf") if v is None else float(v)


def _robust_summary(recs: dict[int, dict]) -> dict:
    """Summary fields of a sweep with hardened throws (none without): boards hardened, the median and
    largest validation fitness of the kept throws, mm, and how many kept the search's plan."""
    noisy = np.array([noisy_error_mm(r) for r in recs.values()], float)
    hardened = ~np.isnan(noisy)
    if not hardened.any():
        return {}
    fin = noisy[hardened & np.isfinite(noisy)]
    return {
        "robust_boards": int(hardened.sum()),
        "robust_objective": next(r["robust"]["objective"] for r in recs.values() if r.get("robust")),
        "noisy_error_mm_median": None if len(fin) == 0 else round(float(np.median(fin)), 3),
        "noisy_error_mm_max": None if len(fin) < hardened.sum() else round(float(fin.max()), 3),
        "robust_kept_plan": int(sum(r["robust"]["choice"] == "plan" for r in recs.values() if r.get("robust"))),
    }


def write_summary(centres: np.ndarray, out: str | os.PathLike) -> dict:
    """sweep_summary.json and one error map per board height (sweep_z<z>.png) from all journals."""
    out = pathlib.Path(out)
    recs = records(out)
    summary = summarise(centres, out, recs)
    figures = []
    if recs:
        from mjxdart.figures import plots

        idx = np.array(sorted(recs))
        c = np.asarray(centres, float)[idx]
        err = np.array([np.inf if recs[i].get("error_mm") is None else recs[i]["error_mm"] for i in idx], float)
        clean = np.array([bool(recs[i].get("clean")) for i in idx])
        cerr = np.array([np.inf if recs[i].get("converged_error_mm") is None else recs[i]["converged_error_mm"] for i in idx], float)
        conv = np.array([bool(recs[i].get("converged")) for i in idx])
        for z in np.unique(c[:, 2]):
            at = np.isclose(c[:, 2], z)
            png = out / f"sweep_z{z:.2f}.png"
            panels = {"simulated radial error (full MJX, the search's step)": err[at],
                      "clean throws only (no flag, every limit kept)": np.where(clean[at], err[at], np.nan)}  # fmt: skip
            if summary["checked"]:  # the converged-physics check's hits: what counts
                panels["converged physics (C float64), clean and converged only"] = np.where(clean[at] & conv[at], cerr[at], np.nan)
            noisy = np.array([noisy_error_mm(recs[i]) for i in idx], float)
            if not np.all(np.isnan(noisy)):  # hardened throws: their error under the noise as well
                panels[f"{summary['robust_objective']} error under noise (hardened)"] = noisy[at]
            plots.plot_sweep_heatmap(png, c[at], panels, title=f"board sweep at height {z:.2f} m: {int(at.sum())} boards",
                                     vmin=0.1, vmax=1000.0,
                                     missing_labels={k: "flagged" for k in list(panels)[1:3]})  # fmt: skip
            figures.append(str(png))
    summary["figures"] = figures
    plan_io.atomic_write_text(out / SUMMARY_FILE, json.dumps(summary, indent=1))
    return summary


def outcome(plan, result, stats, board_dir: pathlib.Path) -> dict:
    """The journal fields of one solved board (finite JSON: a miss has error_mm None)."""
    err = float(result.error)
    hit = [float(v) for v in np.asarray(result.hit_board)]
    from mjxdart.optim import search
    from mjxdart.physics import board as board_mod
    from mjxdart.physics import rollout

    flags = [k for k in rollout.FLAGS if bool(getattr(result, k))]

    return {
        "error_mm": round(err * 1e3, 4) if np.isfinite(err) else None,
        "hit_board_m": hit if np.all(np.isfinite(hit)) else None,
        "score": board_mod.describe(int(result.points), int(result.sector), int(result.ring)),
        "flags": flags,
        "limits_violated": list(plan.limit_report.violated),
        "clean": search.is_clean(plan, result),  # the warm-start policy's test
        "release_nlp": plan.release.status,
        "warm_start": stats.get("warm_start"),
        "kept": stats.get("kept"),  # after a rejected warm start: "warm" or "cold" (search.solve_throw)
        "rollouts": int(stats["rollouts"]),
        "nlp_solves": int(stats.get("nlp_solves", 0)),
        "wall_s": round(float(stats["wall_s"]), 1),
        "device": str(stats.get("device")),
        "plan": f"boards/{board_dir.name}/plan.json",  # relative to the sweep's OUT
        "release_states": np.asarray(stats.get("release_states", np.zeros((0, 14))), float).reshape(-1, 14),
    }


@dataclasses.dataclass(frozen=True)
class SearchSolver:
    """solve_board for run_shard: search.solve_throw with one limits preset and SearchOptions, the
    board's key fold_in(PRNGKey(seed), index), writing the board's plan.json. With `noise` (a
    rollout.ThrowNoise), every board's throw is then hardened against it (robust.harden_plan with
    `robust_options`, key fold_in(board key, 1), as `throw --robust-timing` does with its key): the
    plan and the journal's error are the hardened throw's, the journal's "robust" its robust.report."""

    preset: str
    options: object  # search.SearchOptions
    seed: int = 0
    progress: Callable[[str], None] = lambda s: None
    noise: object | None = None  # rollout.ThrowNoise
    robust_options: object | None = None  # robust.RobustOptions (None: its defaults)
    check_substeps: int | None = None  # mjxdart.reference.convergence's reference substeps; None: no check

    def __call__(self, index: int, centre: np.ndarray, warm_states, board_dir: pathlib.Path) -> dict:
        import jax

        from mjxdart.optim import search
        from mjxdart.physics import board as board_mod
        from mjxdart.physics import drag as drag_mod
        from mjxdart.physics import scene as scene_mod
        from mjxdart.planning import limits as limits_mod

        scene = scene_mod.load_scene()  # one object per file in a process: compiled programs are shared
        drag = drag_mod.WeathervaneDrag()
        key = jax.random.fold_in(jax.random.PRNGKey(self.seed), index)
        log = lambda s: self.progress(f"  #{index}: {s}")  # noqa: E731
        plan, result, stats = search.solve_throw(key, board_mod.board_at(centre), limits_mod.get_limits(self.preset),
                                                 self.options, drag, scene, log, warm_states=warm_states)  # fmt: skip
        robust_report = None
        if self.noise is not None:
            from mjxdart.optim import robust

            ropts = self.robust_options or robust.RobustOptions()
            nominal = float(result.error)
            plan, result, info = robust.harden_plan(plan, result, self.noise, jax.random.fold_in(key, 1), ropts, scene, drag, log,
                                                    stats.get("lanes"))  # fmt: skip
            stats = dict(stats, wall_s=stats["wall_s"] + info["wall_s"], rollouts=stats["rollouts"] + info["rollouts"])
            robust_report = robust.report(info, ropts, nominal)
        board_dir.mkdir(parents=True, exist_ok=True)
        d = plan_io.write_plan(board_dir / "plan.json", plan, result, scene, drag)
        rec = outcome(plan, result, stats, board_dir)
        if robust_report is not None:
            rec["robust"] = robust_report
        if self.check_substeps is not None:
            from mjxdart.reference import convergence

            check = convergence.check_plan_file(board_dir / "plan.json", d, self.check_substeps)
            rec.update(converged_record(check))
            log(convergence.describe(check))
        return rec


def converged_record(check: dict) -> dict:
    """The journal fields of a board's converged-physics check (mjxdart.reference.convergence.check_plan)."""
    from mjxdart.reference import convergence

    e = check["converged_error_m"]
    return {
        "converged": bool(check["converged"]),
        "converged_error_mm": round(e * 1e3, 4) if np.isfinite(e) else None,
        "converged_hit_board_m": check["converged_hit_board_m"] if np.isfinite(e) else None,
        "halving_shift_mm": round(check["halving_shift_m"] * 1e3, 4) if np.isfinite(check["halving_shift_m"]) else None,
        "recorded_shift_mm": None if check["recorded_shift_m"] is None or not np.isfinite(check["recorded_shift_m"])
        else round(check["recorded_shift_m"] * 1e3, 4),
        "check_substeps": [int(r["substeps"]) for r in check["hits"]],
        "pad_sensitivity_mm": None if (pads := convergence.pad_sensitivity_mm(check)) is None else round(pads, 4),
    }


def _pad_summary(recs: dict) -> dict:
    """Summary fields of the boards' pad sensitivity (mm, converged boards only): median, largest, and
    how many boards' hits move less than GOAL_MM with twice as soft pads."""
    pads = np.array([r["pad_sensitivity_mm"] for r in recs.values()
                     if r.get("converged") and r.get("pad_sensitivity_mm") is not None], float)  # fmt: skip
    if len(pads) == 0:
        return {"pad_sensitivity_mm_median": None, "pad_sensitivity_mm_max": None, "pad_insensitive": 0}
    return {"pad_sensitivity_mm_median": round(float(np.median(pads)), 3), "pad_sensitivity_mm_max": round(float(pads.max()), 3),
            "pad_insensitive": int(np.sum(pads <= GOAL_MM))}  # fmt: skip


def spawn_workers(argv: Sequence[str], workers: int, progress: Callable[[str], None] = print) -> int:
    """Runs `mjxdart sweep ARGV --shard I/N` for I = 1..workers as child processes, worker I pinned to
    GPU I (CUDA_VISIBLE_DEVICES: the I-th id of the parent's list, else I - 1). On a CPU-only machine the
    workers share the cores: each is told its share ($MJXDART_CORES, mjxdart.runtime.cpu_cores), over which its
    search splits the release NLP (release.cpu_parts). Returns 0 if every
    worker did, else the first failing exit code."""
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    ids = [s for s in visible.split(",") if s.strip()] if visible else [str(i) for i in range(workers)]
    share = str(cpu_cores.worker_share(workers))
    procs = []
    for i in range(workers):
        env = dict(os.environ, CUDA_VISIBLE_DEVICES=ids[i % len(ids)], **{cpu_cores.CORES_ENV: share})
        cmd = [sys.executable, "-m", "mjxdart.cli", "sweep", *argv, "--shard", f"{i + 1}/{workers}"]
        procs.append(subprocess.Popen(cmd, env=env))
    progress(f"{workers} workers started (pids {', '.join(str(p.pid) for p in procs)})")
    codes = []
    try:
        codes = [p.wait() for p in procs]
    except KeyboardInterrupt:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait()
        raise
    bad = [c for c in codes if c != 0]
    return bad[0] if bad else 0


def slurm_commands(argv: Sequence[str], tasks: int, out: str) -> list[str]:
    """The shell lines of a Slurm batch script that runs `mjxdart sweep ARGV` as a job array of `tasks`
    tasks, task I solving shard I/N into the shared folder `out` (the process backend's --shard), and
    the line that writes the summary once every task is done. Printed by `mjxdart sweep --slurm N` (docs/sweeps.md)."""
    args = shlex.join(argv)
    return [
        "#!/bin/bash",
        f"#SBATCH --array=1-{tasks}",
        "#SBATCH --gpus-per-task=1",
        "#SBATCH --job-name=mjxdart-sweep",
        f"mjxdart sweep {args} --out {out} --shard ${{SLURM_ARRAY_TASK_ID}}/{tasks}",
        f"# after the array: mjxdart sweep {args} --out {out}   (every board is in the journals: it only "
        "writes sweep_summary.json and the figures)",
    ]
