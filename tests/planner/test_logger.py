"""ScalarLogger: the CSV always, TensorBoard events only with ``tensorboard`` (``cavshield train --tensorboard``)."""

from __future__ import annotations

import os

import pytest

from cavshield.planner.logger import TENSORBOARD_DIR, ScalarLogger, read_scalars
from cavshield.planner.train_maddpg import main
from tests.planner.fake_env import factory
from tests.planner.test_train_maddpg import tiny


def _event_files(folder):
    return [name for name in os.listdir(folder) if name.startswith("events.out.tfevents")] if folder.is_dir() else []


def test_tensorboard_events_only_when_asked(tmp_path):
    """tensorboard=True writes an event file beside scalars.csv; the default writes the CSV alone."""
    pytest.importorskip("tensorboard")
    for name, flag in (("on", True), ("off", False)):
        logger = ScalarLogger(tmp_path / name, tensorboard=flag)
        logger.scalar("charts/episodic_return", 1.5, 3)
        logger.close()
        assert read_scalars(tmp_path / name, "charts/episodic_return") == [(3, 1.5)]
    assert _event_files(tmp_path / "on" / TENSORBOARD_DIR)
    assert not (tmp_path / "off" / TENSORBOARD_DIR).exists()


def test_train_tensorboard_flag_writes_events(tmp_path):
    """`train --tensorboard` (Args.tensorboard) puts TensorBoard events into the run directory."""
    pytest.importorskip("tensorboard")
    main(tiny(tmp_path, episodes=1, tensorboard=True), factory())
    assert _event_files(tmp_path / "run" / TENSORBOARD_DIR)
    assert (tmp_path / "run" / "scalars.csv").is_file()


def test_train_cli_has_the_tensorboard_flag():
    """The train parser accepts --tensorboard / --no-tensorboard."""
    import argparse

    from cavshield.planner.cli import add_arguments, args_from_namespace

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert args_from_namespace(parser.parse_args(["--tensorboard"])).tensorboard is True
    assert args_from_namespace(parser.parse_args([])).tensorboard is False
