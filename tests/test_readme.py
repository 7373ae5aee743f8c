"""The README a newcomer reads: short, its links resolve, its Python example runs as written, and each of its shell
commands is run by CI (.ci/run) or here."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
CI = (ROOT / ".ci" / "run").read_text()

#: each shell command of the README -> the line of .ci/run that runs it (or what it installs)
CI_RUNS = {
    "pip install .": "bash scripts/wheel_smoke.sh",  # the core wheel into a clean venv
    'pip install ".[metaworld]"': "bash scripts/test_bounds.sh highest",  # the wheel with its extras
    "bash scripts/main.sh": "bash scripts/main.sh",
    "bash scripts/test.sh": "bash scripts/test.sh",
}


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def test_the_readme_is_short_and_its_links_resolve():
    assert len(README.splitlines()) <= 120
    for target in re.findall(r"\]\(([^)]+)\)", README):
        if target.startswith("http"):
            continue
        path, _, anchor = target.partition("#")
        assert (ROOT / path).exists(), target
        if anchor:
            headings = [re.sub(r"[^a-z0-9 -]", "", h.lower()).replace(" ", "-")
                        for h in re.findall(r"^#+ (.*)$", (ROOT / path).read_text(), flags=re.M)]
            assert anchor in headings, (target, headings)


def test_every_shell_command_of_the_readme_is_run_by_ci():
    commands = [line.split("#")[0].strip() for block in _blocks("bash") for line in block.splitlines()]
    commands = [c for c in commands if c]
    assert commands and set(commands) <= set(CI_RUNS), set(commands) - set(CI_RUNS)
    for command in commands:
        assert CI_RUNS[command] in CI, f"{command!r}: .ci/run does not run {CI_RUNS[command]!r}"


@pytest.mark.slow
def test_the_python_example_runs_as_written(tmp_path, tiny_vlm_path):
    """The README's example, verbatim, with D2R_CRITIC naming the tiny model (`d2r tiny-vlm`, random weights)."""
    (example,) = _blocks("python")
    env = {**os.environ, "D2R_CRITIC": str(tiny_vlm_path), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", example], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    lines = [line for line in out.stdout.splitlines() if line.startswith("tensor(")]
    assert len(lines) == 1 and lines[0].count("tensor(") == 2, out.stdout  # one batch: the VLM's rewards, GT
