"""End to end: `mjxdart throw` on a small budget writes a valid plan that `simulate` reproduces (slow)."""

import json

import pytest

from mjxdart import cli, plan_io


@pytest.mark.slow
def test_throw_writes_a_plan_that_resimulates(tmp_path, capsys):
    out = tmp_path / "out"
    assert cli.main(["throw", "--out", str(out), "--starts", "64", "--refine", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["error_mm"] > 0 and summary["release_nlp"] in ("feasible", "infeasible")
    plan = plan_io.read_plan(out / "plan.json")
    assert len(plan["actuator_commands"]["ctrl"]) == plan["trajectory"]["steps"]
    assert cli.main(["simulate", str(out / "plan.json"), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert sim["reproduces_recorded_hit"] is True
