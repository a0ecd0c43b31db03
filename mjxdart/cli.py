"""The `mjxdart` command line."""

from __future__ import annotations

import argparse
import json
import sys


def _cmd_scene(args: argparse.Namespace) -> int:
    import mujoco
    import numpy as np

    from mjxdart import scene as scene_mod

    s = scene_mod.load_scene(args.scene)
    d = mujoco.MjData(s.mj_model)
    mujoco.mj_kinematics(s.mj_model, d)
    info = {
        "scene": str(s.path),
        "timestep_s": s.timestep,
        "nq": int(s.mj_model.nq),
        "nu": int(s.mj_model.nu),
        "flange_at_zero_m": np.round(d.site_xpos[s.index.flange_site], 6).tolist(),
        "board_centre_m": np.round(d.xpos[s.index.board_body], 6).tolist(),
    }
    print(json.dumps(info, indent=2) if args.json else "\n".join(f"{k}: {v}" for k, v in info.items()))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mjxdart", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    sc = sub.add_parser("scene", help="load the scene and print a summary")
    sc.add_argument("--scene", default=None, help="MJCF file (default: the bundled scene)")
    sc.add_argument("--json", action="store_true", help="print JSON")
    sc.set_defaults(func=_cmd_scene)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
