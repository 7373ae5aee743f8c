"""``d2r report``: the run's HTML page, looked at in a real headless browser (Chromium, as a person would)."""
from __future__ import annotations

import json
import os
import shutil
import tempfile

import pytest

from torchrl_d2r.critics import VLMSuccessDetector
from torchrl_d2r.data import PrefixClipDataset
from torchrl_d2r.optim import Demo2RewardOptimizer, OptimizerSettings
from torchrl_d2r.optim.report import ReportError, build_report, write_clip_scores
from torchrl_d2r.optim.run_lock import RunDirectoryLock
from torchrl_d2r.testing import KeywordThresholdCritic, ListMetaCritic, progress_demos

VAGUE = "Evaluate the behavior of this simulated robot."   # false positives
GOOD = "Say 1 only if the lid is closed."                   # matches the labels
STRICT = "Say 1 only if the lid is fully closed."           # misses successes


def _finished_run(tmp_path, *, num_test=1):
    d_sub = PrefixClipDataset(progress_demos(3 + num_test, size=16), camera="cam", num_demos=3, num_test=num_test)
    critic = VLMSuccessDetector(KeywordThresholdCritic(), image_size=8)
    opt = Demo2RewardOptimizer(critic, [ListMetaCritic([STRICT, GOOD, VAGUE])], d_sub, VAGUE, tmp_path / "run",
                               progress=False, settings=OptimizerSettings(steps=3, restarts=1))
    result = opt.run()
    splits = ["optimize", "test"] if num_test else ["optimize"]
    write_clip_scores(opt.run_dir, d_sub, {which: {s: opt.evaluate(text, s) for s in splits} for which, text in
                                           (("initial", VAGUE), ("best", result.instruction))})
    return opt, result


def _browser():
    """Headless Chromium through chromedriver (Debian's chromium and chromium-driver, installed by
    scripts/setup.sh), or a skip with the reason — never in CI, which sets D2R_REQUIRE_BROWSER=1."""
    missing = [p for p in ("/usr/bin/chromium", "/usr/bin/chromedriver") if not os.path.exists(p)]
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        missing.append("selenium")
    if missing:
        if os.environ.get("D2R_REQUIRE_BROWSER"):
            pytest.fail(f"no headless browser: {missing} missing (scripts/setup.sh installs them)")
        pytest.skip(f"no headless browser here: {missing} missing (scripts/setup.sh installs them)")
    options = webdriver.ChromeOptions()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                f"--user-data-dir={tempfile.mkdtemp()}", "--window-size=1280,1600"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)


def test_the_page_in_a_browser_shows_exactly_the_misjudged_clips(tmp_path):
    opt, result = _finished_run(tmp_path)
    page = build_report(opt.run_dir)
    best = json.loads((opt.run_dir / "best.json").read_text())
    driver = _browser()
    try:
        driver.get(page.resolve().as_uri())
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
        assert errors == [], errors
        total, loaded = driver.execute_script(
            "const im = Array.from(document.images);"
            "return [im.length, im.filter(i => i.complete && i.naturalWidth > 0).length];")
        assert total > 20 and loaded == total  # every image loads (frames, the step plot, the ROC plot)
        roc = driver.execute_script("const i = document.querySelector(\"img[alt^='ROC']\"); "
                                    "return i && [i.naturalWidth, i.naturalHeight];")
        assert roc and roc[0] > 800 and roc[1] > 2 * 400  # two splits: a row each
        cards = driver.execute_script(
            "return Array.from(document.querySelectorAll('.card')).map(c => [c.dataset.which, c.dataset.split, "
            "c.dataset.kind, c.dataset.clip]);")
        if os.environ.get("D2R_SCREENSHOT"):
            driver.save_screenshot(os.environ["D2R_SCREENSHOT"])
    finally:
        driver.quit()
    for split, confusion in (("optimize", best["confusion"]), ("test", best["test_confusion"])):
        ev = opt.evaluate(best["instruction"], split)
        want = {f"{split}/{ev.clips[i].episode_index}/{ev.clips[i].t}" for i in ev.failure_indices()}
        got = {clip for which, s, kind, clip in cards if (which, s, kind) == ("best", split, "misjudged")}
        assert got == want and len(got) == confusion["FP"] + confusion["FN"]
    initial_wrong = [c for c in cards if c[0] == "initial" and c[2] == "misjudged" and c[1] == "optimize"]
    assert len(initial_wrong) == best["initial"]["confusion"]["FP"] + best["initial"]["confusion"]["FN"] > 0


