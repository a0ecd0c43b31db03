"""Interrupted writers never leave a corrupt file: a child process rewrites an output as fast as it can
(plan.json and summary.json through plan_io.atomic_write_text, figures through mjxdart.figures.plots, the
benchmark CSVs through mjxdart/results_file.append_rows, videos through render.write_video) and is
SIGKILLed at random moments; every file left behind is complete. (Journals of the resumable experiments: tests/test_journal.py.)"""

import csv
import json
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
DELAYS = np.random.default_rng(0).uniform(0.05, 0.6, size=5)  # s after the child is ready


def _kill_at_random_moments(code: str, path: pathlib.Path, check) -> None:
    for delay in DELAYS:
        proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
        assert proc.stdout.readline().strip() == "ready"  # imports done; the writing loop starts
        time.sleep(float(delay))
        proc.kill()
        proc.wait()
        if path.exists():
            check(path)


def test_killed_plan_writer_leaves_an_old_or_a_new_plan(tmp_path):
    code = (
        "import sys, json\n"
        "from mjxdart.io import plan_io\n"
        "texts = [json.dumps({'schema_version': 1, 'ctrl': [[i * 0.001] * 8 for _ in range(20000)]}) for i in (1, 2)]\n"
        "print('ready', flush=True)\n"
        "i = 0\n"
        "while True:\n"
        "    plan_io.atomic_write_text(sys.argv[1], texts[i % 2]); i += 1\n"
    )
    seen = set()

    def check(p):
        d = json.loads(p.read_text())
        assert len(d["ctrl"]) == 20000 and d["ctrl"][-1][-1] in (0.001, 0.002)
        seen.add(d["ctrl"][-1][-1])

    _kill_at_random_moments(code, tmp_path / "plan.json", check)
    assert seen  # the writer did write


def test_killed_figure_writer_leaves_a_readable_png(tmp_path):
    code = (
        "import sys, numpy as np\n"
        "from mjxdart.figures import plots\n"
        "print('ready', flush=True)\n"
        "while True:\n"
        "    plots.plot_hits(sys.argv[1], np.random.default_rng(0).normal(0, 0.05, (50, 2)), title='kill me')\n"
    )
    from PIL import Image

    def check(p):
        with Image.open(p) as im:
            im.load()  # raises on a truncated file
            assert im.size[0] > 100

    _kill_at_random_moments(code, tmp_path / "hit.png", check)


def test_killed_benchmark_appender_leaves_whole_rows(tmp_path):
    code = (
        "import sys\n"
        "from mjxdart.io.results_file import append_rows\n"
        "print('ready', flush=True)\n"
        "i = 0\n"
        "while True:\n"
        "    row = dict(date='2026-12-13', batch=i, throws_per_s=1.5 * i, note='x' * 500)\n"
        "    if i % 7 == 3: row['new_column'] = i\n"
        "    append_rows(sys.argv[1], [row]); i += 1\n"
    )

    def check(p):
        with p.open(newline="") as f:
            rows = list(csv.DictReader(f))
        b = [int(r["batch"]) for r in rows]  # each restarted writer counts from 0 again
        assert b[0] == 0 and all(y in (0, x + 1) for x, y in zip(b, b[1:], strict=False))
        assert all(r["note"] == "x" * 500 and float(r["throws_per_s"]) == 1.5 * int(r["batch"]) for r in rows)

    _kill_at_random_moments(code, tmp_path / "results.csv", check)


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_killed_video_writer_leaves_a_whole_video(tmp_path, suffix):
    """`mjxdart render`'s writer (render.write_video: temporary file, then rename)."""
    code = (
        "import sys, numpy as np\n"
        "from mjxdart.figures import render\n"
        "frames = np.random.default_rng(0).integers(0, 255, (24, 64, 96, 3), dtype=np.uint8)\n"
        "print('ready', flush=True)\n"
        "while True:\n"
        "    render.write_video(sys.argv[1], frames, 24.0)\n"
    )

    def check(p):
        import imageio.v2 as imageio

        shapes = [f.shape[:2] for f in imageio.get_reader(p)]  # iterate (mp4 length hint is inf)
        assert len(shapes) == 24 and shapes[0] == (64, 96)

    _kill_at_random_moments(code, tmp_path / f"throw{suffix}", check)
