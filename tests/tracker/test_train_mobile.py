"""Training support for the mobile variant and the target-loss signal: held-back sequences, background labels for
negative pairs, the image cache, NanoTrack backbone init, parameter groups, inference-time Gumbel sampling,
the template-similarity verification and its ROC AUC."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import shared_path
from tracker.eval.lost_target import combined_signal, roc_auc
from tracker.model import build_sgdvit
from tracker.train.config import TrainConfigError, config_from_dict, load_config
from tracker.train.data import DatasetError
from tracker.train.labels import background_labels, build_labels
from tracker.types import TrackerError

SYN = {"data": {"datasets": [{"kind": "synthetic"}]}}


def _write_seq(root, name, n=4, size=(120, 160)):
    import cv2

    (root / name / "img").mkdir(parents=True)
    rng = np.random.default_rng(len(name))
    for i in range(n):
        cv2.imwrite(str(root / name / "img" / f"{i + 1:06d}.jpg"), rng.integers(0, 255, (*size, 3), np.uint8))
    (root / name / "groundtruth_rect.txt").write_text("\n".join("40,30,30,20" for _ in range(n)) + "\n")


@pytest.mark.parametrize("raw, message", [
    ({"data": {"negative_labels": "none", "datasets": [{"kind": "synthetic"}]}},
     "data.negative_labels='none' is not allowed; allowed one of ['reference', 'background']"),
    ({"data": {"image_cache_mb": -1, "datasets": [{"kind": "synthetic"}]}},
     "data.image_cache_mb=-1 is out of range; allowed an integer in 0..65536"),
    ({"data": {"datasets": [{"kind": "otb", "path": "x", "exclude": "seq"}]}},
     "allowed a list of sequence folder names"),
    ({"validation": {"include": [1]}, **SYN}, "validation.include=[1] is not allowed; allowed a list of sequence folder names"),
    ({"backbone_init": "nano.pth", **SYN}, "backbone_init is for variant 'mobile'"),
])
def test_new_config_keys_are_strict(raw, message):
    with pytest.raises(TrainConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        config_from_dict(raw)


@pytest.mark.parametrize("name", sorted(p.name for p in Path("config/train").glob("*.yaml")))
def test_training_configs_hold_back_their_validation_videos(name):
    cfg = load_config(f"config/train/{name}")
    held = set(cfg.validation.include)
    assert cfg.validation.sequences, f"{name} validates on nothing"
    assert cfg.validation.sequences.endswith("corpus"), f"{name}: validate on held-back corpus videos"
    assert held, f"{name}: name the held-back videos (validation.include)"
    for d in cfg.data.datasets:
        assert not d.path.rstrip("/").endswith("sequences"), f"{name}: trains on the evaluation sequences"
        if d.kind == "corpus":  # never trained on what selects the checkpoint
            assert set(d.exclude) == held, f"{name}: dataset {d.name} must exclude exactly {sorted(held)}"


def test_mobile_config_starts_from_nanotrack():
    cfg = load_config("config/train/mobile.yaml")
    assert cfg.variant == "mobile" and cfg.backbone_init.endswith("nanotrackv2.pth")


def test_distill_recipe_uses_the_teacher_and_pseudo_labels():
    cfg = load_config("config/train/mobile_distill.yaml")
    assert cfg.distill.teacher.endswith("nanotrackv2.pth")
    kinds = {d.kind for d in cfg.data.datasets}
    assert {"corpus", "pseudo", "synthetic"} <= kinds
    assert cfg.optim.backbone_train_epoch >= cfg.optim.epochs  # frozen throughout
    assert cfg.data.search_aug.scale >= 0.35  # the size lesson (docs/training.md)


def test_exclude_drops_sequences_and_unknown_names_are_refused(tmp_path):
    from tracker.train.trainer import build_sources

    for name in ("a", "b", "c"):
        _write_seq(tmp_path, name)
    cfg = config_from_dict({"data": {"datasets": [{"kind": "otb", "path": str(tmp_path), "exclude": ["b"]}]}})
    sources, _ = build_sources(cfg)
    assert sorted(t.name for t in sources[0].tracks) == ["a", "c"]
    cfg = config_from_dict({"data": {"datasets": [{"kind": "otb", "path": str(tmp_path), "exclude": ["zz"]}]}})
    with pytest.raises(DatasetError, match=r"exclude .*\['zz'\] are not sequences there"):
        build_sources(cfg)


def test_validation_include_filters_and_checks_names(tmp_path):
    from tracker.train.validate import validate

    for name in ("a", "b"):
        _write_seq(tmp_path, name)
    model = build_sgdvit("tiny")
    vcfg = config_from_dict({"validation": {"sequences": str(tmp_path), "include": ["b"]}, **SYN}).validation
    out = validate(model, vcfg)
    assert "val_b" in out and "val_a" not in out
    vcfg = dataclasses.replace(vcfg, include=("nope",))
    with pytest.raises(TrackerError, match=r"validation.include .*\['nope'\] are not sequences"):
        validate(model, vcfg)


def test_background_labels_for_negative_pairs():
    rng = np.random.default_rng(0)
    pos = build_labels((100.0, 100.0, 180.0, 170.0), rng)
    neg = background_labels(pos, rng)
    assert (neg.cls1 == 1).sum() == 0 and (neg.cls1 == 0).sum() == 24
    assert neg.cls2.max() == 0 and neg.loc_weight.max() == 0


def test_pair_dataset_negatives_get_background_labels_only_when_asked():
    from tracker.train.data import PairConfig, PairDataset, SyntheticPairSource

    src = SyntheticPairSource(n_scenes=1)
    for background in (False, True):
        ds = PairDataset([src], [1.0], 4, 3, PairConfig(neg_prob=1.0, negative_background=background))
        item = ds[0]
        assert bool(item["negative"])
        assert (int((item["label_cls1"] == 1).sum()) == 0) == background
        assert (float(item["label_loc_weight"].sum()) == 0.0) == background


def test_image_cache_keeps_decoded_frames(tmp_path):
    from tracker.train.data import TrackSource, read_otb_folder

    _write_seq(tmp_path, "a", n=3)
    src = TrackSource("a", read_otb_folder(tmp_path), 2, 4.0, cache_bytes=10 * 2**20)
    rng = np.random.default_rng(0)
    first = src.sample_frame(rng)[0]
    assert len(src._cache) == 1
    again = src._load(src.tracks[0].frames[0])[0]
    assert again is src._cache[src.tracks[0].frames[0].path]
    assert first.dtype == np.uint8
    tiny = TrackSource("a", read_otb_folder(tmp_path), 2, 4.0, cache_bytes=100)
    tiny.sample_frame(rng)
    assert not tiny._cache  # over the budget: read every time


@pytest.mark.shared
def test_trainer_initialises_the_backbone_and_trains_the_adapter_at_full_rate(tmp_path):
    pth = shared_path("models/nanotrack_v2/nanotrackv2.pth")
    from tracker.train.trainer import Trainer

    cfg = config_from_dict({"run_dir": str(tmp_path), "variant": "mobile", "backbone_init": str(pth),
                            "data": {"pairs_per_epoch": 2, "datasets": [{"kind": "synthetic", "n_scenes": 1}]},
                            "optim": {"epochs": 1, "batch_size": 2, "base_lr": 0.01, "backbone_lr_mult": 0.1,
                                      "backbone_train_epoch": 0, "backbone_train_layers": [4, 5]}})
    trainer = Trainer(cfg, show_progress=False)
    from tracker.model.mobile_backbone import read_nanotrack_state

    theirs = read_nanotrack_state(pth)["backbone.features.8.conv.7.weight"]
    assert torch.equal(trainer.model.state_dict()["backbone.body.features.8.conv.7.weight"], theirs)
    groups = {g["name"]: {id(p) for p in g["params"]} for g in trainer.optimizer.param_groups}
    adapter = {id(p) for p in trainer.model.backbone.adapter.parameters()}
    body = {id(p) for p in trainer.model.backbone.body.parameters()}
    assert adapter <= groups["grader"] and body == groups["backbone"]
    summary = trainer.fit()
    assert summary.global_step == 1


def test_inference_gumbel_is_seeded_and_off_by_default():
    torch.manual_seed(3)
    model = build_sgdvit("tiny").eval()
    z, x = torch.rand(1, 3, 127, 127) * 255, torch.rand(1, 3, 287, 287) * 255

    def order(seed):
        model.set_inference_gumbel(seed)
        with torch.inference_mode():
            out = model.track_features(model.template_features(z), x, return_extras=True)
        return out["window_order"].clone(), out["mask"].clone()

    _, base_mask = order(None)
    assert torch.equal(order(None)[1], base_mask)  # noise-free argmax: deterministic
    a, b = order(5), order(5)
    assert torch.equal(a[1], b[1]) and torch.equal(a[0], b[0])  # same seed, same draws
    masks = [order(s)[1] for s in range(6)]
    assert any(not torch.equal(m, base_mask) for m in masks)  # the noise changes the mask
    with pytest.raises(TrackerError, match="gumbel seed"):
        model.set_inference_gumbel(-1)


def test_tracker_gumbel_seed_repeats_per_sequence():
    from tracker.inference import SGDViTTracker

    torch.manual_seed(4)
    frame = np.random.default_rng(0).integers(0, 255, (240, 320, 3), np.uint8)
    runs = []
    for _ in range(2):
        trk = SGDViTTracker(model=build_sgdvit("tiny"), precision="fp32", gumbel_seed=9)
        torch.manual_seed(4)
        trk.model.load_state_dict(build_sgdvit("tiny").state_dict())
        trk.initialize(frame, (100, 80, 40, 30))
        runs.append([trk.track(frame).box.as_tuple() for _ in range(3)])
    assert runs[0] == runs[1]
    with pytest.raises(TrackerError, match="gumbel_seed"):
        SGDViTTracker(model=build_sgdvit("tiny"), gumbel_seed="x")


def test_verification_is_high_on_the_template_and_lower_elsewhere():
    """The template check is the cosine similarity of a template-sized feature window to the template."""
    from tracker.inference import SGDViTTracker

    torch.manual_seed(5)
    trk = SGDViTTracker(model=build_sgdvit("tiny"), precision="fp32")
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 255, (360, 640, 3), np.uint8)
    trk.initialize(frame, (300, 160, 40, 40))
    res = trk.track(frame)
    assert res.ok and np.isfinite(res.verification) and -1.0 <= res.verification <= 1.0
    on = trk._verification(trk._search_map, 0.0, 0.0)
    off = trk._verification(trk._search_map, 90.0, -90.0)
    assert on > off
    assert on == pytest.approx(trk._verification(trk._search_map, 1.0, -1.0), abs=0.2)


def test_roc_auc_and_combined_signal():
    assert roc_auc(np.array([0.9, 0.8]), np.array([0.1, 0.2])) == 1.0
    assert roc_auc(np.array([0.1]), np.array([0.9])) == 0.0
    assert roc_auc(np.array([0.5, 0.5]), np.array([0.5])) == 0.5
    assert np.isnan(roc_auc(np.array([]), np.array([0.3])))
    assert roc_auc(np.array([0.9, np.nan]), np.array([0.1])) == 1.0
    comb = combined_signal(np.array([0.8, 0.8, 0.8]), np.array([1.0, -0.5, np.nan]))
    assert comb.tolist() == [0.8, 0.0, 0.8]


def test_verification_gate_on_the_reported_score():
    from tracker.config import SGDViTTrackerConfig, TrackerConfigError
    from tracker.inference import SGDViTTracker

    assert not SGDViTTrackerConfig().verify_gate  # off by default (reference behaviour)
    with pytest.raises(TrackerConfigError, match="verify_low=2"):
        SGDViTTrackerConfig(verify_low=2)
    torch.manual_seed(5)
    net = build_sgdvit("tiny")
    frame = np.random.default_rng(1).integers(0, 255, (360, 640, 3), np.uint8)
    plain = SGDViTTracker(model=net, precision="fp32")
    plain.initialize(frame, (300, 160, 40, 40))
    r0 = plain.track(frame)
    assert r0.score == plain.last_confidence
    v = r0.verification
    assert np.isfinite(v)
    for low, high in ((v - 0.3, min(1.0, v + 0.3)), (min(0.95, v + 0.01), 1.0), (-1.0, v - 0.1)):
        expected = min(1.0, max(0.0, (v - low) / (high - low)))
        trk = SGDViTTracker(model=net, precision="fp32", verify_low=low, verify_high=high)
        trk.initialize(frame, (300, 160, 40, 40))
        r = trk.track(frame)
        assert r.verification == pytest.approx(v, abs=1e-6)
        assert r.score == pytest.approx(expected * trk.last_confidence, abs=1e-6)


def test_the_template_check_is_the_best_over_its_slack_and_the_slack_is_checked():
    from tracker.config import SGDViTTrackerConfig, TrackerConfigError
    from tracker.inference import SGDViTTracker

    assert SGDViTTrackerConfig().verify_slack_cells == 1
    for bad in (4, -1, 1.5, "1"):
        with pytest.raises(TrackerConfigError, match=r"verify_slack_cells=.* allowed an integer in 0..3"):
            SGDViTTrackerConfig(verify_slack_cells=bad)
    torch.manual_seed(5)
    net = build_sgdvit("tiny")
    rng = np.random.default_rng(2)
    first = rng.integers(0, 255, (360, 640, 3), np.uint8)
    moved = np.roll(first, (5, 11), axis=(0, 1))  # the target between feature cells
    checks = {}
    for slack in (0, 1, 2):
        trk = SGDViTTracker(model=net, precision="fp32", verify_slack_cells=slack)
        trk.initialize(first, (300, 160, 40, 40))
        checks[slack] = trk.track(moved).verification
    assert np.isfinite(checks[0]) and checks[0] <= checks[1] <= checks[2] and checks[0] < checks[2]


def test_validation_postprocess_is_checked_and_used(tmp_path, monkeypatch):
    from tracker.train import validate as validate_mod

    with pytest.raises(TrainConfigError, match="validation.postprocess: .*windw"):
        config_from_dict({"validation": {"postprocess": {"windw": 1}}, **SYN})
    with pytest.raises(TrainConfigError, match=r"validation.postprocess=\[1\] is not allowed; allowed a mapping"):
        config_from_dict({"validation": {"postprocess": [1]}, **SYN})
    _write_seq(tmp_path, "a")
    vcfg = config_from_dict({"validation": {"sequences": str(tmp_path), "postprocess": {"cls2_weight": 0.0}},
                             **SYN}).validation
    seen = []

    class Spy(validate_mod.SGDViTTracker):
        def __init__(self, *a, **kw):
            seen.append(kw)
            super().__init__(*a, **kw)

    monkeypatch.setattr(validate_mod, "SGDViTTracker", Spy)
    validate_mod.validate(build_sgdvit("tiny"), vcfg)
    assert seen and seen[0]["cls2_weight"] == 0.0


def test_backbone_bn_frozen_keeps_statistics_of_trained_layers():
    model = build_sgdvit("mobile")
    model.set_backbone_trainable({4, 5}, freeze_bn=True)
    model.train()
    bns = [m for m in model.backbone.body.features[8].modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bns and not any(m.training for m in bns)
    assert all(p.requires_grad for p in model.backbone.body.features[8].parameters())
    assert model.backbone.adapter.bn.training  # the adapter is not a backbone layer
    model.set_backbone_trainable({4, 5})
    model.train()
    assert all(m.training for m in bns)


def test_search_beside_track_on_another_thread_gives_the_serial_results():
    """search() may run on a worker thread while track() runs (app/pipeline/reacquire.py): own crop buffers and
    search map, so neither result changes."""
    import threading

    from tracker.inference import SGDViTTracker

    torch.manual_seed(5)
    net = build_sgdvit("tiny")
    rng = np.random.default_rng(2)
    frames = [rng.integers(0, 255, (360, 640, 3), np.uint8) for _ in range(12)]

    def fresh() -> SGDViTTracker:
        trk = SGDViTTracker(model=net, precision="fp32")
        trk.initialize(frames[0], (300, 160, 40, 40))
        return trk

    def tracks(trk):
        return [trk.track(f) for f in frames]

    def searches(trk):
        return [trk.search(f, (200.0 + 10 * i, 150.0), (40.0, 40.0)) for i, f in enumerate(frames)]

    want_tracks, want_hits = tracks(fresh()), searches(fresh())
    trk = fresh()
    got: dict[str, list] = {}
    worker = threading.Thread(target=lambda: got.update(hits=searches(trk)))
    worker.start()
    got_tracks = tracks(trk)
    worker.join(timeout=60.0)
    for a, b in zip(got_tracks, want_tracks, strict=True):
        assert a.box.as_tuple() == pytest.approx(b.box.as_tuple(), abs=1e-4)
        assert a.verification == pytest.approx(b.verification, abs=1e-5)
    for a_hits, b_hits in zip(got["hits"], want_hits, strict=True):
        assert [v for h in a_hits for v in (*h.box.as_tuple(), h.verification)] == pytest.approx(
            [v for h in b_hits for v in (*h.box.as_tuple(), h.verification)], abs=1e-4)
