"""Malformed input to every command, and what each one does: the table of docs/reliability.md.

Each case runs `mjxdart ...` in a fresh process (as a user would) and records the exit code, whether
a Python traceback reached the terminal, and the first line of stderr. The plan cases mutate a copy
of experiments/results/converged_plan_1.25m_cpu.json. Cases that pass validation and run
(an edited air density) re-simulate in MJX and take a minute or two on a 2-core CPU; the rest exit
within seconds.

Run: python experiments/malformed_inputs.py [--out docs/reliability_cases.json]
Prints the markdown table and writes every case's record to --out.
"""

from __future__ import annotations

import argparse
import copy
import json
import pathlib
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parent.parent
PLAN = ROOT / "experiments" / "results" / "converged_plan_1.25m_cpu.json"


def _plan_cases(d: dict) -> list[tuple[str, object]]:
    """(what, mutated plan dict or raw bytes) per malformed plan class."""

    def edit(f):
        e = copy.deepcopy(d)
        f(e)
        return e

    ctrl = lambda e: e["actuator_commands"]["ctrl"]  # noqa: E731
    return [
        ("not JSON", b"{not json"),
        ("not UTF-8 (UTF-16 text)", json.dumps(d).encode("utf-16")),
        ("JSON nested 100,000 deep", b"[" * 100_000 + b"]" * 100_000),
        ("top level a list", b"[1, 2]"),
        ("schema_version 2", edit(lambda e: e.update(schema_version=2))),
        ("command rows of different lengths", edit(lambda e: ctrl(e)[7].pop())),
        ("NaN inside the command series", edit(lambda e: ctrl(e)[5].__setitem__(2, float("nan")))),
        ("command series cut to 3 rows", edit(lambda e: e["actuator_commands"].update(ctrl=ctrl(e)[:3]))),
        ("unknown actuator name", edit(lambda e: e["actuator_commands"]["actuators"].__setitem__(0, "act_joint_0"))),
        ("non-numeric initial state", edit(lambda e: e["initial_state"]["qpos"].__setitem__(0, "x"))),
        ("initial state of the wrong size", edit(lambda e: e["initial_state"]["qpos"].pop())),
        ("negative air density", edit(lambda e: e["drag"]["parameters"].update(air_density=-1.2))),
        ("unknown drag model", edit(lambda e: e["drag"].update(model="StokesDrag"))),
        ("scene path outside the package", edit(lambda e: e["scene"].update(file="../../etc/scene.xml"))),
        ("physics_substeps dropped", edit(lambda e: e["scene"].pop("physics_substeps"))),
        ("t_up true (a JSON boolean)", edit(lambda e: e["trajectory"]["params"].update(t_up=True))),
        ("release speed 1000 rad/s", edit(lambda e: e["release_state"].update(v=[1000.0] * 7))),
        ("board behind the robot", edit(lambda e: e["board"].update(centre=[-2.0, 0.0, 1.5]))),
        ("recorded error edited", edit(lambda e: e["simulated"].update(error=0.0))),
        ("air density x4 (a valid edit: runs)", edit(lambda e: e["drag"]["parameters"].update(
            air_density=4 * e["drag"]["parameters"]["air_density"]))),
    ]  # fmt: skip


def _run(argv: list[str]) -> dict:
    r = subprocess.run([sys.executable, "-m", "mjxdart", *argv], capture_output=True, text=True, timeout=900)
    err = [ln for ln in r.stderr.splitlines() if "warp" not in ln.lower()]
    first = next((ln for ln in err if ln.startswith("mjxdart")), err[-1] if err else "")
    report = None
    if r.returncode == 0 and "--json" in argv and r.stdout.strip():
        report = json.loads(r.stdout.strip().splitlines()[-1])
    return {"argv": argv, "exit": r.returncode, "traceback": "Traceback" in r.stderr + r.stdout,
            "stderr_first_line": first[:200], "reproduces_recorded_hit": (report or {}).get("reproduces_recorded_hit")}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "malformed_inputs_cpu.json"))
    args = ap.parse_args()
    d = json.loads(PLAN.read_text())
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        (tmp / "file").write_text("x")
        bad_out = str(tmp / "file" / "sub")
        (tmp / "bad.toml").write_text("[search]\nn_starts = 'many'\n")
        (tmp / "unknown.toml").write_text("[search]\nstarts = 64\n")
        (tmp / "notoml.toml").write_text("[search\n")
        (tmp / "boards.json").write_text("[[1.2, -0.3], [1.2, 0.0, 1.2]]")
        cases = [
            ("throw", "board NaN", ["throw", "--board", "nan", "0", "1.2"]),
            ("throw", "board behind the robot", ["throw", "--board", "-1", "0", "1.2"]),
            ("throw", "starts 0", ["throw", "--starts", "0"]),
            ("throw", "unknown preset", ["throw", "--preset", "iiwa15"]),
            ("throw", "output folder under a file", ["throw", "--out", bad_out]),
            ("throw", "config: a value of the wrong type", ["throw", "--config", str(tmp / "bad.toml")]),
            ("throw", "config: an unknown key", ["throw", "--config", str(tmp / "unknown.toml")]),
            ("throw", "config: not TOML", ["throw", "--config", str(tmp / "notoml.toml")]),
            ("sweep", "grid spec of two numbers", ["sweep", "--x", "1.0", "1.4"]),
            ("sweep", "board file with a 2-number board", ["sweep", "--boards", str(tmp / "boards.json")]),
            ("sweep", "shard 3/2", ["sweep", "--shard", "3/2"]),
            ("sweep", "output folder under a file", ["sweep", "--out", bad_out]),
            ("render", "output suffix .avi", ["render", str(PLAN), "-o", str(tmp / "v.avi")]),
            ("render", "output folder under a file", ["render", str(PLAN), "--out", bad_out]),
            ("bench", "batch 0", ["bench", "--batches", "0"]),
            ("bench", "output folder under a file", ["bench", "--out", bad_out]),
            ("scene", "scene file missing", ["scene", "--scene", str(tmp / "absent.xml")]),
            ("simulate", "plan file missing", ["simulate", str(tmp / "absent.json")]),
            ("simulate", "output folder under a file", ["simulate", str(PLAN), "--out", bad_out]),
        ]
        for i, (what, plan) in enumerate(_plan_cases(d)):
            p = tmp / f"plan{i}.json"
            p.write_bytes(plan if isinstance(plan, bytes) else json.dumps(plan, allow_nan=True).encode())
            cases.append(("simulate", what, ["simulate", str(p), "--json", "--no-check"]))
        for command, what, argv in cases:
            row = {"command": command, "input": what, **_run(argv)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    pathlib.Path(args.out).write_text(json.dumps(rows, indent=1))
    print("\n| command | malformed input | exit | traceback | what the user sees |\n|---|---|---|---|---|")
    for r in rows:
        line = r["stderr_first_line"].replace("|", "\\|")
        if r["reproduces_recorded_hit"] is not None:
            line = f"runs; reproduces_recorded_hit: {str(r['reproduces_recorded_hit']).lower()}"
        print(f"| {r['command']} | {r['input']} | {r['exit']} | {'yes' if r['traceback'] else 'no'} | {line} |")


if __name__ == "__main__":
    main()
