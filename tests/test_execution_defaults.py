"""One set of noise and controller defaults for ``simulate``, ``risk`` and ``plan --risk-runs``:
the three parsers resolve to the same execution, the risk objective ranks under it, the docs
table is the code's, and the line that names an execution says what ran."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from needle_ompl.cli import build_parser
from needle_ompl.commands.noise_options import defaults_table, describe, execution_from_args
from needle_ompl.simulation import defaults

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = {"kappa_sd": 0.15, "kappa_noise": 0.1, "phi_sd": 0.05, "sensor_sd": 0.3, "loop": "closed",
            "correction": "local", "replan_every": 10.0, "replan_time": 0.1, "estimator": None}
"""The risk study's protocol (docs/simulation.md), written out here independently of the code."""
COMMANDS = {"simulate": ["simulate", "scene.yaml", "--runs", "1", "--out", "o"], "risk": ["risk", "p.json"],
            "plan": ["plan", "scene.yaml", "--risk-runs", "5"]}


def _parse(words: list[str]) -> argparse.Namespace:
    return build_parser(words[0]).parse_args(words)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_defaults_to_the_protocol(command):
    assert execution_from_args(_parse(COMMANDS[command])) == PROTOCOL


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_explicit_options_resolve_alike_in_every_command(command):
    extra = ["--kappa-sd", "0", "--kappa-noise", "0", "--phi-sd", "0", "--sensor-sd", "0",
             "--correction", "tree", "--replan-time", "0.05"]
    ex = execution_from_args(_parse([*COMMANDS[command], *extra]))
    assert ex == {"kappa_sd": 0.0, "kappa_noise": 0.0, "phi_sd": 0.0, "sensor_sd": 0.0, "loop": "closed",
                  "correction": "tree", "replan_every": 2.0, "replan_time": 0.05, "estimator": None}
    # --open-loop and --loop open are one option; --replan-every overrides the correction's interval
    for words in (["--open-loop"], ["--loop", "open"]):
        assert execution_from_args(_parse([*COMMANDS[command], *words]))["loop"] == "open"
    assert execution_from_args(_parse([*COMMANDS[command], "--replan-every", "5"]))["replan_every"] == 5.0


def test_the_risk_objective_ranks_under_the_defaults():
    from needle_ompl.simulation.controller import LOCAL_REPLAN_EVERY
    from needle_ompl.simulation.risk_plan import DEFAULT_NOISE, RISK_LOOP

    u = DEFAULT_NOISE
    assert (u.kappa_sd, u.kappa_noise, u.phi_sd, u.sensor_sd) == (0.15, 0.1, 0.05, 0.3)
    assert RISK_LOOP.local and not RISK_LOOP.open_loop
    assert RISK_LOOP.replan_every == LOCAL_REPLAN_EVERY == defaults.REPLAN_EVERY["local"] == 10.0
    assert RISK_LOOP.replan_time == 0.1


def test_the_python_simulation_defaults_to_the_same_execution(tmp_path):
    from needle_ompl.studies.simulations import Simulation

    noise = Simulation("scene.yaml", 1, 1.0).noise()
    assert {k: noise[k] for k in PROTOCOL} == PROTOCOL


def test_the_docs_table_is_the_codes():
    text = (ROOT / "docs" / "simulation.md").read_text()
    start = "<!-- execution defaults: noise_options.defaults_table() -->"
    end = "<!-- end execution defaults -->"
    assert start in text and end in text
    table = text.split(start, 1)[1].split(end, 1)[0].strip()
    assert table == defaults_table(), "paste noise_options.defaults_table() into docs/simulation.md"
    for flag, value in (("--kappa-sd", "0.15"), ("--kappa-noise", "0.1"), ("--phi-sd", "0.05"),
                        ("--sensor-sd", "0.3"), ("--correction", "local")):
        assert f"| `{flag}` | {value} |" in table


def test_the_line_names_the_noise_and_controller():
    assert describe(PROTOCOL) == ("noise: kappa-sd 0.15 kappa-noise 0.1 phi-sd 0.05 sensor-sd 0.3; "
                                  "controller: local correction every 10 mm")
    tree = {**PROTOCOL, "kappa_noise": 0.0, "correction": "tree", "replan_every": 2.0}
    assert describe(tree) == ("noise: kappa-sd 0.15 kappa-noise 0 phi-sd 0.05 sensor-sd 0.3; "
                              "controller: tree replanning every 2 mm, at most 0.1 s each")
    assert describe({**PROTOCOL, "loop": "open"}).endswith("; controller: open loop")
