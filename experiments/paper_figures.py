"""Analogues of the seed paper's Figs. 5-7 for one throw: the reference throw, or a saved plan.json.

Fig. 5: distance between the predicted (rigid release at the planned state, drag-integrated) and the
simulated dart path after release. Fig. 6: angle between the dart and the gripper (link 7) frames
during the ramp. Fig. 7: translation of the dart relative to its grasp during the ramp. Drawn by
mjxdart.figures.plots.plot_paper_diagnostics.

Run: python experiments/paper_figures.py [plan.json] [-o experiments/figures/paper_figures.png]
"""

from __future__ import annotations

import argparse
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from mjxdart.figures import plots
from mjxdart.io import plan_io
from mjxdart.physics import drag as drag_mod
from mjxdart.physics import flight, kinematics, rollout
from mjxdart.physics import scene as scene_mod
from mjxdart.planning import trajectory
from mjxdart.runtime.process import configure_process

configure_process()  # the XLA:CPU flag and full matmul precision for this script (mjxdart.runtime.process)

OUT = pathlib.Path(__file__).resolve().parent / "figures" / "paper_figures.png"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan", nargs="?", help="plan.json from mjxdart throw (default: the reference throw)")
    ap.add_argument("-o", "--output", default=str(OUT))
    args = ap.parse_args(argv)
    scene = scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    drag = drag_mod.WeathervaneDrag()
    if args.plan:
        params, cfg, board = rollout.throw_from_plan(plan_io.read_plan(args.plan), record=True)
        name = f"plan {pathlib.Path(args.plan).name} (mjxdart throw)"
    else:
        params, board = rollout.reference_throw(scene, chain)
        cfg = rollout.RolloutConfig(trajectory=trajectory.TrajectoryConfig(kind="ballistic", steps=500), record=True)
        name = "reference throw"
    r = jax.jit(lambda p, b: rollout.simulate_throw(scene, chain, cfg, p, b, drag))(
        params, jax.tree.map(jnp.asarray, board)
    )
    t = np.asarray(r.series["t"])
    t_rel = float(r.release_time)
    plan = trajectory.make_plan(params, cfg.trajectory, chain=chain)
    # Simulated dart COM path from the PLANNED release time (the predictor's start): MJX steps up to the
    # handoff, then the dart-only RK4 flight (its first point is the handoff state).
    keep = (t >= float(plan.release_time) - 1e-9) & (t <= float(r.handoff_time) + 1e-9)
    sim_mjx = np.asarray(r.series["dart_pos"])[keep]
    sim = np.concatenate([sim_mjx, np.asarray(r.series["flight_path"])[1:]])
    # Predicted: rigid release at the planned state at the physical release time.
    planned = kinematics.dart_release_state(chain, params.q_release, params.v_release)
    pred = flight.flight_series(body, drag, planned, cfg.trajectory.dt, sim.shape[0] - 1)
    n = min(sim.shape[0], int((float(r.time_of_flight) + t_rel - float(plan.release_time)) / cfg.trajectory.dt))
    err = np.linalg.norm(sim[:n] - np.asarray(pred.pos)[:n], axis=1)
    ramp = (t >= cfg.trajectory.t_start) & (t <= t_rel)
    plots.plot_paper_diagnostics(
        args.output, np.arange(n) * cfg.trajectory.dt, err, t[ramp], np.asarray(r.series["slip_angle"])[ramp],
        np.asarray(r.series["slip_translation"])[ramp], float(plan.open_time),
        title=f"{name}: hit {np.round(np.asarray(r.hit_board) * 1e3, 1)} mm from the bull; "
              f"contact after release: {bool(r.contact_after_release)}",
    )  # fmt: skip
    print(
        f"max path error {err.max() * 100:.2f} cm, final {err[-1] * 100:.2f} cm; "
        f"max slip {np.degrees(float(r.slip_angle)):.3f} deg / {float(r.slip_translation) * 1e3:.3f} mm; {args.output}"
    )


if __name__ == "__main__":
    main()
