"""The `gdn` command wires the areas' commands lazily: its help imports none of them (nor torch
or pybullet), each stored summary is its command's own, and a command whose extra is not
installed says which extra to install."""

from __future__ import annotations

import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from gdn_cli.main import LAZY_COMMANDS, LazyCommand, app


def test_gdn_help_imports_no_area_nor_torch_or_pybullet():
    code = (
        "import sys\n"
        "from gdn_cli.main import app\n"
        "try:\n"
        "    app(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "loaded = [m for m in ('torch', 'pybullet', 'trimesh', 'onnxruntime', 'gdn_train',"
        " 'gdn_data', 'gdn_client', 'gdn_service', 'gdn_sim') if m in sys.modules]\n"
        "print('LOADED', loaded)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "LOADED []" in result.stdout
    for name in LAZY_COMMANDS:
        assert name in result.stdout


@pytest.mark.parametrize("name", sorted(LAZY_COMMANDS))
def test_each_stored_summary_is_the_commands_own(name):
    command = LAZY_COMMANDS[name].load(name)
    help_text = command.help or ""
    assert help_text.strip().splitlines()[0] == LAZY_COMMANDS[name].help


def test_a_command_runs_through_the_lazy_group():
    result = CliRunner().invoke(app, ["info"])
    assert result.exit_code == 0 and "gripper_version" in result.stdout
    result = CliRunner().invoke(app, ["train", "--help"])
    assert result.exit_code == 0 and "CONFIG" in result.stdout


def test_a_missing_extra_is_named(capsys):
    missing = LazyCommand("gdn_no_such_area.cli", "run", "Nothing.", "train")
    with pytest.raises(typer.Exit) as stopped:
        missing.load("nothing")
    assert stopped.value.exit_code == 2
    assert "needs the 'train' extra" in capsys.readouterr().err


def test_data_generate_and_evaluator_share_the_backend_option():
    """`gdn data evaluator --backend` is `gdn data generate`'s: the same choices and help, and
    an unknown backend refused before any work."""
    from gdn_data.cli import app as data_app

    group = typer.main.get_command(data_app)
    options = {
        name: next(p for p in group.commands[name].params if p.name == "backend")
        for name in ("generate", "evaluator")
    }
    assert all(p.opts == ["--backend"] for p in options.values())
    assert options["generate"].help == options["evaluator"].help
    assert options["generate"].default == options["evaluator"].default == "local"
    for name in ("generate", "evaluator"):
        result = CliRunner().invoke(data_app, [name, "--backend", "dask"])
        assert result.exit_code == 2 and "--backend" in result.output
