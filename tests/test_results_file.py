"""Benchmark rows name the tree that ran (mjxdart.io.results_file.git_commit)."""

import subprocess

from mjxdart.io import results_file


def _git(repo, *args):
    return subprocess.check_output(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=repo, text=True).strip()


def test_the_commit_is_heads_marked_dirty_when_tracked_files_differ_and_the_env_names_it_over_git(tmp_path, monkeypatch):
    monkeypatch.delenv(results_file.COMMIT_ENV, raising=False)
    assert results_file.git_commit(tmp_path) == "unknown"  # not a checkout
    _git(tmp_path, "init", "-q")
    (tmp_path / "a.txt").write_text("one")
    _git(tmp_path, "add", "a.txt")
    _git(tmp_path, "commit", "-q", "-m", "one")
    head = _git(tmp_path, "rev-parse", "--short", "HEAD")
    (tmp_path / "untracked.txt").write_text("ignored by the mark")
    assert results_file.git_commit(tmp_path) == head
    # the device machine's copy: the working tree of a later commit over a stale commit's metadata
    (tmp_path / "a.txt").write_text("two")
    assert results_file.git_commit(tmp_path) == head + "+dirty"
    monkeypatch.setenv(results_file.COMMIT_ENV, "07ad3f9")
    assert results_file.git_commit(tmp_path) == "07ad3f9"
