"""mjxdart.modes: each string mode has one home, and every user of it takes its values from there."""

import subprocess
import sys
from typing import get_args

import pytest

from mjxdart import cli, modes


def test_literal_types_and_value_tuples_agree():
    assert get_args(modes.TrajectoryKind) == modes.KINDS
    assert get_args(modes.Method) == modes.METHODS
    assert get_args(modes.RobustObjective) == modes.OBJECTIVES
    assert get_args(modes.NodeRule) == modes.NODE_RULES
    for subset in (modes.COAST_KINDS, modes.FIT_KINDS, modes.TRAPEZOID_KINDS):
        assert set(subset) <= set(modes.KINDS)
    assert set(modes.CLOSED_LOOP_METHODS) <= set(modes.METHODS)


def test_cli_choices_are_the_modes():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices["throw"]
    choices = {a.dest: tuple(a.choices) for a in sub._actions if a.choices}
    assert choices["kind"] == modes.KINDS
    assert choices["method"] == modes.METHODS


def test_library_validates_against_the_modes():
    from mjxdart.optim import robust, search

    for kind in modes.KINDS:
        assert search.SearchOptions(kind=kind).kind == kind
    with pytest.raises(ValueError, match=r"SearchOptions\.kind: 'lob'"):
        search.SearchOptions(kind="lob")
    with pytest.raises(ValueError, match=r"SearchOptions\.method: 'newton'"):
        search.SearchOptions(method="newton")
    with pytest.raises(ValueError, match=r"SearchOptions\.pad_screen: 'yes', allowed True or False"):
        search.SearchOptions(pad_screen="yes")
    with pytest.raises(ValueError, match=r"SearchOptions\.pad_pick: 1, allowed True or False"):
        search.SearchOptions(pad_pick=1)
    with pytest.raises(ValueError, match=r"RobustOptions\.objective: 'max'"):
        robust.RobustOptions(objective="max")


def test_modes_import_no_jax():
    code = "import sys, mjxdart.modes, mjxdart.io.plan_io; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
