"""The library speaks of its parameters, the CLI of its flags (issue 39 §1).

A library message names a parameter as ``name=VALUE`` or `` `name` `` (``num_demos=5``, `` `first_demo` ``), never
as a ``--flag``: a Python user has no flags. ``d2r`` shows the same message with its own flags
(:func:`torchrl_d2r.cli._as_flags`), so a CLI user still reads which flag to change.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import torchrl_d2r
from torchrl_d2r.cli import _as_flags, build_parser

PACKAGE = Path(torchrl_d2r.__file__).resolve().parent
#: a ``--flag`` outside backticks (a backticked command line, `` `d2r collect --overwrite` ``, is a command to run)
BARE_FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def _strings(tree: ast.AST):
    """(line, text) of every string in ``tree`` but docstrings and ``add_argument``'s flag names; an f-string is
    one text, its fields as ``{}``."""
    skip = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body \
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
            skip.add(id(body[0].value))
        if isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "add_argument":
            skip.update(id(a) for a in node.args)  # a script's own argparse flags (testing/latency_server.py)
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr):
            skip.update(id(v) for v in node.values)
            yield node.lineno, "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in node.values)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            yield node.lineno, node.value


def library_flag_mentions(package: Path = PACKAGE) -> list[str]:
    """``file:line: flags`` for every library string (cli.py aside) that names a bare ``--flag``."""
    found = []
    for path in sorted(package.rglob("*.py")):
        if path.name == "cli.py" and path.parent == package:
            continue
        for line, text in _strings(ast.parse(path.read_text(), filename=str(path))):
            flags = BARE_FLAG.findall(re.sub(r"``.*?``|`[^`]*`", "", text))
            if flags:
                found.append(f"{path.relative_to(package)}:{line}: {flags}")
    return sorted(found)


def test_no_library_message_names_a_cli_flag():
    assert library_flag_mentions() == []


def test_the_scan_finds_a_flag(tmp_path):
    """The scan above would see a regression: a bare flag in a raise, an f-string and a note; not a backticked
    command, a docstring or a script's argparse flag."""
    (tmp_path / "mod.py").write_text(
        '"""Docs may say --num-demos."""\n'
        'def f(n, p):\n'
        '    """--first-demo too."""\n'
        '    p.add_argument("--slots")\n'
        '    note = "see `d2r collect --overwrite`"\n'
        '    if n:\n'
        '        raise ValueError(f"--num-demos {n} is too many")\n'
        '    return "pass --camera NAME"\n')
    assert library_flag_mentions(tmp_path) == ["mod.py:7: ['--num-demos']", "mod.py:8: ['--camera']"]


def test_the_cli_names_each_parameter_by_its_flag():
    flags = build_parser().parse_args(["optimize", "--demos", "d", "--critic", "c", "--meta", "m",
                                       "--out", "o"]).parameter_flags
    assert flags["num_demos"][:2] == ("--num-demos", True) and flags["real_robot"][:2] == ("--real-robot", False)
    assert flags["alignment"] == flags["label_alignment"]  # load_d_sub's name for --label-alignment
    assert flags["success_once_is_enough"] == ("--raw-labels", False, True)  # a switch that turns it off
    text = ("num_test=2: the selection episodes=0,1 has 2 episode(s), 0 after the 2 optimization demos "
            "(`num_demos`); pass num_test=0 or fewer; real_robot=True, raw_labels=False; success_last_k_max=3, "
            "D2R_NUM_DEMOS, the demos, my.num_demos=1, alignment=official, success_once_is_enough=False")
    assert _as_flags(text, flags) == (
        "--num-test 2: the selection --episodes 0,1 has 2 episode(s), 0 after the 2 optimization demos "
        "(--num-demos); pass --num-test 0 or fewer; --real-robot, no --raw-labels; success_last_k_max=3, "
        "D2R_NUM_DEMOS, the demos, my.num_demos=1, --label-alignment official, --raw-labels")
    # each command its own flags: collect's --episodes is a count, its parameters are collect's
    collect = build_parser().parse_args(["collect", "--task", "t", "--out", "o"]).parameter_flags
    assert "num_demos" not in collect and collect["keep_failures"][:2] == ("--keep-failures", False)

