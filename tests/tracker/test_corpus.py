"""The video corpus reader: decode once into the frame cache keyed by the video's hash, OTB-style folders out,
frame counts checked against the ground truth, held-back videos left out, and the training/eval readers on top."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.corpus import CACHE_ENV, DONE_MARKER, cached_corpus, cached_sequence, is_corpus, list_corpus
from tracker.eval.datasets import load_dataset
from tracker.train.data import read_corpus_tracks
from tracker.types import DatasetError


def write_video(folder: Path, n: int, boxes: list[str] | None = None, size=(96, 64)) -> Path:
    folder.mkdir(parents=True)
    w, h = size
    out = cv2.VideoWriter(str(folder / "video.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10, (w, h))
    assert out.isOpened()
    for i in range(n):
        frame = np.full((h, w, 3), 40, np.uint8)
        cv2.rectangle(frame, (10 + 2 * i, 20), (30 + 2 * i, 40), (255, 255, 255), -1)
        out.write(frame)
    out.release()
    lines = boxes if boxes is not None else [f"{10 + 2 * i},20,20,20" for i in range(n)]
    (folder / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n")
    return folder


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    root = tmp_path / "cache"
    monkeypatch.setenv(CACHE_ENV, str(root))
    return root


def test_a_video_is_decoded_once_into_an_otb_folder(tmp_path, cache):
    write_video(tmp_path / "corpus" / "vidA", 6)
    (video,) = list_corpus(tmp_path / "corpus")
    seq = cached_sequence(video)
    assert seq.name == "vidA" and seq.is_relative_to(cache)
    assert (seq / DONE_MARKER).is_file()
    assert len(sorted((seq / "img").glob("*.jpg"))) == 6
    stamp = (seq / "img" / "000001.jpg").stat().st_mtime_ns
    assert cached_sequence(video) == seq  # the second call decodes nothing
    assert (seq / "img" / "000001.jpg").stat().st_mtime_ns == stamp


def test_a_changed_video_gets_a_new_cache_entry(tmp_path, cache):
    folder = write_video(tmp_path / "corpus" / "vidA", 5)
    first = cached_sequence(list_corpus(folder.parent)[0])
    (folder / "video.mp4").unlink()
    (folder / "groundtruth_rect.txt").unlink()
    folder.rmdir()
    write_video(folder, 7)
    second = cached_sequence(list_corpus(folder.parent)[0])
    assert second != first and len(list((second / "img").glob("*.jpg"))) == 7


def test_frame_count_must_match_the_ground_truth(tmp_path, cache):
    write_video(tmp_path / "corpus" / "short", 4, boxes=["1,1,5,5"] * 6)
    with pytest.raises(DatasetError, match=r"decoded 4 frames but .*groundtruth_rect.txt has 6 boxes"):
        cached_corpus(tmp_path / "corpus")
    # an interrupted or failed decode leaves nothing that looks finished
    assert not list(cache.rglob(DONE_MARKER))


def test_missing_ground_truth_and_empty_folders_are_named(tmp_path, cache):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no corpus videos"):
        list_corpus(tmp_path / "empty")
    write_video(tmp_path / "c" / "v", 3)
    (tmp_path / "c" / "v" / "groundtruth_rect.txt").unlink()
    with pytest.raises(DatasetError, match="video.mp4 without groundtruth_rect.txt"):
        list_corpus(tmp_path / "c")
    with pytest.raises(DatasetError, match="corpus folder not found"):
        list_corpus(tmp_path / "nowhere")


def test_training_tracks_leave_out_the_held_back_videos(tmp_path, cache):
    for name in ("a", "b", "c"):
        write_video(tmp_path / "corpus" / name, 4, boxes=["10,20,20,20", "NaN,NaN,NaN,NaN", "14,20,20,20",
                                                          "16,20,20,20"])
    tracks = read_corpus_tracks(tmp_path / "corpus", ("b",))
    assert [t.name for t in tracks] == ["a", "c"]
    assert [len(t.frames) for t in tracks] == [3, 3]  # the absent-target frame is dropped, the rest aligned
    assert tracks[0].frames[1].path.name == "000003.jpg" and tracks[0].frames[1].box_xywh == (14, 20, 20, 20)
    with pytest.raises(DatasetError, match=r"\['zz'\] are not videos of the corpus; allowed: \['a', 'b', 'c'\]"):
        read_corpus_tracks(tmp_path / "corpus", ("zz",))


def test_evaluation_reader_detects_a_corpus(tmp_path, cache):
    write_video(tmp_path / "corpus" / "v1", 5)
    assert is_corpus(tmp_path / "corpus") and not is_corpus(tmp_path)
    (seq,) = load_dataset(tmp_path / "corpus")
    assert seq.name == "v1" and len(seq) == 5 and seq.gt.shape == (5, 4)


@pytest.mark.shared
def test_a_shared_corpus_video_decodes_to_its_ground_truth_length(shared, cache):
    root = shared("data/corpus")
    (seq,) = cached_corpus(root, ["OTB100_Crossing"])
    n_gt = len([ln for ln in (seq / "groundtruth_rect.txt").read_text().splitlines() if ln.strip()])
    assert len(list((seq / "img").glob("*.jpg"))) == n_gt == 120
    assert cv2.imread(str(seq / "img" / "000001.jpg")).shape == (240, 360, 3)
