"""Dataset-layout readers on small fake layouts: OTB folder, UAV123@10fps (configSeqs), DTB70, UAVTrack112."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from tracker.eval.datasets import (
    DatasetError,
    detect_format,
    load_dataset,
    parse_config_seqs,
    read_groundtruth,
)

IMG = np.zeros((8, 8, 3), np.uint8)


def _frames(folder: Path, n: int, digits: int = 6) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(1, n + 1):
        cv2.imwrite(str(folder / f"{i:0{digits}d}.jpg"), IMG)


def _gt(path: Path, n: int, start: int = 0) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{start + i},2,3,4\n" for i in range(n)))


def test_read_groundtruth_accepts_separators_and_nan(tmp_path):
    p = tmp_path / "gt.txt"
    p.write_text("1,2,3,4\n5\t6\t7\t8\nNaN,NaN,NaN,NaN\n\n")
    gt = read_groundtruth(p)
    assert gt.shape == (3, 4) and np.isnan(gt[2]).all() and gt[1, 3] == 8


def test_bad_groundtruth_line_names_file_and_line(tmp_path):
    p = tmp_path / "gt.txt"
    p.write_text("1,2,3,4\n1,2,3\n")
    with pytest.raises(DatasetError, match=r"gt\.txt:2: expected 4 values"):
        read_groundtruth(p)


def test_otb_folder(tmp_path):
    _frames(tmp_path / "a" / "img", 3, 4)
    _gt(tmp_path / "a" / "groundtruth_rect.txt", 3)
    _frames(tmp_path / "b" / "img", 2, 4)
    _gt(tmp_path / "b" / "groundtruth_rect.txt", 2)
    (tmp_path / "b" / "attributes_dtb70.txt").write_text("1,0,0,0,0,0,0,0,0,0,1\n")
    assert detect_format(tmp_path) == "otb"
    seqs = load_dataset(tmp_path)
    assert [s.name for s in seqs] == ["a", "b"]
    assert len(seqs[0]) == 3 and seqs[0].frames[0].name == "0001.jpg"
    assert seqs[1].attributes == ("SV", "MB")


def test_otb_frame_count_mismatch_names_gt_file(tmp_path):
    _frames(tmp_path / "a" / "img", 3)
    _gt(tmp_path / "a" / "groundtruth_rect.txt", 4)
    with pytest.raises(DatasetError, match="groundtruth_rect.txt: 4 ground-truth lines but 3 frames"):
        load_dataset(tmp_path, "otb")


def test_dtb70_with_attribute_folder(tmp_path):
    _frames(tmp_path / "Gull2" / "img", 2, 5)
    _gt(tmp_path / "Gull2" / "groundtruth_rect.txt", 2)
    (tmp_path / "att").mkdir()
    (tmp_path / "att" / "Gull2.txt").write_text("0,0,1,0,0,0,0,0,0,1,0")
    seqs = load_dataset(tmp_path, "dtb70")
    assert seqs[0].attributes == ("OCC", "SOA")


def test_dtb70_bad_attribute_file(tmp_path):
    _frames(tmp_path / "Gull2" / "img", 2, 5)
    _gt(tmp_path / "Gull2" / "groundtruth_rect.txt", 2)
    (tmp_path / "Gull2" / "attributes.txt").write_text("0,1\n")
    with pytest.raises(DatasetError, match=r"attributes\.txt:1: expected 11 attribute flags"):
        load_dataset(tmp_path, "dtb70")


CONFIG = """function seqs=configSeqs
seqUAV123_10fps = {struct('name','boat1','path','D:\\data_seq\\UAV123_10fps\\boat1\\','startFrame',1,'endFrame',4,'nz',6,'ext','jpg','init_rect',[0,0,0,0]),...
    struct('name','person12_1','path','D:\\data_seq\\UAV123_10fps\\person12\\','startFrame',1,'endFrame',3,'nz',6,'ext','jpg','init_rect',[0,0,0,0]),...
    struct('name','person12_2','path','D:\\data_seq\\UAV123_10fps\\person12\\','startFrame',3,'endFrame',6,'nz',6,'ext','jpg','init_rect',[0,0,0,0]),...
    };
