"""One owner per kind of run directory (issue 39 §3): :mod:`torchrl_d2r.run_files` names an optimize run's files
and holds the one policy for a cut line of its JSONL logs, :mod:`torchrl_d2r.rl.run_files` names an RL recipe
run's; no other module of the package or the recipes spells a file name."""
from __future__ import annotations

import ast
import json
import warnings
from pathlib import Path

import pytest

import torchrl_d2r
from torchrl_d2r.optim.plots import objective_figure
from torchrl_d2r.optim.report import ReportError, build_report
from torchrl_d2r.run_files import RunFiles, json_line, read_jsonl

from test_report import _finished_run

PACKAGE = Path(torchrl_d2r.__file__).resolve().parent
RECIPES = PACKAGE.parent / "recipes"
#: an optimize run directory's file and folder names: only run_files.py spells them
OPTIMIZE_NAMES = ("settings.json", "data.json", "best.json", "clip_scores.json", "steps.jsonl", "score_cache.sqlite",
                  "evaluations.jsonl", "warnings.txt")
OPTIMIZE_FOLDERS = ("runs", "plots", "frames", ".lock", "report.html")
#: an RL recipe run's files: only rl/run_files.py spells them
RL_NAMES = ("summary.json", "episodes.jsonl")
#: the folder of a page's images (run_files.page_assets), for both kinds
PAGE_ASSETS = ("_files",)


def _code_strings(tree: ast.AST):
    """(line, text) of every string but docstrings and argparse ``help=`` texts (prose for people)."""
    skip = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body \
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
            skip.add(id(body[0].value))
        if isinstance(node, ast.keyword) and node.arg == "help":
            skip.update(id(n) for n in ast.walk(node.value))
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            yield node.lineno, node.value


def _path_joins(tree: ast.AST):
    """(line, name) of every ``path / "name"`` with a literal name."""
    for node in ast.walk(tree):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            for side in (node.left, node.right):
                if isinstance(side, ast.Constant) and isinstance(side.value, str):
                    yield node.lineno, side.value


def spellings(*roots: Path, owners=("run_files.py", "rl/run_files.py")) -> list[str]:
    """``file:line: name`` wherever a module under ``roots`` other than the owners spells a run file's name (an
    optimize run's or an RL run's)."""
    names, folders = OPTIMIZE_NAMES + RL_NAMES, OPTIMIZE_FOLDERS + OPTIMIZE_NAMES + RL_NAMES
    found = []
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            rel = path.relative_to(root)
            if rel.as_posix() in owners:
                continue
            tree = ast.parse(path.read_text(), filename=str(path))
            found += [f"{rel}:{line}: {name}" for line, text in _code_strings(tree) for name in names
                      if name in text]
            found += [f"{rel}:{line}: {name}" for line, text in _code_strings(tree) for name in PAGE_ASSETS
                      if text.startswith(name)]  # a suffix: ``page.stem + "_files"``
            found += [f"{rel}:{line}: {name}" for line, name in _path_joins(tree) if name in folders]
    return sorted(found)


def test_no_module_but_the_owner_spells_a_run_file():
    assert spellings(PACKAGE, RECIPES) == []


def test_the_scan_sees_a_spelling(tmp_path):
    (tmp_path / "mod.py").write_text(
        '"""A docstring may say best.json."""\n'
        'def f(run, p):\n'
        '    p.add_argument("--x", help="writes RUN/report.html and RUN/best.json")\n'
        '    log = run / "runs" / name / "steps.jsonl"\n'
        '    return f"{run} has no settings.json"\n')
    (tmp_path / "recipe.py").write_text('def g(run, page):\n    return (run / "summary.json").read_text()\n'
                                        '    assets = page.stem + "_files"\n')
    assert spellings(tmp_path) == ["mod.py:4: runs", "mod.py:4: steps.jsonl", "mod.py:4: steps.jsonl",
                                   "mod.py:5: settings.json", "recipe.py:2: summary.json", "recipe.py:2: summary.json",
                                   "recipe.py:3: _files"]


# ---- the one policy for a cut line -----------------------------------------------------------------
def test_a_cut_last_line_is_skipped_with_a_warning_and_repaired_by_the_writer(tmp_path):
    log = tmp_path / "steps.jsonl"
    assert read_jsonl(log) == []  # no log yet
    log.write_text(json_line({"step": 0}) + json_line({"step": 1}) + '{"step": 2, "candi')
    with pytest.warns(UserWarning, match="last line is cut .* read without it"):
        assert read_jsonl(log) == [{"step": 0}, {"step": 1}]
    assert log.read_text().endswith('"candi')  # a reader leaves the file alone
    with pytest.warns(UserWarning, match="dropped from the log"):
        assert read_jsonl(log, repair=True) == [{"step": 0}, {"step": 1}]
    assert log.read_text() == json_line({"step": 0}) + json_line({"step": 1})
    log.write_text(log.read_text().rstrip("\n"))  # complete, but the next line would be glued on
    read_jsonl(log, repair=True)
    assert log.read_text().endswith("}\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a whole log: no warning
        assert len(read_jsonl(log)) == 2


def test_a_cut_line_before_the_last_is_an_error(tmp_path):
    log = tmp_path / "steps.jsonl"
    log.write_text(json_line({"step": 0}) + '{"step": 1, "cand\n' + json_line({"step": 2}))
    with pytest.raises(ValueError, match=r"line 2 of 3 is not JSON .* the log is damaged"):
        read_jsonl(log)
    with pytest.raises(ValueError, match="line 2 of 3"):
        read_jsonl(log, repair=True)
    assert '"cand\n' in log.read_text()  # nothing rewritten


def test_every_reader_of_a_step_log_follows_the_policy(tmp_path):
    """The report and the objective plot read a log with a cut last line (warning), the resuming optimizer
    repairs it and writes the same log as before; a cut line elsewhere stops all three."""
    opt, _ = _finished_run(tmp_path)
    log = RunFiles(opt.run_dir).steps("meta0_restart0")
    whole = log.read_text()
    lines = whole.splitlines(keepends=True)
    log.write_text("".join(lines[:-1]) + lines[-1][:25])  # killed while writing its last step
    with pytest.warns(UserWarning, match="last line is cut"):
        assert "Objective, TPR and TNR per step" in build_report(opt.run_dir).read_text()
    with pytest.warns(UserWarning, match="last line is cut"):
        objective_figure(opt.run_dir)  # raised JSONDecodeError before
    RunFiles(opt.run_dir).best.unlink()
    opt.meta_critics[0].count = 2  # the list double proposes step 3's candidate again
    with pytest.warns(UserWarning, match="dropped from the log"):
        opt.run()  # resumes the last step

    def strip(text):
        return [{k: v for k, v in json.loads(x).items() if k != "seconds"} for x in text.splitlines()]

    assert strip(log.read_text()) == strip(whole)
    log.write_text(lines[0] + lines[1][:25] + "\n" + "".join(lines[2:]))  # damaged in the middle
    with pytest.raises(ReportError, match="is not JSON"):
        build_report(opt.run_dir)
    with pytest.raises(ValueError, match="is not JSON"):
        objective_figure(opt.run_dir)
    with pytest.raises(ValueError, match="is not JSON"):
        opt.run()
