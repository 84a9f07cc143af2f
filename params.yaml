seed: 0
device:
  nproc: 1
  precision: auto
  workers: 1
bins:
  sizes:
  - 1
  - 8
  - 32
  - 72
  - 576
  method: hopf
  alpha: 0.5
  beta_deg: null
  bce_reduction: sum
voxelize:
  resolution: 32
embedding:
  kinds:
  - disentangled
  - entangled
  dim: 1024
  bins: 32
  eval_every: 10
  lr: 0.003
  schedule: onecycle
  weight_decay: 0.0
  dropout: false
  shape_loss: ce
  triplet_margin: 1.0
  database_rotations: 32
  pose_hidden: 512
  epochs: 30
  samples_per_epoch: 5000
  batch_size: 64
  eval_samples: 2000
pretrain:
  epochs: 8
  batch_size: 64
  lr: 0.002
  schedule: onecycle
  weight_decay: 0.05
variants:
  noemb-b1:
    embedding: none
    bins: 1
    targets: data/prepared/instances.parquet
  noemb-b8:
    embedding: none
    bins: 8
    targets: data/prepared/instances.parquet
  noemb-b32:
    embedding: none
    bins: 32
    targets: data/prepared/instances.parquet
  noemb-b72:
    embedding: none
    bins: 72
    targets: data/prepared/instances.parquet
  noemb-b576:
    embedding: none
    bins: 576
    targets: data/prepared/instances.parquet
  entangled-b32:
    embedding: entangled
    bins: 32
    targets: data/targets/entangled
  full-b32:
    embedding: disentangled
    bins: 32
    targets: data/targets/disentangled
regressor:
  lr: 0.002
  jitter: 0.05
  blur_p: 0.2
  val_fraction: 0.1
  translation_bins: 3
  pretrained_weights: null
  schedule: onecycle
  weight_decay: 0.05
  shape_loss: ce
  triplet_margin: 0.5
  loss_weights:
    embed: 5.0
    cls: 1.0
    bin_r: 1.0
    delta_r: 1.0
    bin_t: 1.0
    delta_t: 1.0
  backbone: resnet10s4
  image_size: 64
  epochs: 3
  batch_size: 64
retrieval:
  index: auto
  metric: l2
report:
  qualitative_variant: full-b32
data:
  name: synth
  root: data/synth
  categories:
  - aeroplane
  - bicycle
  - boat
  - bottle
  - bus
  - car
  - chair
  - diningtable
  - motorbike
  - sofa
  - train
  - tvmonitor
  novel_categories: []
profile: cpu
synth:
  train_images: 20000
  test_images: 900
  width: 320
  height: 240
  max_objects: 3
  cad_scale: 1
  models_per_category: null
  train_look: randomized
  shifted_images: 600
prepare:
  crop_size: 80
  crop_margin: 0.15
