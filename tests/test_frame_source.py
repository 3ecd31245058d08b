import cv2
import numpy as np
import pytest

from lipcap.errors import DatasetError
from lipcap.host.frame_source import count_frames, iter_frames


def _write_video(path, n, size=(64, 48)):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 15.0, size)
    assert w.isOpened()
    for k in range(n):
        w.write(np.full((size[1], size[0], 3), (7 * k) % 256, np.uint8))
    w.release()


def test_folder_sorted_and_bad_frame_reported(tmp_path):
    for name in ("b.png", "a.png", "c.png"):
        cv2.imwrite(str(tmp_path / name), np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "b.png").write_bytes(b"broken")
    (tmp_path / "notes.txt").write_text("ignored")
    frames = list(iter_frames(tmp_path))
    assert [f.name for f in frames] == ["a.png", "b.png", "c.png"]
    assert frames[1].image is None and "b.png" in frames[1].error
    assert frames[2].image.shape == (8, 8, 3)


def test_video_frames(tmp_path):
    p = tmp_path / "v.avi"
    _write_video(p, 5)
    frames = list(iter_frames(p))
    assert len(frames) == 5 and all(f.image is not None for f in frames)
    assert count_frames(p) == 5


def test_truncated_video_reports_the_end(tmp_path):
    p = tmp_path / "v.avi"
    _write_video(p, 30)
    data = p.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])
    frames = list(iter_frames(cut))
    good = [f for f in frames if f.image is not None]
    assert 0 < len(good) < 30
    # The header still announces 30 frames: the loss is reported after the good ones.
    assert frames[-1].image is None and "truncated" in frames[-1].error
    assert all(f.image is not None for f in frames[:-1])


def test_missing_and_unreadable_sources(tmp_path):
    with pytest.raises(DatasetError, match="no such file"):
        list(iter_frames(tmp_path / "nope.mp4"))
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(DatasetError, match="not a folder of images nor a video"):
        list(iter_frames(bad))
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no image files"):
        list(iter_frames(tmp_path / "empty"))
