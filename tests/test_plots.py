"""The run plots name their split, demo and threshold, and a short run gets readable step ticks."""
from __future__ import annotations

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import PrefixClipDataset
from torchrl_d2r.optim import Demo2RewardOptimizer, OptimizerSettings
from torchrl_d2r.optim.plots import (
    confusion_figure,
    demo_decisions_figure,
    objective_figure,
    write_run_plots,
)
from torchrl_d2r.testing import KeywordThresholdCritic, ListMetaCritic, progress_demos


def _run(tmp_path, steps):
    critic = VLMSuccessDetector(KeywordThresholdCritic(), image_size=8, threshold=0.4)
    d_sub = PrefixClipDataset(progress_demos(4), camera="cam", num_demos=3, num_test=1)
    opt = Demo2RewardOptimizer(critic, [ListMetaCritic(["Say 1 only if the lid is closed.", "x"])], d_sub,
                               "Evaluate the robot.", tmp_path / f"run{steps}", progress=False,
                               settings=OptimizerSettings(steps=steps, restarts=1))
    return opt, opt.run()


def _tick_labels(ax):
    ax.figure.canvas.draw()
    return [t.get_text() for t in ax.get_xticklabels() if t.get_text()]


def test_a_short_run_has_integer_step_ticks_and_a_long_one_a_log_axis(tmp_path):
    opt, _ = _run(tmp_path, 3)
    fig = objective_figure(opt.run_dir, lam=0.01)
    ax = fig.axes[0]
    assert ax.get_xscale() == "linear" and "optimization split" in ax.get_title()
    labels = _tick_labels(ax)
    assert labels and all(x.lstrip("−-").isdigit() for x in labels) and "1" in labels  # 0 1 2 3, not 10^0
    assert "0.01·TPR" in ax.get_ylabel()
    opt, _ = _run(tmp_path, 25)
    ax = objective_figure(opt.run_dir).axes[0]
    assert ax.get_xscale() == "symlog"
    assert "10" in _tick_labels(ax)  # plain numbers on the log axis


def test_plots_name_the_split_the_demo_and_the_threshold(tmp_path):
    opt, result = _run(tmp_path, 2)
    fig = confusion_figure(result.initial["confusion"], result.confusion, split="optimize", threshold=0.4)
    assert fig._suptitle.get_text() == 'optimization split: 60 clips, decision P("1") > 0.4'
    fig = confusion_figure(result.initial["test_confusion"], result.test_confusion, split="test", threshold=0.4)
    assert fig._suptitle.get_text().startswith("held-out test split: 20 clips")
    fig = demo_decisions_figure([0, 0, 1], [0.1, 0.5, 0.9], [0.1, 0.2, 0.9], 0.4, demo=7, split="optimize")
    title = fig._suptitle.get_text()
    assert "demo episode 7" in title and "optimization split" in title and "> 0.4" in title
    assert any(line.get_label() == "threshold 0.4" for line in fig.axes[1].get_lines())
    paths = write_run_plots(opt, result)
    assert [p.name for p in paths] == ["objective.png", "confusion.png", "confusion_test.png", "demo_decisions.png"]
    assert all(p.stat().st_size > 5000 for p in paths)
