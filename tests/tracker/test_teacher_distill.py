"""NanoTrack v2 as the teacher: the torch model matches the ONNX pair on the same crops, its decode puts boxes
on the target, its grid lines up with SGDViT's, the distillation terms behave, and pseudo-label tracks pass
the forward-backward check only when the teacher really followed something."""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from tracker.baselines import SHIPPED_NANO_MODEL_DIR, NanoTracker
from tracker.model.nanotrack import NanoTrackV2, cell_offsets_px, decode, load_teacher
from tracker.train.distill import CELL_SHIFT, CROP_OFFSET_PX, Teacher, distill_loss
from tracker.train.labels import GRID_OFFSET_PX, GRID_STRIDE_PX, OUTPUT_SIZE
from tracker.train.pseudo import PseudoConfig, propose, read_pseudo_tracks, track_proposal
from tracker.types import DatasetError, TrackerError

PTH = "models/nanotrack_v2/nanotrackv2.pth"


def test_grids_line_up_cell_for_cell():
    teacher_px = CROP_OFFSET_PX + 255 // 2 + cell_offsets_px().numpy()
    student_px = GRID_OFFSET_PX + GRID_STRIDE_PX * np.arange(OUTPUT_SIZE)
    assert np.array_equal(teacher_px[CELL_SHIFT:CELL_SHIFT + OUTPUT_SIZE], student_px)


def test_decode_puts_points_and_distances_in_crop_pixels():
    cls = torch.zeros(1, 2, 16, 16)
    cls[0, 1, 8, 8] = 10.0
    loc = torch.full((1, 4, 16, 16), 10.0)
    p, boxes = decode(cls, loc)
    k = int(p[0].argmax())
    assert k == 8 * 16 + 8
    assert boxes[0, k].tolist() == [117.0, 117.0, 137.0, 137.0]  # cell (8, 8) sits at 127 + 0
    with pytest.raises(TrackerError, match="teacher outputs must be"):
        decode(torch.zeros(1, 3, 16, 16), loc)


def test_a_checkpoint_with_wrong_keys_is_refused(tmp_path):
    state = {k: v for k, v in NanoTrackV2().state_dict().items() if not k.startswith("ban_head.cls_pred")}
    path = tmp_path / "bad.pth"
    torch.save({"state_dict": state}, path)
    with pytest.raises(TrackerError, match="missing key 'ban_head.cls_pred.0.weight'"):
        load_teacher(path)


def _fake_targets(b: int, box_xyxy: tuple[float, ...], p_value: float) -> dict[str, torch.Tensor]:
    boxes = torch.tensor(box_xyxy, dtype=torch.float32).view(1, 4, 1, 1).expand(b, 4, OUTPUT_SIZE, OUTPUT_SIZE)
    return {"teacher_p": torch.full((b, OUTPUT_SIZE, OUTPUT_SIZE), p_value), "teacher_boxes": boxes.clone(),
            "teacher_best_box": torch.tensor([box_xyxy] * b), "teacher_best_p": torch.full((b,), p_value)}


def test_distill_box_term_counts_only_a_teacher_that_agrees_with_the_ground_truth():
    b = 2
    out = {"cls1": torch.zeros(b, 2, OUTPUT_SIZE, OUTPUT_SIZE, requires_grad=True),
           "loc": torch.full((b, 4, OUTPUT_SIZE, OUTPUT_SIZE), 0.2, requires_grad=True)}
    gt = torch.tensor([[120.0, 120.0, 160.0, 160.0]] * b)
    batch = {"box": gt, "negative": torch.tensor([False, False])}
    agree = distill_loss(out, batch, _fake_targets(b, (121, 121, 161, 161), 0.9), 1.0, 1.0, 0.6)
    lost = distill_loss(out, batch, _fake_targets(b, (10, 10, 30, 30), 0.9), 1.0, 1.0, 0.6)
    assert float(agree["teacher_agree"]) == 1.0 and 0.0 < float(agree["distill_box"].detach()) < 1.0
    assert float(lost["teacher_agree"]) == 0.0 and float(lost["distill_box"].detach()) == 0.0
    neg = distill_loss(out, {"box": gt, "negative": torch.tensor([True, True])},
                       _fake_targets(b, (121, 121, 161, 161), 0.9), 1.0, 1.0, 0.6)
    assert float(neg["distill_box"].detach()) == 0.0 and float(neg["distill_map"].detach()) > 0  # the map still teaches
    agree["distill"].backward()
    assert out["loc"].grad.abs().sum() > 0 and out["cls1"].grad.abs().sum() > 0


def _scene(n: int, moving: bool = True) -> list[np.ndarray]:
    rng = np.random.default_rng(3)
    base = cv2.GaussianBlur(rng.integers(60, 120, (240, 320, 3)).astype(np.uint8), (0, 0), 3)
    frames = []
    for i in range(n):
        f = base.copy()
        x = 100 + (2 * i if moving else 0)
        cv2.rectangle(f, (x, 90), (x + 36, 120), (20, 200, 240), -1)
        cv2.rectangle(f, (x + 6, 96), (x + 16, 114), (200, 30, 30), -1)
        frames.append(f)
    return frames


def test_the_teacher_follows_an_object_and_a_drifting_track_is_refused():
    frames = _scene(12)
    tracker = NanoTracker(SHIPPED_NANO_MODEL_DIR)
    cfg = PseudoConfig(track_frames=12)
    boxes = track_proposal(tracker, frames, (100.0, 90.0, 37.0, 31.0), cfg)
    assert boxes is not None and len(boxes) == 12
    assert abs(boxes[-1][0] - 122) < 6  # moved 22 px with the object
    # a patch of plain texture has nothing to follow forward and back
    assert track_proposal(tracker, frames, (10.0, 180.0, 30.0, 30.0), PseudoConfig(track_frames=12,
                                                                                   fb_min_iou=0.9,
                                                                                   min_score=0.95)) is None


