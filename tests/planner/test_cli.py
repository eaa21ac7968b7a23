"""`cavshield train` / `cavshield evaluate` command lines: grouped short help, --help-all, plain text, and
errors that name the flag (exit status 2)."""

import dataclasses
import re
import subprocess
import sys

import pytest

from cavshield.cli import main as cli_main
from cavshield.planner.cli import COMMON_FIELDS, COMPUTED_FIELDS, field_sections, flag, flag_message
from cavshield.planner.train_maddpg import Args

#: RST markup that must not reach a help text a person reads.
RST = re.compile(r"``|:(?:func|class|meth|mod|data|attr|obj):`")


def help_text(capsys, monkeypatch, *argv):
    """stdout of ``cavshield *argv`` at 80 columns, which must exit 0."""
    monkeypatch.setenv("COLUMNS", "80")
    with pytest.raises(SystemExit) as stop:
        cli_main(list(argv))
    assert stop.value.code == 0
    return capsys.readouterr().out


def test_train_help_is_short_grouped_and_points_to_help_all(capsys, monkeypatch):
    """Plain --help fits in 120 lines, shows the heading of each Args section that holds a common flag and only
    the common flags, and says that --help-all shows everything."""
    text = help_text(capsys, monkeypatch, "train", "--help")
    assert len(text.splitlines()) <= 120
    headings = [line[:-1] for line in text.splitlines() if re.fullmatch(r"[a-z][a-z ,]+:", line)]
    with_common = [title for title, names in field_sections() if set(names) & set(COMMON_FIELDS)]
    assert headings == ["options"] + with_common and len(with_common) >= 6
    assert "--help-all" in text and "every flag" in text
    shown = set(re.findall(r"^  (--[a-z0-9-]+)", text, re.M))
    assert {flag(name) for name in COMMON_FIELDS} <= shown
    assert "--gumbel-temperature" not in shown and "--stop-after-episodes" not in shown
    assert not RST.search(text)


def test_train_help_all_lists_every_field_in_plain_text(capsys, monkeypatch):
    """--help-all lists a flag for every Args field (the computed ones excepted), with no RST markup."""
    text = help_text(capsys, monkeypatch, "train", "--help-all")
    shown = set(re.findall(r"^  (--[a-z0-9-]+)", text, re.M))
    fields = {f.name for f in dataclasses.fields(Args)} - set(COMPUTED_FIELDS)
    assert {flag(name) for name in fields} <= shown
    assert sum(len(names) for _, names in field_sections()) == len(fields)
    assert "SPIBB, Laroche et al. 2019" in text  # the whole docstring, not its first sentence
    assert not RST.search(text)


def test_hidden_flags_still_parse(tmp_path):
    """A flag that plain --help does not show is still accepted, with its declared type."""
    from cavshield.cli import build_parser
    from cavshield.planner.cli import args_from_namespace

    namespace = build_parser().parse_args(
        ["train", "--gumbel-temperature", "0.5", "--reward-weight", "0.25", "--out", str(tmp_path)]
    )
    args = args_from_namespace(namespace)
    assert args.gumbel_temperature == 0.5 and args.reward_weight == 0.25


@pytest.mark.parametrize(
    "argv,named",
    [
        (["train", "--episodes", "0"], "--episodes"),
        (["train", "--burn-in", "20"], "--burn-in"),
        (["train", "--policy-prior", "speed-gain", "--no-time-feature"], "--time-feature"),
        (["train", "--density", "0"], "--density"),
        (["train", "--selection-margin", "nan"], "--selection-margin"),
        (["evaluate", "--policy", "keep-lane", "--episodes", "0"], "--episodes"),
        (["evaluate", "--policy", "keep-lane", "--density", "-1"], "--density"),
        (["evaluate", "--policy", "keep-lane", "--cav-ratio", "2"], "--cav-ratio"),
        (["evaluate", "--policy", "keep-lane", "--cache", "cells"], "--cache"),
    ],
)
def test_a_bad_value_names_the_flag_and_exits_2(argv, named, capsys, tmp_path):
    """The error message names the flag, never the dataclass field, and the exit status is 2."""
    extra = ["--out", str(tmp_path / "run")] if argv[0] == "train" else []
    assert cli_main(argv + extra) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and named in err, err
    assert "Args." not in err and "EvalConfig." not in err


def test_train_episodes_0_through_the_console_script(tmp_path):
    """`python -m cavshield.cli train --episodes 0` exits 2 with an error that names --episodes."""
    result = subprocess.run(
        [sys.executable, "-m", "cavshield.cli", "train", "--episodes", "0", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2 and "error: --episodes must be" in result.stderr, result.stderr


def test_flag_message_maps_fields_and_simulator_checks():
    """Args / EvalConfig fields become flags, as do the simulator fields the train flags set."""
    assert flag_message("Args.n_step must be an int >= 1, got 0") == "--n-step must be an int >= 1, got 0"
    assert flag_message("EvalConfig.num_envs must be") == "--num-envs must be"
    assert flag_message("FreewayConfig.density 2.0 is too high") == "--density 2.0 is too high"
    assert flag_message("no field here") == "no field here"
