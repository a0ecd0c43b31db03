"""Offscreen video of a saved throw: plain C MuJoCo replay of plan.json, rendered headless.

`replay` re-runs the plan's actuator command series in C MuJoCo (float64) on the full scene with the
drag of `mjxdart.physics.drag` written to `xfrc_applied` each step, holds the last command once the series
ends, and lets the dart fly until its tip crosses the board face; from then on the dart stays where it
struck (the board is a mocap body without collision: the hit is the tip's plane crossing, as in the
rollout). `render_frames` draws two views side by side (a side camera that follows the arm and the
dart, and a view of the board face), a trail of the dart's past tip positions, and a caption with
target, error and score. `write_video` writes .mp4 (imageio-ffmpeg's bundled ffmpeg) or .gif (Pillow).

Headless: MuJoCo's EGL backend (Debian: libegl1 and libgl1-mesa-dri; or OSMesa: libosmesa6 with
MUJOCO_GL=osmesa). mujoco reads MUJOCO_GL once, at its first import: `mjxdart render` sets 'egl' (unless
set) before that; from Python, set MUJOCO_GL before importing mujoco. It is not set globally because
`import mujoco` itself fails with MUJOCO_GL=egl on a machine without libEGL (measured: the GPU hosts).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import numpy as np


@dataclasses.dataclass(frozen=True)
class Replay:
    """A replayed throw sampled at the video frame rate.

    Attributes:
      t: (F,) s.  qpos: (F, nq) scene positions.  tip: (F, 3) dart tip in the world, m.
      hit_time: s when the tip crossed the board face (nan: it never did).
      hit_board: (2,) board-frame hit point, m (nan if missed the plane).
    """

    t: np.ndarray
    qpos: np.ndarray
    tip: np.ndarray
    hit_time: float
    hit_board: np.ndarray


def replay(scene, plan: dict, fps: float = 60.0, max_time: float = 2.0, progress=None) -> Replay:
    """C MuJoCo replay of a validated plan dict (mjxdart.io.plan_io.read_plan) at `fps` frames per second."""
    import jax
    import jax.numpy as jnp
    import mujoco

    from mjxdart.physics import board as board_mod
    from mjxdart.physics import drag as drag_mod

    m = mujoco.MjModel.from_xml_path(str(scene.path))
    m.opt.timestep = float(plan["scene"]["timestep"])
    ix = scene.index
    from mjxdart.io.plan_io import array_field

    ctrl = array_field(plan.get("actuator_commands"), "ctrl", (None, m.nu), "actuator_commands")
    qpos0 = array_field(plan.get("initial_state"), "qpos", (m.nq,), "initial_state")
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    board = board_mod.BoardPose(centre=np.asarray(plan["board"]["centre"], float), rot=np.asarray(plan["board"]["rot"], float))
    d.mocap_pos[ix.board_mocap] = board.centre
    d.mocap_quat[ix.board_mocap] = board_mod.board_quat(board)
    params = plan.get("drag", {}).get("parameters", {})
    fields = {f.name for f in dataclasses.fields(drag_mod.WeathervaneDrag)}
    model = drag_mod.WeathervaneDrag(**{k: np.asarray(v) for k, v in params.items() if k in fields})
    drag_row = jax.jit(lambda R, v, w: drag_mod.xfrc_applied_world(model, R, v, w))
    mujoco.mj_forward(m, d)
    dt = m.opt.timestep
    steps = int(np.ceil(max_time / dt))
    every = max(1, int(round(1.0 / (fps * dt))))
    t_out, q_out, tip_out = [], [], []
    hit_time, hit_board, frozen = np.nan, np.full(2, np.nan), None
    side_prev = float(np.dot(board.rot[:, 2], d.site_xpos[ix.tip_site] - board.centre))
    qa, va = ix.dart_qpos, ix.dart_dof
    for k in range(steps):
        d.ctrl[:] = ctrl[min(k, len(ctrl) - 1)]
        if frozen is None:
            quat = d.qpos[qa + 3 : qa + 7] / np.linalg.norm(d.qpos[qa + 3 : qa + 7])
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, quat)
            d.xfrc_applied[ix.dart_body] = np.asarray(
                drag_row(jnp.asarray(R.reshape(3, 3)), jnp.asarray(d.qvel[va : va + 3]), jnp.asarray(d.qvel[va + 3 : va + 6]))
            )
        mujoco.mj_step(m, d)
        if frozen is not None:
            d.qpos[qa : qa + 7] = frozen
            d.qvel[va : va + 6] = 0.0
            d.xfrc_applied[ix.dart_body] = 0.0
            mujoco.mj_forward(m, d)
        else:
            side = float(np.dot(board.rot[:, 2], d.site_xpos[ix.tip_site] - board.centre))
            if side_prev > 0.0 >= side:  # the tip crossed the face from the front
                hit_time = (k + 1) * dt
                hit_board = (board.rot.T @ (d.site_xpos[ix.tip_site] - board.centre))[:2]
                frozen = d.qpos[qa : qa + 7].copy()
            side_prev = side
        if k % every == 0:
            t_out.append((k + 1) * dt)
            q_out.append(d.qpos.copy())
            tip_out.append(d.site_xpos[ix.tip_site].copy())
        if np.isfinite(hit_time) and (k + 1) * dt > hit_time + 0.3:
            break
        if progress and k % 500 == 0:
            progress(f"replay: {(k + 1) * dt:.2f} s simulated")
    return Replay(t=np.array(t_out), qpos=np.array(q_out), tip=np.array(tip_out), hit_time=hit_time, hit_board=hit_board)


def _add_trail(scn, points: np.ndarray, radius: float = 0.004) -> None:
    """Appends small spheres at the dart tip's past positions to the renderer's scene."""
    import mujoco

    for p in points[-120:]:
        if scn.ngeom >= scn.maxgeom:
            return
        mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, np.array([radius, 0, 0]),
                            np.asarray(p, float), np.eye(3).ravel(), np.array([1.0, 0.55, 0.0, 0.9], np.float32))  # fmt: skip
        scn.ngeom += 1


def render_frames(scene, rep: Replay, caption: str, width: int = 640, height: int = 480, plan: dict | None = None):
    """(F, height, 2 * width, 3) uint8 frames: side view following the throw | view of the board face."""
    import mujoco
    from PIL import Image, ImageDraw

    m = mujoco.MjModel.from_xml_path(str(scene.path))
    m.vis.global_.offwidth = max(m.vis.global_.offwidth, width)
    m.vis.global_.offheight = max(m.vis.global_.offheight, height)
    d = mujoco.MjData(m)
    ix = scene.index
    if plan is not None:
        from mjxdart.physics import board as board_mod

        bp = board_mod.BoardPose(centre=np.asarray(plan["board"]["centre"], float), rot=np.asarray(plan["board"]["rot"], float))
        d.mocap_pos[ix.board_mocap] = bp.centre
        d.mocap_quat[ix.board_mocap] = board_mod.board_quat(bp)
    renderer = mujoco.Renderer(m, height, width)
    side, face = mujoco.MjvCamera(), mujoco.MjvCamera()
    side.type = face.type = mujoco.mjtCamera.mjCAMERA_FREE
    centre = np.asarray(d.mocap_pos[ix.board_mocap], float)
    face.lookat[:] = centre
    face.distance, face.azimuth, face.elevation = 1.0, 15.0, -8.0  # from the thrower's side, looking at the face
    frames = []
    for i in range(len(rep.t)):
        d.qpos[:] = rep.qpos[i]
        mujoco.mj_forward(m, d)
        # Side camera: looks at the midpoint of the gripper and the dart, from the robot's right.
        mid = 0.5 * (d.xpos[ix.gripper_body] + rep.tip[i])
        side.lookat[:] = mid
        side.distance, side.azimuth, side.elevation = 2.6, 90.0 + 25.0, -12.0
        views = []
        for cam in (side, face):
            renderer.update_scene(d, camera=cam)
            _add_trail(renderer.scene, rep.tip[: i + 1])
            views.append(renderer.render().copy())
        img = Image.fromarray(np.concatenate(views, axis=1))
        draw = ImageDraw.Draw(img)
        draw.rectangle([0, 0, img.width, 22], fill=(0, 0, 0))
        draw.text((6, 5), f"t = {rep.t[i]:.3f} s | {caption}", fill=(255, 255, 255))
        frames.append(np.asarray(img))
    renderer.close()
    return np.stack(frames)


def write_video(path: str | os.PathLike, frames: np.ndarray, fps: float) -> None:
    """Writes .mp4 (H.264 by imageio-ffmpeg) or .gif (Pillow), atomically (temp file, then rename)."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    tmp = path.with_name(f".{path.stem}.partial{suffix}")
    if suffix == ".gif":
        from PIL import Image

        imgs = [Image.fromarray(f) for f in frames]
        imgs[0].save(tmp, save_all=True, append_images=imgs[1:], duration=int(round(1000 / fps)), loop=0)
    elif suffix == ".mp4":
        import imageio.v2 as imageio

        with imageio.get_writer(tmp, fps=fps, codec="libx264", quality=7, macro_block_size=8) as w:
            for f in frames:
                w.append_data(f)
    else:
        raise ValueError(f"output {str(path)!r}: allowed suffixes .mp4 or .gif")
    os.replace(tmp, path)