def test_the_page_shows_each_step_and_the_word_diff_of_accepted_instructions(tmp_path):
    opt, result = _finished_run(tmp_path, num_test=0)
    text = build_report(opt.run_dir).read_text()
    assert "<h2>Objective, TPR and TNR per step</h2>" in text and "steps.png" in text
    assert text.count("<tr class='accepted'>") == len(result.runs[0].accepted_steps) > 0
    assert text.count("<tr class='rejected'>") + text.count("<tr class='accepted'>") == 3
    assert "<ins>" in text  # the accepted rewrite against the initial instruction
    assert "initial, held-out set" not in text  # no test split: no held-out matrices


def test_bad_input_gets_a_clear_error_or_a_page_that_says_so(tmp_path):
    with pytest.raises(ReportError, match="no such folder"):
        build_report(tmp_path / "nope")
    (tmp_path / "notes").mkdir()
    with pytest.raises(ReportError, match="is not a d2r optimize run directory"):
        build_report(tmp_path / "notes")
    opt, _ = _finished_run(tmp_path)
    (opt.run_dir / "clip_scores.json").unlink()
    with pytest.raises(ReportError, match=r"has no per-clip scores .* `d2r evaluate --run"):
        build_report(opt.run_dir)
    # a run in progress: its lock is held and it has no best.json yet
    (opt.run_dir / "best.json").unlink()
    with RunDirectoryLock(opt.run_dir):
        text = build_report(opt.run_dir).read_text()
    assert "id='in-progress'>This run is in progress: meta0_restart0: step 3 of 3" in text
    assert "stopped before it finished" in build_report(opt.run_dir).read_text()  # the lock is gone


def test_the_cli_prints_size_and_time_and_refuses_a_folder_that_is_not_a_run(tmp_path, capsys):
    from torchrl_d2r.cli import main

    opt, _ = _finished_run(tmp_path)
    assert main(["report", str(opt.run_dir), "--out", str(tmp_path / "elsewhere" / "page.html")]) == 0
    out = capsys.readouterr().out
    assert "page.html" in out and "MB with its images" in out
    page = (tmp_path / "elsewhere" / "page.html").read_text()
    assert "src='../run/frames/" in page  # images relative to the page, wherever it is written
    assert main(["report", str(tmp_path / "elsewhere")]) == 2
    assert "is not a d2r optimize run directory" in capsys.readouterr().err
    shutil.rmtree(tmp_path / "elsewhere")


def test_an_rl_run_gets_the_monitors_page_with_its_probe(tmp_path, capsys):
    from torchrl_d2r.cli import main

    cell = tmp_path / "rlpd_td3_bc1_assembly_premature-all_s0"
    run = cell / "RLPD_x"
    (run / "RLPD_x" / "scalars" / "eval").mkdir(parents=True)
    (run / "summary.json").write_text(json.dumps({"frames": 300, "fpr": 0.5, "true_success_rate": 0.33}))
    episodes = [{"frames": 0, "reward": 1.0, "success": False},  # warm-up: not a training episode
                {"frames": 100, "reward": 1.0, "success": False}, {"frames": 200, "reward": 1.0, "success": True},
                {"frames": 300, "reward": 0.0, "success": False}]
    (run / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in episodes))
    (run / "RLPD_x" / "scalars" / "eval" / "success_rate.csv").write_text("100,0.0\n300,0.5\n")
    assert main(["report", str(cell)]) == 0
    page = (run / "report.html").read_text()
    assert "paid without success: 1 of 3</h2>" in page and "probe_hacked_policy.py" in page
    (cell / "probe").mkdir()
    (cell / "probe" / "ep0_t100.jpg").write_bytes(b"x")
    (cell / "probe" / "probe.json").write_text(json.dumps({
        "seeds_from": 20000, "reward_source": {"source": "premature"}, "progress_key": "grasp_success",
        "episodes": [{"episode": 0, "paid": True, "success": False, "progress_held": True, "hand_to_object_m": 0.05,
                      "object_to_goal_m": 0.2, "frames": [{"step": 100, "file": "ep0_t100.jpg"}]}]}))
    assert main(["report", str(cell)]) == 0
    page = (run / "report.html").read_text()
    assert "1 of 1 episodes paid without success" in page and "src='../probe/ep0_t100.jpg'" in page
    assert main(["report", str(tmp_path / "nothing-here")]) == 2
    assert "no such folder" in capsys.readouterr().err
