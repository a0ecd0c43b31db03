"""README's test command is the one CI runs."""

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _code_blocks(text: str) -> list[str]:
    return [b.strip() for b in re.findall(r"```\n(.*?)```", text, flags=re.S)]


def test_ci_runs_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    test_cmds = [b for b in _code_blocks(readme) if "pytest" in b]
    assert len(test_cmds) == 1, "README must give exactly one test command"
    assert test_cmds[0] in ci.splitlines(), ".ci/run must run README's test command verbatim"


def test_the_python_example_runs(tmp_path):
    """README's Python example, verbatim, in a fresh process (its own small budget: 64 starts, 4
    candidates): it plans, writes plan.json, checks it and re-simulates it; the re-simulation
    reproduces the search's hit (CPU: the same compiled program)."""
    import subprocess
    import sys

    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    assert len(blocks) == 1, "README must give exactly one Python example"
    code = blocks[0] + "\nassert abs(float(again.error) - float(result.error)) < 1e-6, (again.error, result.error)\n"
    code += "assert check['plan_substeps'] == 8 and set(check) >= {'converged', 'converged_error_m'}\n"
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=1500, check=False)
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    assert "search:" in r.stdout and "converged:" in r.stdout and "re-simulated:" in r.stdout
    assert (tmp_path / "plan.json").is_file()
    assert len([line for line in readme.splitlines()]) <= 200 and len(readme.encode()) <= 20_000


def test_the_quickstart_commands_parse():
    """Every `mjxdart ...` line of README's quickstart is a command the CLI accepts as written (flags,
    choices, ranges): parsing only, the commands themselves take minutes (the Python example above
    runs whole)."""
    import shlex

    from mjxdart import cli

    readme = (ROOT / "README.md").read_text()
    (block,) = re.findall(r"```text\n(.*?)```", readme, flags=re.S)
    lines = [line.split("#")[0].strip() for line in block.splitlines() if line.startswith("mjxdart ")]
    assert len(lines) >= 5
    parser = cli.build_parser()
    for line in lines:
        argv = shlex.split(line)[1:]
        args = parser.parse_args(argv)
        assert args.func is not None, line


@pytest.mark.slow
def test_the_main_job_prints_short_lines_for_a_person(tmp_path):
    """`mjxdart throw` as README gives it, on a small budget (64 starts, 4 candidates; ~5 min on a
    2-core CPU, compiles included): it finishes, and what a person reads has no line over 160
    characters, no per-lane arrays (those need --verbose) and no Warp import messages."""
    import subprocess
    import sys

    argv = [sys.executable, "-m", "mjxdart", "throw", "--board", "1.25", "-0.3", "1.2", "--starts", "64",
            "--candidates", "4", "--out", str(tmp_path / "out")]  # fmt: skip
    r = subprocess.run(argv, cwd=tmp_path, capture_output=True, text=True, timeout=1500, check=False)
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    lines = (r.stdout + r.stderr).splitlines()
    assert any(line.startswith(("converged:", "UNCONVERGED:")) for line in lines), lines[-5:]
    assert max(len(line) for line in lines) <= 160, max(lines, key=len)
    arrays = [line for line in lines if re.search(r"\[\s*-?\d+\.\d+(e[-+]\d+)?\s+-?\d+\.\d+", line)]
    assert not arrays, arrays[:3]
    assert not [line for line in lines if "Failed to import" in line]
    assert (tmp_path / "out" / "plan.json").is_file()
