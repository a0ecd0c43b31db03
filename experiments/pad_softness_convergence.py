"""Does a softer pad contact make the 1 ms model's release converge, over many throws, not one?

experiments/timestep_convergence.py and experiments/release_levers.py measured ONE throw (the kept
default plan): its hit at the scene's 1 ms step is 133 mm from its 0.125 ms hit with the scene's
2 ms pad time constant, 13.9 mm with a 5 ms one, 239 mm with 10 ms. A single throw cannot say
whether 5 ms is a better model or a lucky draw, because the loaded release makes the hit a rough
function of the throw. This experiment asks the same question of a population: the default plan and
N - 1 throws around it (each release joint angle moved by a normal draw of SIGMA_Q rad, each release
joint speed scaled by 1 + a normal draw of SIGMA_V; explicit seed), every throw in C MuJoCo float64
(mjxdart.reference.c_reference) at the scene's 1 ms step and at FINE (1/16 ms: within ~3 mm of 1/32 ms on the
default plan), for each pad solref time constant of TIME_CONSTANTS. Per time constant it reports
the shift of the 1 ms hit from the same throw's fine hit (median, 90th percentile, max, how many
within 5 mm), the shift's mean vector and its scatter about it (a common bias could be aimed off;
the scatter could not), and how far the perturbations alone spread the hits on each grid.

The shift is the part of a 1 ms hit that belongs to the discretisation, not to the physics: the
search's sub-mm hits are hits of the 1 ms model, and a shift of S mm means the continuous-time
throw lands about S mm elsewhere. A time constant whose shifts are small over the whole population
is one the 1 ms model resolves.

Run: python experiments/pad_softness_convergence.py [--throws 16] [--seed 0]   (~10 minutes, 2-core CPU)
Writes experiments/results/pad_softness_convergence_cpu.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)  # the commands derived in float64, like the C MuJoCo stepping
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjxdart.io import plan_io  # noqa: E402
from mjxdart.physics import drag as drag_mod  # noqa: E402
from mjxdart.physics import rollout  # noqa: E402
from mjxdart.reference import c_reference  # noqa: E402
from mjxdart.runtime.process import configure_process  # noqa: E402

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

RESULTS = pathlib.Path(__file__).resolve().parent / "results"
DEFAULT_PLAN = RESULTS / "default_plan_cpu.json"
TIME_CONSTANTS = (0.002, 0.003, 0.005, 0.01)  # s; 0.002 is the scene's
COARSE, FINE = 0.001, 6.25e-5  # s
SIGMA_Q = 0.002  # rad, per release joint angle
SIGMA_V = 0.01  # relative, per release joint speed


def population(params, n: int, seed: int) -> list:
    """The plan's ThrowParams and n - 1 perturbed copies (numpy Generator(seed): reproducible)."""
    rng = np.random.default_rng(seed)
    q0, v0 = np.asarray(params.q_release, np.float64), np.asarray(params.v_release, np.float64)
    out = [params]
    for _ in range(n - 1):
        q = q0 + rng.normal(0.0, SIGMA_Q, q0.shape)
        v = v0 * (1.0 + rng.normal(0.0, SIGMA_V, v0.shape))
        out.append(params.replace(q_release=jnp.asarray(q), v_release=jnp.asarray(v)))
    return out


