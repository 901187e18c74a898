# The `mobile` variant on two CPU cores: NanoTrack v2's pretrained MobileNetV3-small backbone (frozen, its last
# two blocks unfrozen at 0.1x the rate from epoch 8), SGDViT blocks sized for the CPU, real UAV sequences plus
# synthetic scenes, negative pairs with background labels. Checkpoints are selected on held-back train_extra
# sequences, never on ../shared/data/sequences. Resume after any stop:
#   followme train --config config/train/mobile.yaml --resume runs/train_mobile/checkpoints/last.pt
run_dir: runs/train_mobile
seed: 20261215
variant: mobile
backbone_init: ../../../shared/models/nanotrack_v2/nanotrackv2.pth
precision: auto        # bf16 autocast on CPUs with AMX/AVX512-BF16, AMP on CUDA
threads: 2
checkpoint_every_steps: 100
loc_init_px: 24.0
geometric_attention_init: true   # see tracker.train.trainer.init_geometric_attention
data:
  pairs_per_epoch: 4000
  min_box_px: 4.0
  neg_prob: 0.1
  negative_labels: background
  gray_prob: 0.05
  workers: 0
  image_cache_mb: 4096
  template_aug: {shift_px: 4, scale: 0.05, blur: 0.0, flip: 0.0, color: 1.0}
  search_aug: {shift_px: 64, scale: 0.18, blur: 0.2, flip: 0.0, color: 1.0}
  datasets:
    - {kind: corpus, name: corpus, path: ../../../shared/data/corpus, weight: 0.9, frame_range: 60,
       exclude: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
                 DTB70_BMX3]}
    - {kind: synthetic, name: synthetic, weight: 0.1, n_scenes: 24}
optim:
  epochs: 26
  batch_size: 16
  base_lr: 0.01
  backbone_lr_mult: 0.1
  momentum: 0.9
  weight_decay: 0.0001
  grad_clip: 10.0
  warmup_epochs: 0.5
  warmup_start: 0.001
  schedule_peak: 0.01
  schedule_end: 0.0002
  per_step_schedule: true
  backbone_train_epoch: 8
  backbone_train_layers: [4, 5]
  backbone_bn_frozen: true   # the unfrozen blocks keep NanoTrack's BatchNorm statistics (batches of 16 are small)
  max_loss: 10000.0
  loc_l1_weight: 1.0
validation:
  sequences: ../../../shared/data/corpus
  include: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
            DTB70_BMX3]
  every_epochs: 1
  max_frames: 0
  synthetic_sequences: 0
  precision: bf16
  # the reference's fused score adds the raw cls2 logit, which spikes at border cells on unseen footage and
  # picked cells with saturated boxes (validation 0.025 vs 0.374 without it at epoch 11): validate on cls1
  postprocess: {cls2_weight: 0.0}
