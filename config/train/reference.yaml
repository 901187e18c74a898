# The paper's recipe (SGDVIT_FACTS section 3) on the four pysot crop511 sets, for a GPU machine:
#   torchrun --nproc_per_node 8 -m tracker.train --config config/train/reference.yaml
# Paths are where `training_dataset/*/par_crop.py 511` + `gen_json.py` usually put them; edit to your layout.
# The reference starts from an ImageNet BN-AlexNet, which does not exist here: without one, prefer
# backbone_train_epoch 0 and backbone_lr_mult 1.0 (see default.yaml).
run_dir: runs/train_reference
seed: 123456
variant: reference
precision: auto
loc_init_px: 0          # the reference's plain init
data:
  pairs_per_epoch: 600000
  min_box_px: 0.0
  neg_prob: 0.05
  gray_prob: 0.0
  workers: 6
  template_aug: {shift_px: 4, scale: 0.05, blur: 0.0, flip: 0.0, color: 1.0}
  search_aug: {shift_px: 64, scale: 0.18, blur: 0.2, flip: 0.0, color: 1.0}
  datasets:
    - {kind: crop511, name: vid, path: ../../data/vid/crop511, anno: ../../data/vid/train.json, frame_range: 100, weight: 1.0}
    - {kind: crop511, name: coco, path: ../../data/coco/crop511, anno: ../../data/coco/train2017.json, frame_range: 1, weight: 1.0}
    - {kind: crop511, name: got10k, path: ../../data/got10k/crop511, anno: ../../data/got10k/train.json, frame_range: 50, weight: 1.0}
    - {kind: crop511, name: yt_bb, path: ../../data/yt_bb/crop511, anno: ../../data/yt_bb/train.json, frame_range: 3, weight: 1.0}
optim:
  epochs: 100
  batch_size: 32          # per process; the repo's yaml says 2 (a leftover debug value, see the facts)
  base_lr: 0.005
  backbone_lr_mult: 0.1
  momentum: 0.9
  weight_decay: 0.0001
  grad_clip: 10.0
  warmup_epochs: 5
  warmup_start: 0.005
  schedule_peak: 0.01
  schedule_end: 0.0001
  per_step_schedule: false
  backbone_train_epoch: 10
  backbone_train_layers: [3, 4, 5]
  max_loss: 10000.0
validation:
  sequences: ../../../shared/data/corpus  # held-back videos, never the evaluation sequences
  include: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
            DTB70_BMX3]
  every_epochs: 1
  max_frames: 0
  synthetic_sequences: 10
  synthetic_frames: 100
  precision: fp32
