"""Run configuration files (mjxdart.io.config, `--config FILE.toml`): fields named as in the dataclasses,
bad input named, and the written resolved configuration repeats the run."""

import json

import pytest

from mjxdart import cli
from mjxdart.io import config
from mjxdart.optim import robust, search


def _settings(*argv):
    args = cli.build_parser().parse_args(list(argv))
    args._argv = list(argv)
    return cli._settings(args)


@pytest.mark.parametrize(
    "text, field",
    [
        ("[search]\nnstarts = 3\n", "search.nstarts"),
        ("[search]\nn_starts = 0\n", "search.n_starts"),
        ("[search]\nn_starts = 2.5\n", "search.n_starts"),
        ("[search]\nkind = \"sideways\"\n", "search.kind"),
        ("[search]\nspeed_limit = -1.0\n", "search.speed_limit"),
        ("[search]\nverbose = 1\n", "search.verbose"),
        ("[search]\nkind = \"none\"\n", "search.kind"),
        ("[search]\nbb_min = [1.0, \"a\", 2.0]\n", "search.bb_min"),
        ("[robust]\nsamples = 0\n", "robust.samples"),
        ("[robust]\nobjective = \"median\"\n", "robust.objective"),
        ("[run]\nboard = [1.0, 2.0]\n", "run.board"),
        ("[run]\nseeds = 1\n", "run.seeds"),
        ("[sweep]\nx = 1\n", "sweep"),
        ("search = 3\n", "search"),
        ("[search\n", "not a TOML file"),
    ],
)
def test_bad_config_is_rejected_naming_the_field(tmp_path, capsys, text, field):
    f = tmp_path / "c.toml"
    f.write_text(text)
    robust_flag = ["--robust-timing", "0.001"] if text.startswith("[robust]") else []
    assert cli.main(["throw", "--config", str(f), "--out", str(tmp_path / "o"), *robust_flag]) == 2
    err = capsys.readouterr().err
    assert field in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()


def test_none_and_types_round_trip():
    opts = search.SearchOptions(speed_limit=None, bb_min=(0.1, -1.0, 0.2), cma_generations=None, t_coast=0.05)
    text = config.dumps({"seed": 2}, opts, robust.RobustOptions(alpha=0.5))
    import tomllib

    data = tomllib.loads(text)
    assert data["search"]["speed_limit"] == "none" and data["search"]["bb_min"] == [0.1, -1.0, 0.2]
    assert config.build("search", data["search"]) == opts
    assert config.build("robust", data["robust"]) == robust.RobustOptions(alpha=0.5)


def test_flags_override_the_file_and_the_written_config_resolves_to_the_same_run(tmp_path):
    """A file sets fields the flags do not reach (tol, check_lanes); a flag given on the command line
    wins over the file; the resolved config written out, passed back alone, gives the same run."""
    f = tmp_path / "c.toml"
    f.write_text('[run]\nseed = 5\nboard = [1.25, -0.3, 1.2]\n[search]\nn_starts = 64\ntol = 0.002\ncheck_lanes = 2\nkind = "unloaded"\n')
    run, opts, noise, ropts = _settings("throw", "--config", str(f), "--starts", "32", "--physics-substeps", "8")
    assert opts.n_starts == 32 and opts.tol == 0.002 and opts.check_lanes == 2 and opts.kind == "unloaded"
    assert opts.physics_substeps == 8 and run["seed"] == 5 and run["board"] == [1.25, -0.3, 1.2]
    assert noise is None and ropts is None
    out = tmp_path / "out"
    out.mkdir()
    written = cli._write_config(out, "throw", run, opts, ropts)
    run2, opts2, _, _ = _settings("throw", "--config", str(written))
    assert opts2 == opts and run2 == run
    # with hardening, the robust table comes along
    run, opts, noise, ropts = _settings("throw", "--robust-timing", "0.001", "--robust-samples", "4")
    assert ropts.samples == 4 and opts.lanes_within_tol == search.ROBUST_LANES
    written = cli._write_config(out, "throw", run, opts, ropts)
    run2, opts2, noise2, ropts2 = _settings("throw", "--config", str(written))
    assert (run2, opts2, noise2, ropts2) == (run, opts, noise, ropts)
    # --pad-screen sets SearchOptions.pad_screen; a file's true stays without the flag
    assert not _settings("throw")[1].pad_screen and _settings("throw", "--pad-screen")[1].pad_screen
    f.write_text("[search]\npad_screen = true\n")
    assert _settings("throw", "--config", str(f))[1].pad_screen


@pytest.mark.slow
def test_the_written_config_repeats_the_plan(tmp_path, capsys):
    """`mjxdart throw` on a small budget writes config.toml; `throw --config` of it (no other flag)
    writes a byte-identical plan.json (CPU, same process: ~3 min on the 2-core CPU)."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli.main(["throw", "--starts", "32", "--candidates", "4", "--refine", "1", "--seed", "3", "--no-check",
                     "--out", str(a), "--json"]) == 0  # fmt: skip
    capsys.readouterr()
    assert cli.main(["throw", "--config", str(a / "config.toml"), "--no-check", "--out", str(b), "--json"]) == 0
    capsys.readouterr()
    assert (a / "plan.json").read_text() == (b / "plan.json").read_text()
    assert json.loads((a / "summary.json").read_text())["error_mm"] == json.loads((b / "summary.json").read_text())["error_mm"]
