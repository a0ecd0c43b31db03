"""What the pads carry while they open: the contact wrench on the dart through a plan's release.

For each plan: its stored command series held over the control period (as mjxdart.reference.convergence's
check) in C MuJoCo float64 at 1/--substeps of the control period, the scene's pads and then with
their solref time constant 2 -> 4 ms. Every physics step from the gripper's open command to the
last pad contact: the total contact force on the dart (world, N) and the contact torque about the
dart's centre of mass (N m), from mj_contactForce of every contact that touches the dart. Reported:
peak |F|, peak |torque|, their impulses (integrals, N s and N m s), the open-to-last-contact time,
and what the wrench would have done to a free dart: the velocity change of its centre of mass
(|impulse| / mass, m/s) and the spin change (I^-1 torque impulse, rad/s, about its principal axes).

The question (docs/converged-physics.md, model sensitivity): an `unloaded` release makes the dart
point move as a free dart, so the contact force should vanish; does the contact torque (the
gripper's orientation is left free through the coast) remain, and is it what softer pads change?

The answer is then taken apart at the hit: both variants are run to one control-period boundary
after the last pad contact of either, and the nominal run is continued (C float64, drag on, commands
held) from its own state with the 4 ms variant's dart translation (position, linear velocity) or
rotation (orientation, angular velocity) swapped in. The two shifts say which part of the dart's
free state the softer pads move the hit through. Last, whether shedding the grip's squeeze before
the open command (the fingers commanded to the barrel's contact width 10, 20, 40 ms before it)
makes the hit depend less on the pads.

Run: python experiments/release_wrench.py PLAN.json [PLAN2.json ...] [--substeps 32]
Writes experiments/results/release_wrench_cpu.json and prints one line per plan and pad variant.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile

import mujoco
import numpy as np

from mjxdart.io import plan_io
from mjxdart.reference import c_reference
from mjxdart.runtime.process import configure_process

configure_process()

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "release_wrench_cpu.json"


def _dart_wrench(m: mujoco.MjModel, d: mujoco.MjData, dart: int) -> tuple[np.ndarray, np.ndarray]:
    """Total contact force (3,) N on the dart (world) and contact torque (3,) N m about its COM."""
    F, T, f6 = np.zeros(3), np.zeros(3), np.zeros(6)
    com = d.xipos[dart]
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
        if dart not in (b1, b2):
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        frame = c.frame.reshape(3, 3)  # rows: normal, tangents (world)
        sign = 1.0 if b2 == dart else -1.0  # the force is geom1's on geom2 (MuJoCo's convention)
        f = sign * frame.T @ f6[:3]
        F += f
        T += sign * frame.T @ f6[3:] + np.cross(c.pos - com, f)
    return F, T


def run_plan(scene, ctrl: np.ndarray, qpos0: np.ndarray, hold: int, n_steps: int, drag) -> dict:
    """n_steps physics steps of the held command series, drag on the dart (as c_reference.c_mujoco_hit).
    Returns the per-step time (s), contact force on the dart (n, 3) N, contact torque about its COM in
    its principal-inertia frame (n, 3) N m, the open command's time and last contact's (s), and the
    final qpos (nq,), qvel (nv,)."""
    m, ix = scene.mj_model, scene.index
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    mujoco.mj_forward(m, d)
    dart, va = ix.dart_body, ix.dart_dof
    closed = ctrl[0, ix.finger_actuators]
    ts, forces, torques, t_open = [], [], [], None
    for k in range(n_steps):
        row = ctrl[min(k // hold, len(ctrl) - 1)]
        if t_open is None and np.any(np.abs(row[ix.finger_actuators] - closed) > 1e-9):
            t_open = k * m.opt.timestep
        d.ctrl[:] = row
        R = d.xmat[dart].reshape(3, 3)
        d.xfrc_applied[dart] = c_reference.drag_row_float64(drag, R, d.qvel[va : va + 3], d.qvel[va + 3 : va + 6])
        mujoco.mj_step(m, d)
        F, T = _dart_wrench(m, d, dart)
        ts.append((k + 1) * m.opt.timestep)
        forces.append(F)
        torques.append(d.ximat[dart].reshape(3, 3).T @ T)
    forces = np.asarray(forces)
    touching = np.linalg.norm(forces, axis=1) > 0
    ts = np.asarray(ts)
    return {"t": ts, "force": forces, "torque_principal": np.asarray(torques), "t_open": t_open,
            "t_last_contact": float(ts[touching][-1]) if touching.any() else float("nan"),
            "qpos": d.qpos.copy(), "qvel": d.qvel.copy()}  # fmt: skip


def summary(run: dict, scene) -> dict:
    """The wrench from the open command to the last contact, and what it would do to a free dart."""
    m, dart = scene.mj_model, scene.index.dart_body
    t, F, T = run["t"], run["force"], run["torque_principal"]
    dt = t[1] - t[0]
    w = (t > run["t_open"]) & (t <= run["t_last_contact"] + 0.5 * dt)
    J, L = F[w].sum(0) * dt, T[w].sum(0) * dt
    dspin = L / m.body_inertia[dart]  # rad/s about the principal axes (the body rotates little in the window)
    return {"open_s": run["t_open"], "last_contact_s": run["t_last_contact"],
            "contact_after_open_ms": 1e3 * (run["t_last_contact"] - run["t_open"]),
            "peak_force_n": float(np.linalg.norm(F[w], axis=1).max(initial=0.0)),
            "peak_torque_nm": float(np.linalg.norm(T[w], axis=1).max(initial=0.0)),
            "force_impulse_ns": J.tolist(), "torque_impulse_principal_nms": L.tolist(),
            "free_dart_dv_m_s": float(np.linalg.norm(J) / m.body_mass[dart]),
            "free_dart_dspin_principal_rad_s": dspin.tolist()}  # fmt: skip


def hit_mm(scene, ctrl, k0: int, hold: int, qpos: np.ndarray, qvel: np.ndarray, board, drag) -> np.ndarray:
    """The C float64 hit (2,) mm in board coordinates of the held plan continued from step k0's state."""
    hit, _, _ = c_reference.c_mujoco_hit(scene, ctrl[k0 // hold :], qpos, board, drag, hold=hold, qvel0=qvel)
    return 1e3 * np.asarray(hit)


def decompose(d: dict, substeps: int, tmp: str) -> dict:
    """The 4 ms pads' hit shift split into the dart's translation and rotation at a common state."""
    ctrl, qpos0, period, board, drag = c_reference.held_inputs(d)
    nominal = c_reference.scene_variant(tmp, period / substeps)
    soft = c_reference.scene_variant(tmp, period / substeps, pad_time_constant=0.004)
    # far enough for both to have let go; first a probe run of each to find the last contact
    probe = int(round(len(ctrl) * substeps))
    last = max(run_plan(s, ctrl, qpos0, substeps, probe, drag)["t_last_contact"] for s in (nominal, soft))
    k0 = (int(np.ceil((last + 0.002) / period)) + 1) * substeps  # a control-period boundary, 2+ ms after
    a, b = (run_plan(s, ctrl, qpos0, substeps, k0, drag) for s in (nominal, soft))
    m = nominal.mj_model
    jnt = m.body_jntadr[nominal.index.dart_body]
    qa, va = m.jnt_qposadr[jnt], m.jnt_dofadr[jnt]
    pos, quat, lin, ang = slice(qa, qa + 3), slice(qa + 3, qa + 7), slice(va, va + 3), slice(va + 3, va + 6)

    def swapped(qslices, vslices):
        qpos, qvel = a["qpos"].copy(), a["qvel"].copy()
        for s in qslices:
            qpos[s] = b["qpos"][s]
        for s in vslices:
            qvel[s] = b["qvel"][s]
        return qpos, qvel

    h_nom = hit_mm(nominal, ctrl, k0, substeps, a["qpos"], a["qvel"], board, drag)
    h_soft = hit_mm(nominal, ctrl, k0, substeps, b["qpos"], b["qvel"], board, drag)
    h_trans = hit_mm(nominal, ctrl, k0, substeps, *swapped([pos], [lin]), board, drag)
    h_rot = hit_mm(nominal, ctrl, k0, substeps, *swapped([quat], [ang]), board, drag)
    dang_body = b["qvel"][ang] - a["qvel"][ang]  # a free joint's angular velocity is in the body frame
    return {"swap_time_s": k0 * period / substeps, "hit_nominal_mm": h_nom.tolist(),
            "shift_all_mm": float(np.linalg.norm(h_soft - h_nom)),
            "shift_translation_only_mm": float(np.linalg.norm(h_trans - h_nom)),
            "shift_rotation_only_mm": float(np.linalg.norm(h_rot - h_nom)),
            "dv_lin_m_s": float(np.linalg.norm(b["qvel"][lin] - a["qvel"][lin])),
            "dpos_mm": float(1e3 * np.linalg.norm(b["qpos"][pos] - a["qpos"][pos])),
            "domega_rad_s": float(np.linalg.norm(b["qvel"][ang] - a["qvel"][ang])),
        "domega_dart_frame_rad_s": dang_body.tolist(),
            "dangle_mrad": float(1e3 * 2 * np.arccos(min(1.0, abs(float(a["qpos"][quat] @ b["qpos"][quat])))))}  # fmt: skip


def relax_study(d: dict, substeps: int, tmp: str, leads_ms=(10, 20, 40)) -> list[dict]:
    """Does shedding the squeeze first make the release pad-independent? The plan's finger commands
    for lead_ms control periods before its open command set to the barrel's contact width (no
    squeeze: scene.finger_commands' closed command plus GRASP_FORCE / FINGER_KP), everything else as
    stored; the C float64 hit (mm) at 1/substeps with the scene's pads and with 4 ms pads, and the
    distance between them (the pad sensitivity), for lead 0 (the plan as stored) and each lead."""
    import copy

    from mjxdart.physics import scene as scene_mod

    fa = scene_mod.load_scene().index.finger_actuators
    ctrl = np.asarray(d["actuator_commands"]["ctrl"], np.float64)
    k_open = int(np.argmax(np.any(np.abs(ctrl[:, fa] - ctrl[0, fa]) > 1e-9, axis=1)))
    contact = np.array([-scene_mod.BARREL_RADIUS, scene_mod.BARREL_RADIUS])
    out = []
    for lead in (0, *leads_ms):
        c = ctrl.copy()
        c[k_open - lead : k_open, fa] = contact
        dv = copy.deepcopy(d)
        dv["actuator_commands"]["ctrl"] = c.tolist()
        nominal, soft = (1e3 * np.asarray(c_reference.held_hits(dv, [substeps], tmp, pad_time_constant=tc)[0]["hit_board_m"])
                         for tc in (None, 0.004))  # fmt: skip
        out.append({"relax_lead_ms": lead, "hit_mm": nominal.tolist(), "hit_4ms_pads_mm": soft.tolist(),
                    "pad_sensitivity_mm": float(np.linalg.norm(soft - nominal))})  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("plans", nargs="+")
    ap.add_argument("--substeps", type=int, default=32)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args()
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        for path in args.plans:
            d = plan_io.read_plan(path)
            ctrl, qpos0, period, _, drag = c_reference.held_inputs(d)
            n = len(ctrl) * args.substeps
            row = {"plan": str(path), "substeps": args.substeps, "step_s": period / args.substeps}
            for key, tc in (("pads_scene", None), ("pads_4ms", 0.004)):
                scene = c_reference.scene_variant(tmp, period / args.substeps, pad_time_constant=tc)
                row[key] = s = summary(run_plan(scene, ctrl, qpos0, args.substeps, n, drag), scene)
                print(f"{path} [{key}, 1/{args.substeps} of {period * 1e3:g} ms]: contact {s['contact_after_open_ms']:.1f} ms "
                      f"after the open command; peak |F| {s['peak_force_n']:.3f} N, |torque| {s['peak_torque_nm'] * 1e3:.2f} "
                      f"mN m; {s['free_dart_dv_m_s'] * 1e3:.1f} mm/s, spin {np.round(s['free_dart_dspin_principal_rad_s'], 2)} rad/s "
                      "on a free dart", flush=True)
            row["decomposition"] = dec = decompose(d, args.substeps, tmp)
            print(f"  4 ms pads at {dec['swap_time_s']:.4f} s: hit moves {dec['shift_all_mm']:.2f} mm; translation only "
                  f"{dec['shift_translation_only_mm']:.2f} mm, rotation only {dec['shift_rotation_only_mm']:.2f} mm "
                  f"(|dv| {dec['dv_lin_m_s'] * 1e3:.1f} mm/s, |dpos| {dec['dpos_mm']:.2f} mm, |domega| {dec['domega_rad_s']:.3f} rad/s, "
                  f"dangle {dec['dangle_mrad']:.2f} mrad)", flush=True)
            row["relax_before_open"] = rel = relax_study(d, args.substeps, tmp)
            print("  squeeze shed before the open command: " + "; ".join(
                f"{r['relax_lead_ms']} ms: hit {np.linalg.norm(r['hit_mm']):.2f} mm, pad sensitivity {r['pad_sensitivity_mm']:.2f} mm"
                for r in rel), flush=True)  # fmt: skip
            out.append(row)
    pathlib.Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
