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


def test_positive_or_inf_also_accepts_inf():
    assert argtypes.positive_or_inf("inf") == float("inf") and argtypes.positive_or_inf("0.5") == 0.5
    for bad in ("0", "-inf", "nan", "-1", "x"):
        with pytest.raises(argparse.ArgumentTypeError, match="must be a positive number or inf"):
            argtypes.positive_or_inf(bad)


def test_even():
    assert argtypes.even(2)("4") == 4 and argtypes.even(0)("0") == 0
    for low, bad in ((2, "0"), (2, "3"), (0, "-2"), (0, "1"), (2, "2.0"), (2, "x")):
        with pytest.raises(argparse.ArgumentTypeError, match=f"must be an even integer >= {low}"):
            argtypes.even(low)(bad)


def test_multiple():
    assert argtypes.multiple(25)("1000") == 1000 and argtypes.multiple(25)("25") == 25
    for bad in ("0", "-25", "30", "1000.0", "x"):
        with pytest.raises(argparse.ArgumentTypeError, match="must be a positive multiple of 25"):
            argtypes.multiple(25)(bad)


def test_positive_ints():
    assert argtypes.positive_ints("1, 16,256") == [1, 16, 256]
    for bad in ("", "0,4", "a", "1,-1"):
        with pytest.raises(argparse.ArgumentTypeError, match="comma-separated positive integers"):
            argtypes.positive_ints(bad)


def test_counts():
    assert argtypes.counts("8, 0") == [8, 0]
    for bad in ("", "-1", "a", "8,-2"):
        with pytest.raises(argparse.ArgumentTypeError, match="comma-separated integers >= 0"):
            argtypes.counts(bad)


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


def test_value_lists_match_numpy_spacing_to_the_bit():
    import numpy as np

    assert argtypes.values("0.1,0.2") == [0.1, 0.2]
    assert argtypes.values("lin:0:0.1:16") == np.linspace(0, 0.1, 16).tolist()
    assert argtypes.values("log:1e-6:1e-4:3") == np.geomspace(1e-6, 1e-4, 3).tolist()
    for bad in ("lin:0:1", "log:0:1:3", "a,b", "", "lin:0:1:0", "1,nan"):
        with pytest.raises(argparse.ArgumentTypeError, match="a,b,c or lin:A:B:N"):
            argtypes.values(bad)


def test_pairs_intervals_ranges_and_weights():
    assert argtypes.pair("1,-2") == (1.0, -2.0)
    assert argtypes.interval("0.5,2") == (0.5, 2.0)
    assert argtypes.low_high("-0.2,0.3") == (-0.2, 0.3)
    assert argtypes.weights(3)("1,0.5,0") == (1.0, 0.5, 0.0)
    assert argtypes.numbers(3)("0.3,-0.1,0") == (0.3, -0.1, 0.0)
    for parse, bad, message in ((argtypes.pair, "1", "two comma-separated"), (argtypes.interval, "3,1", "T0 < T1"),
                                (argtypes.interval, "-1,1", "0 <= T0"), (argtypes.low_high, "0.5,0.1", "LOW <= HIGH"),
                                (argtypes.weights(3), "1,1", "3 comma-separated non-negative"),
                                (argtypes.weights(2), "1,-1", "non-negative"),
                                (argtypes.numbers(3), "1,nan,0", "3 comma-separated numbers"),
                                (argtypes.numbers(3), "1,2", "3 comma-separated numbers")):
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            parse(bad)


def test_seeds_parameters_assignments_and_kinds():
    assert argtypes.seeds("3") == range(3) and argtypes.seeds("2:5") == range(2, 5)
    assert argtypes.parameter("mpc.mu=0.5,0.9") == ("grid", "mpc.mu", [0.5, 0.9])
    assert argtypes.parameter("mpc.mu=uniform:0.3:0.9") == ("random", "mpc.mu", (0.3, 0.9, "uniform"))
    assert argtypes.assignment("a.b=1,2") == ("a.b", [1.0, 2.0]) and argtypes.assignment("a.b=3") == ("a.b", 3.0)
    kinds = argtypes.kind_sizes({"push": "N s", "friction": "mu"})
    assert kinds("push=lin:0:1:3") == ("push", (0.0, 0.5, 1.0))
    for parse, bad, message in ((argtypes.seeds, "0", "seeds are N"), (argtypes.seeds, "3:1", "seeds are N"),
                                (argtypes.parameter, "mpc.mu", "NAME=VALUES"),
                                (argtypes.parameter, "mpc.mu=uniform:1", "NAME=uniform:LOW:HIGH"),
                                (argtypes.assignment, "k", "PATH=VALUE"), (argtypes.assignment, "k=x", "VALUE must"),
                                (kinds, "shove=1", "KIND one of push, friction"), (kinds, "push=-1", "not be negative")):
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            parse(bad)
    assert argtypes.at_least(int, 0)("0") == 0
    with pytest.raises(argparse.ArgumentTypeError, match=">= 2"):
        argtypes.at_least(int, 2)("1")


def test_output_paths_are_checked_not_made(tmp_path):
    target = tmp_path / "a" / "b" / "plot.png"
    assert argtypes.output_path(".png")(str(target)) == str(target) and not (tmp_path / "a").exists()
    assert argtypes.output_path(".png")("") is None
    (tmp_path / "file").write_text("x")
    for text, message in ((str(tmp_path / "plot.jpg"), "must name a .png"), (str(tmp_path / "file" / "p.png"),
                                                                            "not a writable folder"),
                          (str(tmp_path), "is a folder")):
        with pytest.raises(argparse.ArgumentTypeError, match=message):
            argtypes.output_path(".png" if "is a folder" not in message else "")(text)