def test_proposals_keep_off_the_annotated_target():
    frame = _scene(1)[0]
    rng = np.random.default_rng(0)
    cfg = PseudoConfig(min_edge_density=0.0, min_side_px=8)
    target = (100.0, 90.0, 37.0, 31.0)
    for box in propose(frame, [target], 10, cfg, rng):
        x, y, w, h = box
        inter = max(0, min(x + w, 137) - max(x, 100)) * max(0, min(y + h, 121) - max(y, 90))
        assert inter / (w * h + 37 * 31 - inter) <= cfg.max_gt_iou


def test_pseudo_label_file_errors_name_the_problem(tmp_path):
    with pytest.raises(DatasetError, match="pseudo-label file not found"):
        read_pseudo_tracks(tmp_path / "none.json")
    bad = tmp_path / "v.json"
    bad.write_text(json.dumps({"version": 99, "tracks": []}))
    with pytest.raises(DatasetError, match="version 99"):
        read_pseudo_tracks(bad)


@pytest.mark.shared
def test_torch_teacher_matches_the_onnx_pair_on_the_same_crops(shared):
    ort = pytest.importorskip("onnxruntime")
    onnx = pytest.importorskip("onnx")
    teacher = load_teacher(shared(PTH))
    rng = np.random.default_rng(0)
    z = rng.uniform(0, 255, (1, 3, 127, 127)).astype(np.float32)
    x = rng.uniform(0, 255, (1, 3, 255, 255)).astype(np.float32)
    model = onnx.load(str(shared("models/nanotrack_v2/nanotrack_backbone_sim.onnx")))
    for dim in (2, 3):  # the exported input is fixed at 255; OpenCV runs the same graph on the 127 template
        model.graph.input[0].type.tensor_type.shape.dim[dim].dim_param = "side"
        model.graph.output[0].type.tensor_type.shape.dim[dim].dim_param = "cells"
    backbone = ort.InferenceSession(model.SerializeToString())
    head = ort.InferenceSession(str(shared("models/nanotrack_v2/nanotrack_head_sim.onnx")))
    zf, xf = backbone.run(None, {"input": z})[0], backbone.run(None, {"input": x})[0]
    cls, loc = head.run(None, {"input1": zf, "input2": xf})
    with torch.no_grad():
        t_cls, t_loc = teacher(torch.from_numpy(z), torch.from_numpy(x))
    assert np.abs(t_cls.numpy() - cls).max() < 1e-3
    assert np.abs(t_loc.numpy() - loc).max() < 1e-2 * max(1.0, float(np.abs(loc).max()))


@pytest.mark.shared
def test_teacher_boxes_sit_on_the_target_of_a_training_pair(shared):
    teacher = Teacher(shared(PTH))
    frames = _scene(2, moving=False)
    from tracker.inference import crop_affine

    c, side = (118.0, 105.0), float(np.sqrt((37 + 34) * (31 + 34)))
    z = np.zeros((127, 127, 3), np.uint8)
    x = np.zeros((287, 287, 3), np.uint8)
    crop_affine(frames[0], c, side, 127, frames[0].mean(axis=(0, 1)), z)
    crop_affine(frames[1], c, side * 287 / 127, 287, frames[1].mean(axis=(0, 1)), x)
    t = teacher.targets(torch.from_numpy(z).permute(2, 0, 1)[None].float(),
                        torch.from_numpy(x).permute(2, 0, 1)[None].float())
    x1, y1, x2, y2 = t["teacher_best_box"][0].tolist()
    assert abs((x1 + x2) / 2 - 143) < 8 and abs((y1 + y2) / 2 - 143) < 8
    assert t["teacher_p"].shape == (1, OUTPUT_SIZE, OUTPUT_SIZE) and float(t["teacher_best_p"][0]) > 0.5


@pytest.mark.shared
def test_a_training_step_with_the_teacher_logs_the_distillation_terms(shared, tmp_path):
    from tracker.train.config import config_from_dict
    from tracker.train.trainer import Trainer

    cfg = config_from_dict({"run_dir": str(tmp_path), "variant": "tiny", "distill": {"teacher": str(shared(PTH))},
                            "data": {"pairs_per_epoch": 4, "datasets": [{"kind": "synthetic", "n_scenes": 1}]},
                            "optim": {"epochs": 1, "batch_size": 2}})
    summary = Trainer(cfg, show_progress=False).fit()
    assert summary.global_step == 2
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"distill_map", "distill_box", "teacher_agree"} <= set(header)


def test_a_resume_that_adds_loss_terms_widens_the_csv(tmp_path):
    import csv

    from tracker.train.logs import CsvLog

    path = tmp_path / "metrics.csv"
    CsvLog(path).write({"step": 1, "total": 2.0})
    log_ = CsvLog(path)  # a resumed run: a new writer on the same file
    log_.write({"step": 2, "total": 1.5, "distill": 0.4})
    log_.write({"step": 3, "total": 1.2, "distill": 0.3})
    rows = list(csv.DictReader(path.open()))
    assert [r["step"] for r in rows] == ["1", "2", "3"]
    assert rows[0]["distill"] == "" and rows[2]["distill"] == "0.3" and rows[1]["total"] == "1.5"
