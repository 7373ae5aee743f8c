"""Damaged or missing inputs give one clear error naming the file and what is wrong, never a traceback."""
from __future__ import annotations

import shutil

import pytest

from torchrl_d2r.cli import main
from torchrl_d2r.data import read_demo_episodes
from torchrl_d2r.data.lerobot_io import check_lerobot_files


def _evaluate(capsys, demos) -> str:
    rc = main(["evaluate", "--demos", str(demos), "--critic", "not-used", "--instruction", "generic",
               "--num-demos", "1", "--num-test", "0"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    return err


@pytest.fixture
def copy_of(demo_dataset, tmp_path):
    def make(name: str = "copy"):
        return shutil.copytree(demo_dataset, tmp_path / name)

    return make


def _truncate(path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def test_a_truncated_data_parquet_is_named(copy_of, capsys):
    ds = copy_of()
    (part,) = sorted((ds / "data").rglob("*.parquet"))
    _truncate(part)
    err = _evaluate(capsys, ds)
    assert f"{part}: not a readable parquet file" in err and "truncated" in err


def test_a_truncated_episodes_table_is_named(copy_of, capsys):
    ds = copy_of()
    (part,) = sorted((ds / "meta" / "episodes").rglob("*.parquet"))
    _truncate(part, 0.3)
    assert f"{part}: not a readable parquet file" in _evaluate(capsys, ds)


def test_a_corrupt_info_json_is_named(copy_of, capsys):
    ds = copy_of()
    (ds / "meta" / "info.json").write_text('{"codebase_version": "v3.0", "fps":')
    assert f"{ds / 'meta' / 'info.json'}: not valid JSON" in _evaluate(capsys, ds)
    (ds / "meta" / "info.json").write_text('{"fps": 30}')
    assert "not LeRobot metadata (no 'features', 'total_episodes')" in _evaluate(capsys, ds)


def test_a_corrupt_sidecar_is_named(copy_of, capsys):
    ds = copy_of()
    (ds / "meta" / "d2r.json").write_text('{"task": ')
    assert f"{ds / 'meta' / 'd2r.json'}: not valid JSON" in _evaluate(capsys, ds)


def test_a_damaged_video_is_named_when_decoded(copy_of):
    ds = copy_of()
    video = ds / "videos" / "observation.images.corner2" / "chunk-000" / "file-000.mp4"
    _truncate(video, 0.1)
    check_lerobot_files(ds)  # the tables are fine; the video's damage shows when its frames are decoded
    with pytest.raises(ValueError, match=r"could not decode frame \d+ of episode 0") as err:
        read_demo_episodes(ds, cameras=["corner2"], episodes=[0], progress=False)
    assert str(err.value).startswith(f"{video}: ") and "damaged or truncated" in str(err.value)


def test_a_missing_video_folder_is_named(copy_of, capsys):
    ds = copy_of()
    shutil.rmtree(ds / "videos")
    assert "has no files under" in _evaluate(capsys, ds)


def test_a_missing_or_empty_demos_folder_says_so_not_pass_camera(tmp_path, capsys):
    err = _evaluate(capsys, tmp_path / "nope")
    assert f"--demos {tmp_path / 'nope'}: the folder does not exist" in err and "--camera" not in err
    (tmp_path / "empty").mkdir()
    err = _evaluate(capsys, tmp_path / "empty")
    assert f"--demos {tmp_path / 'empty'} is empty" in err and "d2r.json" not in err
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    err = _evaluate(capsys, tmp_path / "other")
    assert "holds no LeRobot dataset (no meta/info.json)" in err and "d2r.json" not in err


def test_a_hub_id_while_offline_is_a_clear_error(capsys, monkeypatch):
    from huggingface_hub import constants

    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    err = _evaluate(capsys, "someuser/some-demos")
    assert "someuser/some-demos: not a local folder" in err and "offline" in err and "hf download" in err


def test_convert_robomimic_refuses_a_file_that_is_not_hdf5(tmp_path, capsys):
    bad = tmp_path / "low_dim_v15.hdf5"
    bad.write_text("this is not HDF5\n")
    rc = main(["convert-robomimic", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2 and f"{bad}: not an HDF5 file" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()
    rc = main(["convert-robomimic", str(tmp_path / "missing.hdf5"), "--out", str(tmp_path / "out")])
    assert rc == 2 and "missing.hdf5: no such file" in capsys.readouterr().err


def test_an_empty_demos_path_is_refused_not_read_as_the_current_directory():
    from torchrl_d2r.data.lerobot_io import check_demos_source

    with pytest.raises(ValueError, match="`demos` is empty"):
        check_demos_source("")
