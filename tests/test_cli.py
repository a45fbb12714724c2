"""The command line itself: --version, --help without numerical libraries (each in a process of
its own), every command's options, negative vectors."""

from __future__ import annotations

import subprocess
import sys
from importlib.metadata import version

import clirun
import pytest

from needle_ompl.cli import build_parser, join_negative_values, selected_command
from needle_ompl.commands import COMMANDS

CLI = [sys.executable, "-m", "needle_ompl.cli"]


def test_version_is_the_installed_distribution_version():
    r = subprocess.run([*CLI, "--version"], capture_output=True, text=True)
    assert r.returncode == 0
    assert r.stdout == f"needle-ompl {version('needle-ompl')}\n"


def test_help_loads_no_numerical_library():
    code = ("import sys\nfrom needle_ompl.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
            "heavy = sorted(m for m in ('numpy', 'numba', 'scipy', 'ompl', 'matplotlib')\n"
            "               if m in sys.modules)\n"
            "print('HEAVY', heavy)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "HEAVY []" in r.stdout
    for name in COMMANDS:
        assert name in r.stdout


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_its_options(name):
    r = clirun.run(name, "--help")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: needle-ompl {name}")


def test_negative_vectors_are_values_not_options():
    argv = ["scene", "from-segmentation", "labels.nii.gz", "--obstacle-labels", "1",
            "--insertion", "-1,-2.5,3", "--target", "-62.5,20,-40", "--target-direction", "-.5,0,-1",
            "--out", "s.yaml"]
    parser = build_parser(selected_command(argv))
    args = parser.parse_args(join_negative_values(argv, parser))
    assert (args.insertion, args.target, args.target_direction) == ("-1,-2.5,3", "-62.5,20,-40", "-.5,0,-1")
    assert args.image == "labels.nii.gz"


def test_an_option_value_is_never_taken_for_the_command():
    assert selected_command(["--version"]) is None
    assert selected_command(["plan", "scene.yaml", "--out", "view"]) == "plan"