def summary(coarse_mm: np.ndarray, fine_mm: np.ndarray) -> dict:
    """Statistics of one time constant's hits (n, 2) mm in board coordinates on the two grids (NaN rows:
    the dart never reached the board plane there): the shift's size (median, p90, max, within 5 mm),
    its mean vector (a bias common to the throws) and its rms scatter about that mean, and the rms
    spread of each grid's hits about their mean (how far the perturbations alone move a hit)."""
    ok = np.isfinite(coarse_mm).all(axis=1) & np.isfinite(fine_mm).all(axis=1)
    c, f = coarse_mm[ok], fine_mm[ok]
    d = f - c
    s = np.linalg.norm(d, axis=1)
    rms = lambda x: float(np.sqrt(((x - x.mean(axis=0)) ** 2).sum(axis=1).mean()))  # noqa: E731
    if not s.size:
        return {"throws": int(len(coarse_mm)), "both_grids_crossed_board": 0}
    return {"throws": int(len(coarse_mm)), "both_grids_crossed_board": int(ok.sum()),
            "shift_median_mm": float(np.median(s)), "shift_p90_mm": float(np.percentile(s, 90)),
            "shift_max_mm": float(s.max()), "shift_within_5mm": int((s <= 5.0).sum()),
            "shift_mean_vector_mm": d.mean(axis=0).tolist(), "shift_scatter_rms_mm": rms(d),
            "coarse_hit_spread_rms_mm": rms(c), "fine_hit_spread_rms_mm": rms(f)}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plan", default=str(DEFAULT_PLAN), help="a saved plan.json (default: the kept main-job plan)")
    ap.add_argument("--throws", type=int, default=16, help="population size, the plan included (>= 1)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the perturbations")
    ap.add_argument("--time-constants", default=",".join(f"{x:g}" for x in TIME_CONSTANTS),
                    help="comma-separated pad solref time constants, s")  # fmt: skip
    ap.add_argument("--out", default=str(RESULTS / "pad_softness_convergence_cpu.json"))
    args = ap.parse_args()
    if args.throws < 1:
        ap.error(f"--throws: {args.throws}, allowed >= 1")
    tcs = [float(x) for x in args.time_constants.split(",")]
    if not all(0.0 < x <= 1.0 for x in tcs):
        ap.error(f"--time-constants: {args.time_constants!r}, allowed 0 < value <= 1 s each")
    params, rcfg, board = rollout.throw_from_plan(plan_io.read_plan(args.plan))
    cfg = rcfg.trajectory
    throws = population(params, args.throws, args.seed)
    drag = drag_mod.WeathervaneDrag()
    out = {"date": time.strftime("%Y-%m-%d"), "engine": "C MuJoCo float64", "mujoco": mujoco.__version__,
           "plan": args.plan, "seed": args.seed, "sigma_q_rad": SIGMA_Q, "sigma_v_rel": SIGMA_V,
           "coarse_s": COARSE, "fine_s": FINE, "cases": []}  # fmt: skip
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for tc in tcs:
            hits = {}
            for dt in (COARSE, FINE):
                scene = c_reference.scene_variant(tmp, dt, tc)  # one scene per grid: its command program compiles once
                rows = []
                for p in throws:
                    ctrl, qpos0 = c_reference.command_series(scene, p, cfg.kind, cfg.steps * cfg.dt, cfg.position_limit)
                    hit, _, t_contact = c_reference.c_mujoco_hit(scene, ctrl, qpos0, board, drag)
                    rows.append((hit, t_contact))
                hits[dt] = rows
            coarse = np.array([h for h, _ in hits[COARSE]])
            fine = np.array([h for h, _ in hits[FINE]])
            shifts = np.linalg.norm(coarse - fine, axis=1) * 1e3
            case = {"pad_time_constant_s": tc, **summary(coarse * 1e3, fine * 1e3),
                    "throws_detail": [{"coarse_hit_m": c.tolist(), "fine_hit_m": f.tolist(), "shift_mm": float(s),
                                       "last_pad_contact_coarse_s": hits[COARSE][i][1],
                                       "last_pad_contact_fine_s": hits[FINE][i][1]}
                                      for i, (c, f, s) in enumerate(zip(coarse, fine, shifts, strict=True))]}  # fmt: skip
            out["cases"].append(case)
            if not case["both_grids_crossed_board"]:
                print(f"pad time constant {tc * 1e3:g} ms: no throw reached the board on both grids", flush=True)
                continue
            print(f"pad time constant {tc * 1e3:g} ms: 1 ms vs {FINE * 1e3:g} ms shift median "
                  f"{case['shift_median_mm']:.1f} mm, p90 {case['shift_p90_mm']:.1f}, max {case['shift_max_mm']:.1f}; "
                  f"{case['shift_within_5mm']}/{case['both_grids_crossed_board']} within 5 mm; mean shift "
                  f"{np.round(case['shift_mean_vector_mm'], 1)} mm, scatter about it {case['shift_scatter_rms_mm']:.1f} mm "
                  f"rms; hits spread {case['coarse_hit_spread_rms_mm']:.1f} / {case['fine_hit_spread_rms_mm']:.1f} mm rms; "
                  f"plan itself {shifts[0]:.1f} mm ({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    plan_io.atomic_write_text(args.out, json.dumps(out, indent=1) + "\n")  # an interrupted run leaves the old file
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
