"""jaxmpc.argtypes: the command lines' argument types accept what they say and refuse the rest."""

import argparse

import pytest

from jaxmpc import argtypes


@pytest.mark.parametrize("kind, text, value", [(int, "3", 3), (float, "0.25", 0.25), (float, "1e-3", 1e-3)])
def test_positive_accepts_positive_numbers(kind, text, value):
    assert argtypes.positive(kind)(text) == value


@pytest.mark.parametrize("kind, text", [(int, "0"), (int, "-2"), (int, "1.5"), (int, "x"), (float, "0"), (float, "-1"),
                                        (float, "inf"), (float, "nan"), (float, "")])
def test_positive_refuses_the_rest(kind, text):
    with pytest.raises(argparse.ArgumentTypeError, match="must be a positive"):
        argtypes.positive(kind)(text)


def test_positive_ints():
    assert argtypes.positive_ints("1, 16,256") == [1, 16, 256]
    for bad in ("", "0,4", "a", "1,-1"):
        with pytest.raises(argparse.ArgumentTypeError, match="comma-separated positive integers"):
            argtypes.positive_ints(bad)


def test_names_and_choice():
    assert argtypes.names(("a", "b"))("b, a") == ["b", "a"]
    with pytest.raises(argparse.ArgumentTypeError, match="choose from a, b"):
        argtypes.names(("a", "b"))("a,c")
    assert argtypes.choice(("trot", "walk"), "gait")("walk") == "walk"
    with pytest.raises(argparse.ArgumentTypeError, match="unknown gait 'run'; choose one of trot, walk"):
        argtypes.choice(("trot", "walk"), "gait")("run")


def test_errors_reach_the_user_as_exit_status_2(capsys):
    parser = argparse.ArgumentParser(prog="p")
    parser.add_argument("--n", type=argtypes.positive_int)
    with pytest.raises(SystemExit) as e:
        parser.parse_args(["--n", "0"])
    assert e.value.code == 2 and "must be a positive integer, got '0'" in capsys.readouterr().err
