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


@pytest.mark.slow
def test_same_seed_writes_the_same_plan(tmp_path, capsys):
    """Determinism: the same command and seed on the same device writes a byte-identical plan.json
    (the second run reuses the first's compiled functions, so this checks the search, not XLA)."""
    args = ["throw", "--starts", "32", "--refine", "1", "--seed", "3", "--json"]
    texts = []
    for name in ("a", "b"):
        assert cli.main([*args, "--out", str(tmp_path / name)]) == 0
        capsys.readouterr()
        texts.append((tmp_path / name / "plan.json").read_text())
    assert texts[0] == texts[1]
