"""Timestep convergence of the simulated throw: the same continuous-time throw on finer and coarser grids.

Every simulated hit mjxdart reports (the search's, `mjxdart simulate`'s, the C MuJoCo replay's) is
the hit of the scene's 1 ms discretisation. This experiment asks how far that is from the
continuous-time model: it takes a throw's parameters (trajectory.ThrowParams: release state, ramp
durations, gripper-open lead), derives its command series on grids of 2, 1, 0.5, 0.25 and
0.125 ms (trajectory.actuator_commands, the servo feed-forward for each grid's implicit damping),
runs each in plain C MuJoCo in float64 with the scene's timestep set to the grid step (drag applied
every step in float64, as `render.replay` does), and reports each grid's board hit and its shift
from the finest grid's. As a yardstick of how strongly the release amplifies small differences, each
grid also runs the same commands with every arm command moved by PERTURBATION rad (float32 rounding
of a command of ~2 rad is ~1e-7). Optionally the pad contacts' solref time constant is varied too (the scene's is
2 ms), to see whether a softer contact converges sooner.

Cases: the reference throw (rollout.reference_throw, a gentle 2 m/s tool throw) with a joint-space
coast (`smooth`: the tool path curves, so the pads carry the dart sideways while they open) and with
the `ballistic` coast (the gripper moves as the free dart would: no load on the pads while they
open), always; a saved
plan (e.g. the main job's plan.json) with --plan. A plan's parameters are taken from its
`trajectory.params`; its recorded hit is that of the 1 ms grid in MJX float32, so the 1 ms row here
is its float64 C MuJoCo replay.

Run: python experiments/timestep_convergence.py [--plan PLAN.json] [--time-constants 0.002,0.005]
Writes experiments/results/timestep_convergence_cpu.json and experiments/figures/timestep_convergence_cpu.png
(the shift from the finest grid against the grid step, one line per case and time constant) and prints one
line per case. experiments/results/default_plan_cpu.json is a main-job plan (`mjxdart throw`, 2-core CPU,
commit 306bc46) kept as an input for --plan.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)  # the drag rows in float64 like the rest of the C MuJoCo run
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjxdart.io import plan_io  # noqa: E402
from mjxdart.physics import drag as drag_mod  # noqa: E402
from mjxdart.physics import kinematics, rollout  # noqa: E402
from mjxdart.physics import scene as scene_mod  # noqa: E402
from mjxdart.planning import trajectory  # noqa: E402
from mjxdart.reference import c_reference  # noqa: E402
from mjxdart.runtime.process import configure_process  # noqa: E402

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

GRIDS = (0.002, 0.001, 0.0005, 0.00025, 0.000125)  # s
STATES_UNTIL = 0.6  # s: the state differences are kept up to here (ramp, release, early flight)
PERTURBATION = 1e-7  # rad added to every arm servo command for the sensitivity yardstick
RESULTS = pathlib.Path(__file__).resolve().parent / "results"


def convergence(params, kind: str, duration: float, board, pad_time_constant, tmp, drag, position_limit=None) -> dict:
    """One throw on every grid of GRIDS: hits (m), shifts from the finest grid (m), contact times (s)."""
    rows, traces = [], []
    for dt in GRIDS:
        scene = c_reference.scene_variant(tmp, dt, pad_time_constant)
        ctrl, qpos0 = c_reference.command_series(scene, params, kind, duration, position_limit)
        traces.append([])
        hit, t_hit, t_contact = c_reference.c_mujoco_hit(scene, ctrl, qpos0, board, drag, trace=traces[-1])
        nudged = ctrl.copy()
        nudged[:, scene.index.arm_actuators] += PERTURBATION
        hit_nudged, _, _ = c_reference.c_mujoco_hit(scene, nudged, qpos0, board, drag)
        rows.append({"dt": dt, "hit_board": hit.tolist(), "t_hit": t_hit, "last_pad_contact": t_contact,
                     "shift_from_perturbation_m": float(np.linalg.norm(hit_nudged - hit))})  # fmt: skip
    finest = np.asarray(rows[-1]["hit_board"])
    for r, tr in zip(rows, traces, strict=True):
        r["shift_from_finest_m"] = float(np.linalg.norm(np.asarray(r["hit_board"]) - finest))
        # State differences from the finest grid at the same times (until either run's trace ends).
        r["states_vs_finest"] = [
            {"t": round(a[0], 6), "arm_q_rad": float(np.abs(a[1] - b[1]).max()),
             "arm_qdot_rad_s": float(np.abs(a[2] - b[2]).max()),
             "dart_v_m_s": float(np.linalg.norm(a[3][:3] - b[3][:3])),
             "dart_omega_rad_s": float(np.linalg.norm(a[3][3:] - b[3][3:])), "contacts": a[4], "contacts_finest": b[4]}
            for a, b in zip(tr, traces[-1], strict=False)
            if a[0] <= STATES_UNTIL + 1e-9
        ]  # fmt: skip
    return {"grids": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--plan", default=None, help="a saved plan.json to study besides the reference throw")
    ap.add_argument("--time-constants", default="scene",
                    help="comma-separated pad solref time constants, s ('scene': the scene's own)")  # fmt: skip
    ap.add_argument("--reference-kinds", default="smooth,ballistic",
                    help="trajectory kinds to run the reference throw's release state with (comma-separated)")  # fmt: skip
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    tcs = [None if t == "scene" else float(t) for t in args.time_constants.split(",")]
    for k in args.reference_kinds.split(","):
        if k not in trajectory.KINDS:
            raise SystemExit(f"--reference-kinds: {k!r}, allowed {', '.join(trajectory.KINDS)}")
    for t in tcs:
        if t is not None and not 0.0 < t <= 1.0:
            raise SystemExit(f"--time-constants: {t!r}, allowed 0 < value <= 1 s (or 'scene')")
    scene = scene_mod.load_scene()
    chain = kinematics.chain_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    params = params.replace(q_release=jnp.asarray(params.q_release, jnp.float64), v_release=jnp.asarray(params.v_release, jnp.float64))
    cases = [(f"reference throw, {k}", params, k, 0.5, board, None) for k in args.reference_kinds.split(",")]
    if args.plan:
        d = plan_io.read_plan(args.plan)
        p, cfg, b = rollout.throw_from_plan(d)
        cases.append((f"plan {args.plan}", p, cfg.trajectory.kind, cfg.trajectory.steps * cfg.trajectory.dt, b,
                      cfg.trajectory.position_limit))  # fmt: skip
    drag = drag_mod.WeathervaneDrag()
    device = "cpu"
    out = {"date": time.strftime("%Y-%m-%d"), "engine": "C MuJoCo float64", "mujoco": mujoco.__version__,
           "perturbation_rad": PERTURBATION, "cases": []}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for label, p, kind, duration, b, limit in cases:
            for tc in tcs:
                r = convergence(p, kind, duration, b, tc, pathlib.Path(tmp), drag, limit)
                r.update(case=label, kind=kind, pad_time_constant=tc or float(scene.mj_model.pair_solref[0, 0]))
                out["cases"].append(r)
                shifts = ", ".join(f"{g['dt'] * 1e3:g} ms {g['shift_from_finest_m'] * 1e3:.1f}" for g in r["grids"][:-1])
                nudge = ", ".join(f"{g['dt'] * 1e3:g} ms {g['shift_from_perturbation_m'] * 1e3:.2f}" for g in r["grids"])
                print(f"{label}, pad time constant {r['pad_time_constant'] * 1e3:g} ms: hit on the 0.125 ms grid "
                      f"{np.round(np.asarray(r['grids'][-1]['hit_board']) * 1e3, 1)} mm; shift from it (mm): {shifts}; "
                      f"shift from a {PERTURBATION:g} rad command nudge (mm): {nudge}",
                      flush=True)  # fmt: skip
                one_ms = next(g for g in r["grids"] if g["dt"] == 0.001)
                for s in one_ms["states_vs_finest"]:
                    if 0.25 <= s["t"] <= 0.45 and tc is tcs[0]:  # the release window, the first time constant
                        print(f"    1 ms vs finest at t={s['t']:.2f} s: arm q {s['arm_q_rad']:.1e} rad, qdot "
                              f"{s['arm_qdot_rad_s']:.1e} rad/s; dart v {s['dart_v_m_s'] * 1e3:.1f} mm/s, omega "
                              f"{s['dart_omega_rad_s']:.2f} rad/s; contacts {s['contacts']}/{s['contacts_finest']}")  # fmt: skip
    path = pathlib.Path(args.out) if args.out else RESULTS / f"timestep_convergence_{device}.json"
    path.write_text(to_json(out))
    figure = path.parent.parent / "figures" / (path.stem + ".png") if not args.out else path.with_suffix(".png")
    plot(out, figure)
    print(f"wrote {path}, {figure}")


def to_json(out: dict) -> str:
    """The results as JSON, one line per case, the traced state differences to 4 significant digits."""

    def short(x):
        if isinstance(x, float):
            return float(f"{x:.4g}")
        if isinstance(x, dict):
            return {k: short(v) for k, v in x.items()}
        if isinstance(x, list):
            return [short(v) for v in x]
        return x

    head = {k: v for k, v in out.items() if k != "cases"}
    cases = ",\n".join(json.dumps({**c, "grids": [{**g, "states_vs_finest": short(g["states_vs_finest"])} for g in c["grids"]]})
                         for c in out["cases"])  # fmt: skip
    return json.dumps(head)[:-1] + ', "cases": [\n' + cases + "\n]}\n"


def plot(out: dict, path: pathlib.Path) -> None:
    """Shift from the finest grid (mm) against the grid step (ms), log-log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for r in out["cases"]:
        g = r["grids"][:-1]
        label = f"{r['case'].split(' experiments')[0]}, pad tc {r['pad_time_constant'] * 1e3:g} ms"
        ax.loglog([x["dt"] * 1e3 for x in g], [max(x["shift_from_finest_m"] * 1e3, 1e-2) for x in g], "o-", label=label)
    ax.axhline(5.0, color="k", ls=":", lw=1)
    ax.text(0.26, 5.6, "5 mm (the issue's accuracy bar)", fontsize=8)
    ax.set_xlabel("grid step = scene timestep, ms")
    ax.set_ylabel(f"hit shift from the {GRIDS[-1] * 1e3:g} ms grid, mm")
    ax.set_title("Same continuous-time throw, C MuJoCo float64")
    ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
