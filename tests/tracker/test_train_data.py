"""Dataset readers (crop511 json, GOT-10k raw, OTB folders), bad input, corrupt images, the pair dataset."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.train.data import (
    DatasetError,
    PairDataset,
    TrackSource,
    read_crop511,
    read_got10k_raw,
    read_otb_folder,
)


def _img(path: Path, w: int = 96, h: int = 72) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.random.default_rng(len(str(path))).integers(0, 255, (h, w, 3), dtype=np.uint8)
    cv2.imwrite(str(path), img)


def make_otb(root: Path, name: str = "seq1", n: int = 6, gt_lines: list[str] | None = None) -> Path:
    seq = root / name
    for i in range(n):
        _img(seq / "img" / f"{i + 1:06d}.jpg")
    lines = gt_lines if gt_lines is not None else [f"{10 + i},{12},{20},{16}" for i in range(n)]
    (seq / "groundtruth_rect.txt").write_text("\n".join(lines) + "\n")
    return seq


def test_otb_reader_reads_boxes_and_skips_nan(tmp_path):
    make_otb(tmp_path, gt_lines=["10,12,20,16", "11\t12\t20\t16", "NaN,NaN,NaN,NaN", "12 12 20 16", "13,12,0,16",
                                 "14,12,20,16"])
    (track,) = read_otb_folder(tmp_path)
    assert [f.box_xywh for f in track.frames] == [(10, 12, 20, 16), (11, 12, 20, 16), (12, 12, 20, 16),
                                                  (14, 12, 20, 16)]
    assert track.frames[2].path.name == "000004.jpg"


def test_otb_bad_gt_line_names_file_and_line(tmp_path):
    seq = make_otb(tmp_path, gt_lines=["10,12,20,16", "11,12,20,16", "12,12,twenty,16"])
    with pytest.raises(DatasetError) as err:
        read_otb_folder(tmp_path)
    assert f"{seq / 'groundtruth_rect.txt'}:3" in str(err.value)
    make_otb(tmp_path, name="seq2", gt_lines=["10,12,20"])
    (tmp_path / "seq1" / "groundtruth_rect.txt").write_text("1,2,3,4\n")
    with pytest.raises(DatasetError, match=r"seq2/groundtruth_rect.txt:1: expected 4 numbers"):
        read_otb_folder(tmp_path)


def test_missing_and_empty_datasets(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        read_otb_folder(tmp_path / "nope")
    with pytest.raises(DatasetError, match="no OTB sequences"):
        read_otb_folder(tmp_path)
    make_otb(tmp_path, gt_lines=["1,1,2,2"] * 6)
    with pytest.raises(DatasetError, match="no usable frames"):
        TrackSource("tiny", read_otb_folder(tmp_path), 10, min_box_px=4.0)


def test_min_box_size_skips_small_frames(tmp_path):
    make_otb(tmp_path, gt_lines=["1,1,3,3", "1,1,20,20", "1,1,2,30", "1,1,10,10", "1,1,5,5", "1,1,9,4"])
    src = TrackSource("s", read_otb_folder(tmp_path), 10, min_box_px=5.0)
    assert [f.box_xywh[2] for f in src.tracks[0].frames] == [20, 10, 5]


def test_crop511_json_index(tmp_path):
    anno = {"vid_a": {"00": {"000000": [10, 20, 50, 40], "000001": [12, 20, 52, 40], "000002": [0, 0, 0, 5]},
                      "01": {"000001": [100, 100, 130, 160]}},
            "vid_b": {"00": {"000003": [5, 5, 25, 45]}}}
    (tmp_path / "train.json").write_text(json.dumps(anno))
    tracks = read_crop511(tmp_path / "crop511", tmp_path / "train.json") if (tmp_path / "crop511").mkdir() is None \
        else None
    assert [t.name for t in tracks] == ["vid_a/00", "vid_a/01", "vid_b/00"]
    a = tracks[0]
    assert len(a.frames) == 2  # the zero-width box is skipped
    assert a.frames[0].path == tmp_path / "crop511" / "vid_a" / "000000.00.x.jpg"
    x, y, w, h = a.frames[0].box_xywh
    # centred on the 511 crop at 255, scaled so the context (0.5) box is 127 px
    assert abs(x + w / 2 - 255) < 1e-9 and abs(y + h / 2 - 255) < 1e-9
    p = 0.5 * (40 + 20)
    assert abs(np.sqrt((w + 0.5 * (w + h)) * (h + 0.5 * (w + h))) - 127) < 1e-6
    assert abs(w / h - 2.0) < 1e-9 and p > 0


def test_crop511_bad_json(tmp_path):
    (tmp_path / "img").mkdir()
    (tmp_path / "bad.json").write_text('{"v": {"0": {"000000": [1, 2, 3]}}}')
    with pytest.raises(DatasetError, match="box must be"):
        read_crop511(tmp_path / "img", tmp_path / "bad.json")
    (tmp_path / "broken.json").write_text('{"v": \n oops')
    with pytest.raises(DatasetError, match="broken.json:2"):
        read_crop511(tmp_path / "img", tmp_path / "broken.json")
    with pytest.raises(DatasetError, match="not found"):
        read_crop511(tmp_path / "img", tmp_path / "missing.json")


def test_got10k_raw_layout(tmp_path):
    for name, absent in (("GOT-10k_Train_000001", [0, 1, 0]), ("GOT-10k_Train_000002", [0, 0, 0])):
        seq = tmp_path / name
        for i in range(3):
            _img(seq / f"{i + 1:08d}.jpg")
        (seq / "groundtruth.txt").write_text("\n".join(f"{i},{i},30,20" for i in range(3)) + "\n")
        (seq / "absence.label").write_text("\n".join(str(a) for a in absent) + "\n")
    (tmp_path / "list.txt").write_text("GOT-10k_Train_000001\nGOT-10k_Train_000002\n")
    tracks = read_got10k_raw(tmp_path)
    assert [len(t.frames) for t in tracks] == [2, 3]
    assert tracks[0].frames[1].path.name == "00000003.jpg" and tracks[0].frames[1].box_xywh == (2, 2, 30, 20)
    (tmp_path / "list.txt").write_text("GOT-10k_Train_000001\nGOT-10k_Train_000009\n")
    with pytest.raises(DatasetError, match="000009"):
        read_got10k_raw(tmp_path)


def test_pair_dataset_items_are_deterministic_and_well_formed(tmp_path):
    make_otb(tmp_path)
    src = TrackSource("s", read_otb_folder(tmp_path), 3, 4.0)
    ds = PairDataset([src], [1.0], 10, seed=1)
    a, b = ds[3], ds[3]
    assert a["template"].shape == (3, 127, 127) and a["search"].shape == (3, 287, 287)
    assert a["label_cls1"].shape == (11, 11) and a["label_loc"].shape == (4, 11, 11)
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    assert not np.array_equal(ds[4]["search"].numpy(), a["search"].numpy())
    ds.set_epoch(1)
    assert not np.array_equal(ds[3]["search"].numpy(), a["search"].numpy())


def test_corrupt_image_is_skipped_and_counted(tmp_path):
    seq = make_otb(tmp_path, n=6)
    for i in (2, 4, 5):
        (seq / "img" / f"{i:06d}.jpg").write_bytes(b"not a jpeg")
    ds = PairDataset([TrackSource("s", read_otb_folder(tmp_path), 5, 4.0)], [1.0], 40, seed=0)
    items = [ds[i] for i in range(40)]
    assert sum(int(it["n_corrupt"]) for it in items) > 0
    assert all(np.isfinite(it["search"].numpy()).all() for it in items)


def test_all_images_corrupt_raises(tmp_path):
    seq = make_otb(tmp_path, n=3)
    for p in (seq / "img").iterdir():
        p.write_bytes(b"")
    ds = PairDataset([TrackSource("s", read_otb_folder(tmp_path), 5, 4.0)], [1.0], 4, seed=0)
    with pytest.raises(DatasetError, match="corrupt"):
        ds[0]


@pytest.mark.shared
def test_shared_training_corpus_lists_its_videos(shared):
    from tracker.corpus import list_corpus

    videos = list_corpus(shared("data/corpus"))
    assert len(videos) == 44
    assert all(v.video.is_file() and v.groundtruth.is_file() for v in videos)
    # never the evaluation sequences
    assert not {"boat1", "person12_1", "MountainBike6"} & {v.name.split("_", 2)[-1] for v in videos}
