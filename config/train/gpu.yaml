# One H100, under 10 minutes of wall clock: the corpus recipe (config/train/mobile_distill.yaml: corpus, pseudo-label
# tracks, NanoTrack as teacher, wide scale augmentation) continuing the shipped `mobile` weights (or pass --resume)
# with bigger batches, 14 data workers and bf16 AMP. Needs ../shared beside the checkout and the pseudo-label file
# (make it first, as mobile_distill.yaml says; ~10 min on 2 cores).
#   followme train --config config/train/gpu.yaml --run-dir $OUT/gpu --export $OUT/sgdvit_gpu.safetensors
# Bring back $OUT/sgdvit_gpu.safetensors: `followme eval --checkpoint` / `followme export --checkpoint` take it.
run_dir: runs/train_gpu
seed: 20261216
variant: mobile
init: ../../tracker/weights/sgdvit_default.safetensors
precision: auto        # AMP (bf16 where supported) on CUDA
threads: 0
checkpoint_every_steps: 500
loc_init_px: 0.0
data:
  pairs_per_epoch: 16000
  min_box_px: 4.0
  neg_prob: 0.1
  negative_labels: background
  gray_prob: 0.05
  workers: 14
  image_cache_mb: 0    # per worker process: the page cache serves the decoded frames
  label_threshold_quirk: false
  template_aug: {shift_px: 4, scale: 0.05, blur: 0.0, flip: 0.0, color: 1.0}
  search_aug: {shift_px: 64, scale: 0.4, blur: 0.2, flip: 0.0, color: 1.0}
  datasets:
    - {kind: corpus, name: corpus, path: ../../../shared/data/corpus, weight: 0.6, frame_range: 60,
       exclude: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
                 DTB70_BMX3]}
    - {kind: pseudo, name: pseudo, path: ../../runs/pseudo/labels.json, weight: 0.25, frame_range: 30}
    - {kind: synthetic, name: synthetic, weight: 0.15, n_scenes: 24}
optim:
  epochs: 30
  batch_size: 64
  base_lr: 0.01
  backbone_lr_mult: 0.1
  momentum: 0.9
  weight_decay: 0.0001
  grad_clip: 10.0
  warmup_epochs: 0.5
  warmup_start: 0.001
  schedule_peak: 0.005
  schedule_end: 0.0001
  per_step_schedule: true
  backbone_train_epoch: 0
  backbone_train_layers: [4, 5]
  max_loss: 10000.0
  loc_l1_weight: 1.0
  max_wall_s: 540      # stop, checkpointed, before the 10-minute mark whatever the throughput
distill:
  teacher: ../../../shared/models/nanotrack_v2/nanotrackv2.pth
  map_weight: 1.0
  box_weight: 1.0
  agree_iou: 0.6
validation:
  sequences: ../../../shared/data/corpus
  include: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
            DTB70_BMX3]
  every_epochs: 3
  max_frames: 0
  synthetic_sequences: 0
  precision: fp32