"""


def _uav123(root: Path, with_config: bool = True) -> None:
    _frames(root / "data_seq" / "UAV123_10fps" / "boat1", 4)
    _frames(root / "data_seq" / "UAV123_10fps" / "person12", 6)
    anno = root / "anno" / "UAV123_10fps"
    _gt(anno / "boat1.txt", 4)
    _gt(anno / "person12_1.txt", 3, start=100)
    _gt(anno / "person12_2.txt", 4, start=200)
    (anno / "att").mkdir(parents=True)
    (anno / "att" / "person12_2.txt").write_text("1,0,0,0,1,0,0,0,0,0,0,1\n")
    if with_config:
        (root / "configSeqs.m").write_text(CONFIG)


def test_parse_config_seqs(tmp_path):
    (tmp_path / "configSeqs.m").write_text(CONFIG)
    cfg = parse_config_seqs(tmp_path / "configSeqs.m")
    assert cfg["person12_2"].video == "person12"
    assert (cfg["person12_2"].start_frame, cfg["person12_2"].end_frame) == (3, 6)


def test_uav123_subsequences_share_one_folder(tmp_path):
    _uav123(tmp_path)
    assert detect_format(tmp_path) == "uav123"
    seqs = {s.name: s for s in load_dataset(tmp_path)}
    assert set(seqs) == {"boat1", "person12_1", "person12_2"}
    p1, p2 = seqs["person12_1"], seqs["person12_2"]
    assert [f.name for f in p1.frames] == ["000001.jpg", "000002.jpg", "000003.jpg"]
    # person12_2 starts on frame 3, the frame shared with person12_1
    assert [f.name for f in p2.frames] == ["000003.jpg", "000004.jpg", "000005.jpg", "000006.jpg"]
    assert p1.frames[0].parent == p2.frames[0].parent
    assert p2.init_box == (200.0, 2.0, 3.0, 4.0)
    assert p2.attributes == ("SV", "FOC", "SOB")


def test_uav123_without_config_reads_own_folders_and_names_missing_config(tmp_path):
    _uav123(tmp_path, with_config=False)
    with pytest.raises(DatasetError, match=r"configSeqs\.m is missing"):
        load_dataset(tmp_path, "uav123")


def test_uav123_config_range_beyond_folder(tmp_path):
    _uav123(tmp_path)
    (tmp_path / "configSeqs.m").write_text(CONFIG.replace("'endFrame',6", "'endFrame',9"))
    with pytest.raises(DatasetError, match="needs frames 3..9"):
        load_dataset(tmp_path, "uav123")


def test_uav123_unparseable_config_line(tmp_path):
    _uav123(tmp_path)
    (tmp_path / "configSeqs.m").write_text("x = {struct('name','boat1','oops')}\n")
    with pytest.raises(DatasetError, match=r"configSeqs\.m:1: cannot parse"):
        load_dataset(tmp_path, "uav123")


def test_uavtrack112(tmp_path):
    _frames(tmp_path / "data_seq" / "air conditioning box1", 3, 5)
    _gt(tmp_path / "anno" / "air conditioning box1.txt", 3)
    _frames(tmp_path / "data_seq" / "car1", 2, 5)
    _gt(tmp_path / "anno" / "car1.txt", 2)
    assert detect_format(tmp_path) == "uavtrack112"
    seqs = load_dataset(tmp_path)
    assert [s.name for s in seqs] == ["air conditioning box1", "car1"]
    assert len(seqs[0]) == 3


def test_uavtrack112_missing_annotation_names_file(tmp_path):
    _frames(tmp_path / "data_seq" / "car1", 2, 5)
    (tmp_path / "anno").mkdir()
    with pytest.raises(DatasetError, match=r"ground-truth file missing: .*car1\.txt"):
        load_dataset(tmp_path, "uavtrack112")


def test_unknown_layout_and_format(tmp_path):
    (tmp_path / "junk").mkdir()
    with pytest.raises(DatasetError, match="unrecognised dataset layout"):
        load_dataset(tmp_path)
    with pytest.raises(DatasetError, match="unknown dataset format"):
        load_dataset(tmp_path, "vot")
    with pytest.raises(DatasetError, match="dataset folder not found"):
        load_dataset(tmp_path / "nope")


@pytest.mark.shared
def test_shared_sequences_read_as_otb(shared):
    seqs = {s.name: s for s in load_dataset(shared("data/sequences"))}
    assert len(seqs["uav123_10fps_boat1"]) == 301
    assert len(seqs["uav123_10fps_person12_1"]) == 201
    assert seqs["dtb70_MountainBike6"].attributes == ("DEF", "IPR", "MB")
