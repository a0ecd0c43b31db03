"""Analogues of the seed paper's Figs. 5-7 for one throw (the reference throw, or a plan.json).

Fig. 5: distance between the predicted (rigid release at the planned state, drag-integrated) and the
simulated dart path after release. Fig. 6: angle between the dart and the gripper (link 7) frames
during the ramp. Fig. 7: translation of the dart relative to its grasp during the ramp.

Run: python experiments/paper_figures.py  (writes experiments/figures/paper_figures.png)
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mjxdart import drag as drag_mod  # noqa: E402
from mjxdart import flight, kinematics, rollout, trajectory  # noqa: E402
from mjxdart import scene as scene_mod  # noqa: E402

OUT = pathlib.Path(__file__).resolve().parent / "figures" / "paper_figures.png"


def main() -> None:
    scene = scene_mod.load_scene()
    chain, body = kinematics.chain_from_scene(scene), flight.dart_body_from_scene(scene)
    params, board = rollout.reference_throw(scene, chain)
    drag = drag_mod.WeathervaneDrag()
    cfg = rollout.RolloutConfig(trajectory=trajectory.TrajectoryConfig(kind="ballistic", steps=500), record=True)
    r = jax.jit(lambda p, b: rollout.simulate_throw(scene, chain, cfg, p, b, drag))(
        params, jax.tree.map(jnp.asarray, board)
    )
    t = np.asarray(r.series["t"])
    t_rel = float(r.release_time)
    plan = trajectory.make_plan(params, cfg.trajectory, chain=chain)
    # Simulated dart COM path from the PLANNED release time (the predictor's start): MJX steps, then RK4.
    sim_mjx = np.asarray(r.series["dart_pos"])[t >= float(plan.release_time) - 1e-9]
    sim = np.concatenate([sim_mjx, np.asarray(r.series["flight_path"])[1:]])
    # Predicted: rigid release at the planned state at the physical release time.
    planned = kinematics.dart_release_state(chain, params.q_release, params.v_release)
    pred = flight.flight_series(body, drag, planned, cfg.trajectory.dt, sim.shape[0] - 1)
    n = min(sim.shape[0], int((float(r.time_of_flight) + t_rel - float(plan.release_time)) / cfg.trajectory.dt))
    err = np.linalg.norm(sim[:n] - np.asarray(pred.pos)[:n], axis=1)
    ramp = (t >= cfg.trajectory.t_start) & (t <= t_rel)

    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    ax[0].plot(np.arange(n) * cfg.trajectory.dt, err * 100)
    ax[0].set(
        xlabel="time after the planned release (s)", ylabel="predicted vs simulated (cm)", title="Fig. 5 analogue"
    )
    ax[1].plot(t[ramp], np.degrees(np.asarray(r.series["slip_angle"])[ramp]))
    ax[1].set(xlabel="time (s)", ylabel="dart vs grasp angle (deg)", title="Fig. 6 analogue")
    ax[2].plot(t[ramp], np.asarray(r.series["slip_translation"])[ramp] * 1e3)
    ax[2].set(xlabel="time (s)", ylabel="dart vs grasp translation (mm)", title="Fig. 7 analogue")
    for a in ax[1:]:
        a.axvline(float(plan.open_time), color="k", ls=":", lw=1, label="opening commanded")
        a.legend(fontsize=8)
    fig.suptitle(f"Reference throw: hit {np.asarray(r.hit_board) * 1e3} mm from the predicted point; "
                 f"contact after release: {bool(r.contact_after_release)}", fontsize=10)  # fmt: skip
    fig.tight_layout()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT, dpi=110)
    print(
        f"max path error {err.max() * 100:.2f} cm, final {err[-1] * 100:.2f} cm; "
        f"max slip {np.degrees(float(r.slip_angle)):.3f} deg / {float(r.slip_translation) * 1e3:.3f} mm; {OUT}"
    )


if __name__ == "__main__":
    main()
