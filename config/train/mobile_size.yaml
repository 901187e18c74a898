# Stage 2 of the corpus recipe (docs/training.md § The box's size): the shipped corpus-recipe weights continued with
# a scale-free size term on the box (optim.log_size_weight: |log w/w*| + |log h/h*| at the regression cells), because
# 1 - IoU barely moves when only the size is off and the head had settled on echoing the size the crop assumes.
# Same data, teacher, held-back videos and frozen backbone as config/train/mobile_distill.yaml (the pseudo-labels
# come from the command there). Checkpoints and tracking-step settings are selected on the held-back videos only.
#   followme train --config config/train/mobile_size.yaml      # resume: --resume runs/train_size/checkpoints/last.pt
# `init` is the shipped default: the shipped weights came from this config started on the stage-1 weights (the
# default at commit 97e0229: `git show 97e0229:tracker/weights/sgdvit_default.safetensors > stage1.safetensors`
# and point init there to repeat it); as written, a run continues the shipped weights, the next piece of stage 2.
run_dir: runs/train_size
seed: 20261225
variant: mobile
init: ../../tracker/weights/sgdvit_default.safetensors
precision: auto        # bf16 autocast on CPUs with AMX/AVX512-BF16, AMP on CUDA
threads: 2
checkpoint_every_steps: 100
data:
  pairs_per_epoch: 8000
  min_box_px: 4.0
  neg_prob: 0.1
  negative_labels: background
  gray_prob: 0.05
  workers: 1
  image_cache_mb: 6144
  label_threshold_quirk: false   # the reference's raw-d^2 targets sent the cls2 BCE to -2.8 (docs/training.md)
  template_aug: {shift_px: 4, scale: 0.05, blur: 0.0, flip: 0.0, color: 1.0}
  # scale 0.4, not the reference's 0.18: with 0.18 the head learned to echo the size the crop assumes (a static
  # target's box drifted to 0.31-1.23x over 300 frames); docs/training.md § The box's size
  search_aug: {shift_px: 64, scale: 0.4, blur: 0.2, flip: 0.0, color: 1.0}
  datasets:
    - {kind: corpus, name: corpus, path: ../../../shared/data/corpus, weight: 0.6, frame_range: 60,
       exclude: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
                 DTB70_BMX3]}
    # tracks of other objects that the teacher followed forward and back (python -m tracker.train.pseudo, below)
    - {kind: pseudo, name: pseudo, path: ../../runs/pseudo/labels.json, weight: 0.25, frame_range: 30}
    - {kind: synthetic, name: synthetic, weight: 0.15, n_scenes: 24}
optim:
  epochs: 10
  batch_size: 16
  base_lr: 0.005
  backbone_lr_mult: 0.0
  momentum: 0.9
  weight_decay: 0.0001
  grad_clip: 10.0
  warmup_epochs: 0.25
  warmup_start: 0.0005
  schedule_peak: 0.005
  schedule_end: 0.0002
  per_step_schedule: true
  backbone_train_epoch: 10000   # frozen throughout: NanoTrack's features, and the frozen-feature cache stays valid
  backbone_train_layers: [4, 5]
  backbone_bn_frozen: true
  max_loss: 10000.0
  loc_l1_weight: 1.0
  log_size_weight: 2.0   # the box's size (see the top)
  max_wall_s: 7200      # two hours a piece on two cores; --resume goes on
distill:
  teacher: ../../../shared/models/nanotrack_v2/nanotrackv2.pth
  map_weight: 1.0
  box_weight: 1.0
  agree_iou: 0.6
validation:
  sequences: ../../../shared/data/corpus
  include: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
            DTB70_BMX3]
  every_epochs: 1
  max_frames: 0
  synthetic_sequences: 0
  precision: bf16
  postprocess: {cls2_weight: 0.0}
