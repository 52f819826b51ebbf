"""Every `twfbip` option: help with its default, and one meaning per name across the subcommands.

The table `SHARED` is the contract: a name that more than one subcommand takes must be
listed, and each of its help texts must say the one meaning the table gives (a pattern
the help matches). A new option with a name another subcommand already uses for
something else fails here. Old spellings kept after a rename (`twfbip_cli.aliases`)
still parse and say their new name in one line on standard error.
"""

from __future__ import annotations

import argparse
import collections
import importlib
import re

import pytest

from twfbip_cli.aliases import is_deprecated
from twfbip_cli.main import COMMANDS

#: name: (the one meaning, a pattern every help of that name matches)
SHARED = {
    "--atol": ("absolute tolerance of the ODE solver", r"absolute tolerance of the ODE solver"),
    "--rtol": ("relative tolerance of the ODE solver", r"relative tolerance of the ODE solver"),
    "--solver": ("the diffrax ODE solver", r"ODE solver"),
    "--max-steps": ("the step limit of one ODE solve", r"step limit of one ODE solve"),
    "--tilt-limit": ("the tilt that ends a run", r"\|theta_j\|"),
    "--rig": ("the rig", r"^the rig"),
    "--basis": ("the modal basis", r"^modal basis"),
    "--modes": ("bending modes per beam", r"modes per beam"),
    "--motor-reaction": ("the stator's reaction torque", r"reaction torque"),
    "--self-weight": ("the beam's self-weight stiffness", r"self-weight|own weight"),
    "--set": ("fix a parameter", r"^fix a parameter"),
    "--params": ("parameter overrides from a JSON file", r"parameter overrides"),
    "--scenario": ("the scenario", r"scenario|rest: "),
    "--t1": ("the end time of each run", r"end time|horizon"),
    "--samples": ("samples per run on [0, t1]", r"samples per run|output rows"),
    "--y0": ("the fixed initial state", r"initial (state|coordinate)"),
    "--outputs": ("the measured output columns used", r"^comma list of the (output columns|measured outputs)"),
    "--intersample": ("how an input is read between samples", r"intersample|between samples"),
    "--free": ("the parameters estimated", r"^comma list of .*parameters"),
    "--noise": ("an output's noise standard deviation", r"noise standard deviation"),
    "--starts": ("optimiser starting points", r"start"),
    "--draws": ("the number of parameter draws", r"draws"),
    "--duration": ("the length of a test log", r"length"),
    "--rate": ("the sample rate of a log", r"sample rate|DAQ rate"),
    "--band-outputs": ("outputs whose bands are drawn", r"bands"),
    "--vary": ("a varied parameter NAME~DIST", r"varied parameter|parameter draws"),
    "--seed": ("the seed of the command's random numbers", r"^seed of"),
    "--bootstrap": ("the number of bootstrap replicates", r"bootstrap replicates"),
    "--chunk": ("runs per device per compiled call", r"runs per device"),
    "--coordinator": ("distributed run", r"^distributed run"),
    "--num-processes": ("distributed run", r"^distributed run"),
    "--process-id": ("distributed run", r"^distributed run"),
    "--distributed": ("join a cluster", r"cluster"),
    "--iterations": ("optimiser iterations", r"iterations|Adam steps"),
    "--max-iterations": ("the optimiser's iteration limit", r"iterations"),
    "--learning-rate": ("Adam's step", r"^Adam step"),
    "--tilts": ("initial tilts of the training runs", r"^initial tilts of the training runs"),
    "--held-out": ("initial tilts of the held-out runs", r"^initial tilts of the held-out runs"),
    "--weights": ("LQR weights", r"^LQR weights"),
    "--limit": ("the largest voltage of an input", r"^saturation of an input|^peak voltage of"),
    "--with-piezo": ("the patches are feedback inputs too", r"patch"),
    "--policy": ("the motor voltages' feedback", r"motor"),
    "--out": ("where the command writes its result (a file or a folder)", r"\w"),
    "--plot": ("a figure of the result", r"plot|figure"),
    "--resid": ("the residual analysis figure", r"residual analysis"),
    # modes prints its JSON, posterior writes its summary JSON into the file given: a JSON form of the result.
    "--json": ("the result as JSON (on standard output, or into the file given)", r"JSON"),
    "--prior": ("a prior of a parameter, NAME~DIST", r"prior|uncertain parameters"),
    "--quiet": ("no progress output", r"^no progress"),
    "--allow-slow-sampling": ("accept a slowly sampled log", r"^accept a log sampled slower"),
}


def subcommand_parsers():
    """`(name, parser)` of every subcommand, `control lqr` and `study convergence` style for the nested ones."""
    for name, (module_name, _) in COMMANDS.items():
        parser = importlib.import_module(module_name).build_parser()
        nested = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if nested:
            for sub, sub_parser in nested[0].choices.items():
                yield f"{name} {sub}", sub_parser
        else:
            yield name, parser


def options(parser):
    for action in parser._actions:
        if action.option_strings and not isinstance(action, argparse._HelpAction) and not is_deprecated(action):
            yield action


def takes_a_value(action) -> bool:
    return action.nargs != 0


PARSERS = list(subcommand_parsers())


def test_every_subcommand_is_walked():
    names = {name.split()[0] for name, _ in PARSERS}
    assert names == set(COMMANDS)
    assert {"control lqr", "control tune", "study convergence", "study control-tuning"} <= {n for n, _ in PARSERS}


