# Second continuation (after continue_cpu.yaml): 20 more epochs, a warm restart of the log decay at about
# 3x the last lr (1e-3 at epoch 13 -> 8e-5 at epoch 33), synthetic share 0.8. Run with OMP_WAIT_POLICY=PASSIVE:
#   followme train --config config/train/continue_more.yaml --resume runs/train_continue/checkpoints/last.pt
run_dir: runs/train_more
seed: 123456
variant: reference
precision: auto        # bf16 autocast on CPUs with AMX/AVX512-BF16, AMP on CUDA
threads: 2
checkpoint_every_steps: 50
loc_init_px: 24.0     # start each cell's box as a 48-px square: from scratch the IoU loss is flat otherwise
data:
  pairs_per_epoch: 1200
  min_box_px: 4.0
  neg_prob: 0.05
  gray_prob: 0.0
  workers: 0
  template_aug: {shift_px: 4, scale: 0.05, blur: 0.0, flip: 0.0, color: 1.0}
  search_aug: {shift_px: 64, scale: 0.18, blur: 0.2, flip: 0.0, color: 1.0}
  datasets:
    - {kind: corpus, name: corpus, path: ../../../shared/data/corpus, weight: 0.2, frame_range: 60,
       exclude: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
                 DTB70_BMX3]}
    - {kind: synthetic, name: synthetic, weight: 0.8, n_scenes: 16}
optim:
  epochs: 33
  batch_size: 8
  base_lr: 0.005
  backbone_lr_mult: 1.0
  momentum: 0.9
  weight_decay: 0.0001
  grad_clip: 10.0
  warmup_epochs: 0.3
  warmup_start: 0.001
  schedule_peak: 0.01
  schedule_end: 0.00016
  per_step_schedule: true
  backbone_train_epoch: 0
  backbone_train_layers: [1, 2, 3, 4, 5]
  max_loss: 10000.0
  loc_l1_weight: 1.0   # not in the reference: at lr 0.01 the raw loc left (-1, 1) by step 60 and regression died
validation:
  sequences: ../../../shared/data/corpus  # held-back videos, never the evaluation sequences
  include: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
            DTB70_BMX3]
  every_epochs: 2
  max_frames: 60
  synthetic_sequences: 4
  synthetic_frames: 50
  precision: bf16
