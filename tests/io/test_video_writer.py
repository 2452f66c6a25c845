"""io/video_writer.py: atomic MP4 writing and its errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dlnet_cli.errors import DlnetError
from dlnet_cli.io.video_writer import VideoWriter


def test_video_writer_is_atomic(tmp_path: Path) -> None:
    import cv2

    path = tmp_path / "v.mp4"
    with VideoWriter(path, fps=10) as vw:
        for i in range(6):
            vw.write(np.full((48, 64, 3), i * 40, np.uint8))
            assert not path.exists()  # appears only on close
    cap = cv2.VideoCapture(str(path))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    assert (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))) == (64, 48)
    cap.release()
    with pytest.raises(RuntimeError), VideoWriter(tmp_path / "w.mp4", fps=10, size=(64, 48)) as vw:
        vw.write(np.zeros((48, 64, 3), np.uint8))
        raise RuntimeError("interrupted")
    with pytest.raises(ValueError), VideoWriter(tmp_path / "w.mp4", fps=10, size=(64, 48)) as vw:
        vw.write(np.zeros((40, 64, 3), np.uint8))  # wrong size
    with pytest.raises(DlnetError, match="no frames"), VideoWriter(tmp_path / "w.mp4", fps=10):
        pass
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.mp4"]


def test_video_writer_that_cannot_open_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(DlnetError, match="cannot open a video writer"):
        VideoWriter(tmp_path / "v.no_such_container", fps=10, size=(64, 48))
    assert sorted(p.name for p in tmp_path.iterdir()) == []