@pytest.mark.parametrize("name,parser", PARSERS, ids=[n for n, _ in PARSERS])
def test_every_option_has_help_with_its_default(name, parser):
    assert parser.description, f"twfbip {name} has no description"
    missing = []
    for action in options(parser):
        option = action.option_strings[0]
        if not action.help or action.help == argparse.SUPPRESS:
            missing.append(f"{option}: no help")
        elif takes_a_value(action) and not action.required and not re.search(r"default|required", action.help):
            missing.append(f"{option}: the help does not state the default ({action.default!r})")
    assert not missing, f"twfbip {name}: " + "; ".join(missing)


def test_a_shared_name_means_one_thing():
    uses = collections.defaultdict(list)
    for name, parser in PARSERS:
        for action in options(parser):
            for option in action.option_strings:
                uses[option].append((name, action.help))
    problems = []
    for option, where in sorted(uses.items()):
        if len(where) < 2:
            continue
        if option not in SHARED:
            problems.append(f"{option} is taken by {', '.join(n for n, _ in where)} but has no meaning in SHARED")
            continue
        meaning, pattern = SHARED[option]
        for name, text in where:
            if not re.search(pattern, text, flags=re.IGNORECASE):
                problems.append(f"{option} in twfbip {name} ({text!r}) does not mean {meaning!r}")
    assert not problems, "\n".join(problems)


# --- the old spellings ----------------------------------------------------------------------

def _parse(command: str, argv: list[str]):
    module = importlib.import_module(COMMANDS[command.split()[0]][0])
    return module.build_parser().parse_args(command.split()[1:] + argv)


@pytest.mark.parametrize("command,old,new,dest,value", [
    ("simulate", ["--init", "theta1=0.1"], ["--y0", "theta1=0.1"], "y0", ["theta1=0.1"]),
    ("montecarlo", ["--outputs", "w1_tip"], ["--band-outputs", "w1_tip"], "band_outputs", "w1_tip"),
    ("sweep", ["--outputs", "X"], ["--band-outputs", "X"], "band_outputs", "X"),
    ("control tune", ["--steps", "3"], ["--iterations", "3"], "iterations", 3),
    ("study control-tuning", ["--steps", "4"], ["--iterations", "4"], "iterations", 4),
    ("study basis-bias", ["--max-steps", "5"], ["--max-iterations", "5"], "max_iterations", 5),
    ("study fit-benchmark", ["--json", "b.json"], ["--out", "b.json"], "out", "b.json"),
])
def test_old_spellings_still_parse_and_say_the_new_name(command, old, new, dest, value, capsys):
    required = {"simulate": ["--scenario", "rest"], "montecarlo": ["--scenario", "rest"],
                "sweep": ["--scenario", "rest"], "control tune": ["--out", "g.json"],
                "study control-tuning": ["--out", "d"], "study basis-bias": ["--out", "d"]}.get(command, [])
    with_new = _parse(command, required + new)
    assert capsys.readouterr().err == ""
    with_old = _parse(command, required + old)
    err = capsys.readouterr().err.strip().splitlines()
    assert getattr(with_old, dest) == getattr(with_new, dest) == value
    assert len(err) == 1 and old[0] in err[0] and "deprecated" in err[0] and new[0] in err[0], err


def test_an_old_spelling_is_checked_as_the_new_one():
    from twfbip_cli.args import UsageError

    with pytest.raises(UsageError, match="--steps: expected an integer"):
        _parse("control tune", ["--out", "g.json", "--steps", "many"])


def test_fit_old_input_spellings_are_the_intersample_kinds(tmp_path, capsys):
    """`--hold-motor` is the zoh of Va1 and Va2 (with --shooting: held exactly), `--interp KIND`
    the KIND of every input, `--init` on a coordinate the fixed initial state `--y0`."""
    import numpy as np

    from twfbip_cli import fit

    t = np.arange(201) * 0.005
    log = tmp_path / "balance.csv"
    rows = ["t,V1,V2,Va1,Va2,theta1,theta2"] + [f"{x:.3f},0,0,{np.sin(5 * x):.6f},{np.sin(5 * x):.6f},0,0" for x in t]
    log.write_text("\n".join(rows) + "\n")
    common = [str(log), "--rig", "robot", "--modes", "1", "--free", "K_t", "--shooting", "0.25"]

    def settings(*extra):
        experiments, _, s = fit.settings_from_args(fit.build_parser().parse_args(common + list(extra)))
        return experiments[0], s

    exp, s = settings("--intersample", "Va1=zoh", "--intersample", "Va2=zoh")
    assert s.shooting.hold and exp.kinds["Va1"] == exp.kinds["Va2"] == "zoh" and exp.kinds["V1"] == "spline"
    assert capsys.readouterr().err == ""
    old, s_old = settings("--hold-motor")
    assert s_old.shooting.hold and old.kinds == exp.kinds
    assert "--hold-motor is deprecated" in capsys.readouterr().err
    exp, s = settings("--intersample", "foh", "--intersample", "V2=zoh")
    assert not s.shooting.hold and exp.kinds == {"V1": "foh", "V2": "zoh", "Va1": "foh", "Va2": "foh"}
    old, _ = settings("--interp", "linear", "--intersample", "V2=zoh")
    assert old.kinds == exp.kinds and "--interp is deprecated" in capsys.readouterr().err
    exp, _ = settings("--init", "theta1=0.01")
    err = capsys.readouterr().err.strip().splitlines()
    assert dict(exp.y0) == {"theta1": 0.01} and len(err) == 1 and "use --y0 theta1=0.01" in err[0], err
