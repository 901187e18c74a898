# A one-minute check that the pipeline runs end to end (tiny model, synthetic pairs + the shared sequences).
run_dir: runs/train_smoke
seed: 1
variant: tiny
precision: auto
threads: 2
data:
  pairs_per_epoch: 64
  workers: 0
  datasets:
    - {kind: synthetic, weight: 1.0, n_scenes: 2}
    - {kind: corpus, path: ../../../shared/data/corpus, weight: 1.0, frame_range: 60,
       exclude: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
                 DTB70_BMX3]}
optim:
  epochs: 2
  batch_size: 8
  base_lr: 0.01
  backbone_lr_mult: 1.0
  warmup_epochs: 0.5
  warmup_start: 0.001
  per_step_schedule: true
  backbone_train_epoch: 0
  backbone_train_layers: [1, 2, 3, 4, 5]
validation:
  sequences: ../../../shared/data/corpus  # held-back videos, never the evaluation sequences
  include: [UAV123_10fps_person11, UAV123_10fps_boat5, UAV123_10fps_car14, UAVDT_S0601, SPBACF-demo_Biker,
            DTB70_BMX3]
  max_frames: 20
  synthetic_sequences: 2
  synthetic_frames: 20
