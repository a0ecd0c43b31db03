"""A self-contained browser replay of a throw: one HTML file, no network, no libraries.

`replay_data(scene, rep, plan, caption, fps)` takes the C MuJoCo replay of `mjxdart.figures.render.replay`
(frames at the video rate) and computes, with mj_kinematics, the world positions of the arm chain
(base to link 7) and the dart (body origin and tip) for every frame, and the board face's diameter
from the plan's board pose; `write_html(path, data)` writes them as JSON into an HTML page whose
inline script draws two orthographic views (side: x-z; top: x-y) on canvases, with the dart's tip
trail, a play/pause button and a time slider. Units in the page: m and s.
"""

from __future__ import annotations

import json
import os

import numpy as np

_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>mjxdart replay</title>
<style>body{font:14px sans-serif;margin:12px}canvas{border:1px solid #ccc;margin-right:8px}</style></head>
<body><div id="cap"></div>
<canvas id="side" width="560" height="420"></canvas><canvas id="top" width="560" height="420"></canvas><br>
<button id="play">pause</button> <input id="t" type="range" min="0" value="0" style="width:600px"> <span id="tl"></span>
<script>
const D = __DATA__;
const F = D.t.length, cap = document.getElementById("cap"), sl = document.getElementById("t");
cap.textContent = D.caption; sl.max = F - 1;
const views = [["side", 0, 2, "x (m)", "z (m)"], ["top", 0, 1, "x (m)", "y (m)"]];
function bounds(a, b) {
  let lo = [1e9, 1e9], hi = [-1e9, -1e9];
  const pts = D.arm.flat().concat(D.tip, D.board);
  for (const p of pts) { lo = [Math.min(lo[0], p[a]), Math.min(lo[1], p[b])]; hi = [Math.max(hi[0], p[a]), Math.max(hi[1], p[b])]; }
  const s = Math.max(hi[0] - lo[0], hi[1] - lo[1]) * 1.1 + 1e-6;
  return [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, s];
}
function draw(k) {
  for (const [id, a, b, xl, yl] of views) {
    const c = document.getElementById(id), g = c.getContext("2d"), [cx, cy, s] = bounds(a, b);
    const px = p => [c.width / 2 + (p[a] - cx) / s * c.height, c.height / 2 - (p[b] - cy) / s * c.height];
    const line = (pts, col, w) => { g.strokeStyle = col; g.lineWidth = w; g.beginPath();
      pts.forEach((p, i) => { const [x, y] = px(p); i ? g.lineTo(x, y) : g.moveTo(x, y); }); g.stroke(); };
    g.clearRect(0, 0, c.width, c.height);
    g.fillStyle = "#333"; g.fillText(id + " view: " + xl + " right, " + yl + " up", 8, 14);
    line(D.board, "#8b0000", 4);
    line(D.tip.slice(0, k + 1), "#f39c12", 1);
    line(D.arm[k], "#e67e22", 6);
    line([D.dart[k], D.tip[k]], "#1f4e9c", 3);
  }
  sl.value = k; document.getElementById("tl").textContent = "t = " + D.t[k].toFixed(3) + " s";
}
let k = 0, playing = true;
document.getElementById("play").onclick = e => { playing = !playing; e.target.textContent = playing ? "pause" : "play"; };
sl.oninput = () => { k = +sl.value; draw(k); };
setInterval(() => { if (playing) { k = (k + 1) % F; draw(k); } }, 1000 / D.fps);
draw(0);
</script></body></html>
"""


def replay_data(scene, rep, plan: dict, caption: str, fps: float) -> dict:
    """The page's data: t (F,) s; arm (F, 8, 3) body origins from the base (link 0) to link 7, dart
    (F, 3) body origin, tip (F, 3), board (2, 3) the face's diameter along its up axis (from the
    plan's board pose), m; caption; fps."""
    import mujoco

    from mjxdart.physics import board as board_mod

    m = scene.mj_model
    ix = scene.index
    d = mujoco.MjData(m)
    chain, b = [], int(ix.link7_body)
    while b > 0:  # link 7 up to the world body
        chain.append(b)
        b = int(m.body_parentid[b])
    chain = chain[::-1]
    arm, dart = [], []
    for q in rep.qpos:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        arm.append(d.xpos[chain].round(4).tolist())
        dart.append(d.xpos[ix.dart_body].round(4).tolist())
    centre = np.asarray(plan["board"]["centre"], float)
    up = np.asarray(plan["board"]["rot"], float)[:, 1] * board_mod.BOARD_RADIUS
    return {
        "t": np.round(rep.t, 4).tolist(),
        "arm": arm,
        "dart": dart,
        "tip": np.round(rep.tip, 4).tolist(),
        "board": [(centre - up).tolist(), (centre + up).tolist()],
        "caption": caption,
        "fps": float(fps),
    }


def write_html(path: str | os.PathLike, data: dict) -> None:
    """Writes the page for replay_data's dict, atomically (an interrupted write leaves no half page)."""
    from mjxdart.io import plan_io

    plan_io.atomic_write_text(path, _PAGE.replace("__DATA__", json.dumps(data, separators=(",", ":"))))
