"""README's test command is the one CI runs."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _code_blocks(text: str) -> list[str]:
    return [b.strip() for b in re.findall(r"```\n(.*?)```", text, flags=re.S)]


def test_ci_runs_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    test_cmds = [b for b in _code_blocks(readme) if "pytest" in b]
    assert len(test_cmds) == 1, "README must give exactly one test command"
    assert test_cmds[0] in ci.splitlines(), ".ci/run must run README's test command verbatim"
