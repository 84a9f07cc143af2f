# Hydra source of truth. `params.yaml` is the composition of this file (committed; DVC writes it
# again on `dvc exp run -S ...`). Groups: data (synth | pascal3d | objectnet3d | objectnet3d_novel),
# profile (smoke | cpu | paper | large).
defaults:
  - _self_
  - data: synth
  - profile: cpu

seed: 0

# Training processes per training stage (DDP through torchrun, one per GPU; gloo on CPU): the
# profile sets precision and workers (CPU threads, shared by the processes).
device:
  nproc: 1

# SO(3) bin sets to generate (one `rotation_bins@N` stage each); every `bins` below must be listed.
bins:
  sizes: [1, 8, 32, 72, 576]
  method: hopf
  alpha: 0.5          # soft label of the bins within beta of the ground truth (nearest bin gets 1)
  beta_deg: null      # null: the grid's mean nearest-neighbour spacing
  bce_reduction: mean # bin BCE over the N bins: mean (paper Eq. 2) | sum (each bin weighs the same)

voxelize:
  resolution: 32

# The embedding networks of Stage I (one `train_embedding@<embedding>` stage each): the embeddings
# a variant below may use.
embedding:
  kinds: [disentangled, entangled]
  dim: 1024           # disentangled: 512 shape + 512 pose; entangled: one 1024 vector
  bins: 32
  eval_every: 1       # the held-out evaluation after every this many epochs (and after the last)
  lr: 1.0e-4
  schedule: constant  # constant (the paper) | onecycle (shapepose.train.schedule)
  weight_decay: 0.0   # AdamW's decoupled decay; 0 = the paper's Adam
  dropout: true       # VoxNet's dropout (0.2, 0.3) in the trunk
  # The shape term: ce (the paper: cross-entropy over the CAD models, a classifier head) | triplet
  # (paper §3.1's alternative for large databases: a triplet ranking loss on the shape vector, the
  # same model under two rotations as positives, the closest other model in the batch as negative;
  # no classifier head).
  shape_loss: ce
  triplet_margin: 1.0 # L2 margin of the triplet loss
  database_rotations: 0   # shape database: 0 = canonical pose (paper); K = mean over K random poses
  pose_hidden: 0      # the pose head: 0 = linear in the pose vector; N = one hidden layer of N units

# The shared initialisation of the regression backbone (`pretrain`): CAD-model classification on
# the training images, standing in for ImageNet pretraining; 0 epochs = none (the paper starts from
# ImageNet weights: regressor.pretrained_weights).
pretrain:
  epochs: 0
  batch_size: 64
  lr: 1.0e-4
  schedule: constant
  weight_decay: 0.0

# The Stage II variants (the rows of the paper's ablation study): one `train_regressor@<variant>` and
# `evaluate@<variant>` per row. embedding: none (no embedding loss) | entangled | disentangled.
# targets: what train_regressor@<variant> depends on for its targets, data/targets/<embedding> (or
# for none the instance table), so that a variant without an embedding does not wait for Stage I.
variants:
  noemb-b1: {embedding: none, bins: 1, targets: data/prepared/instances.parquet}
  noemb-b8: {embedding: none, bins: 8, targets: data/prepared/instances.parquet}
  noemb-b32: {embedding: none, bins: 32, targets: data/prepared/instances.parquet}
  noemb-b72: {embedding: none, bins: 72, targets: data/prepared/instances.parquet}
  noemb-b576: {embedding: none, bins: 576, targets: data/prepared/instances.parquet}
  entangled-b32: {embedding: entangled, bins: 32, targets: data/targets/entangled}
  full-b32: {embedding: disentangled, bins: 32, targets: data/targets/disentangled}

# Stage II regression network; the profile sets its size (backbone, image size, epochs).
regressor:
  lr: 1.0e-4
  jitter: 0.05        # box jitter, fraction of the object's size
  blur_p: 0.2
  val_fraction: 0.1   # held out of the training split for per-epoch validation
  translation_bins: 3 # cubes per axis
  pretrained_weights: null  # a local torchvision state_dict file (ImageNet), or null
  schedule: constant
  weight_decay: 0.0
  # The shape term of variants with an embedding: ce (the paper: a classifier head) | triplet (the
  # predicted shape vector nearer its model's database vector than the nearest other model's, by
  # the margin; no classifier head, retrieval by the nearest embedding only). `none` variants keep ce.
  shape_loss: ce
  triplet_margin: 0.5 # fraction of the database's median nearest-neighbour distance
  # Weights of the six loss terms (the paper sums them unweighted: all 1).
  loss_weights: {embed: 1.0, cls: 1.0, bin_r: 1.0, delta_r: 1.0, bin_t: 1.0, delta_t: 1.0}

# Shape retrieval in `evaluate`: exact (brute force, torch) | flat (faiss, exact) | ivf | hnsw
# (faiss, approximate) | auto (exact up to shapepose.retrieval_index.AUTO_EXACT_MAX models, hnsw above).
# metric: l2 (the paper: the nearest database embedding) | mahalanobis (the same search under the
# covariance of the regression's residuals on the training images, fitted by train_regressor; a
# closed database only). The metric chosen is the headline Top-1; evaluate reports every search the
# model serves beside it (metrics/eval/<variant>.json: retrieval.by_embedding_l2, _mahalanobis).
retrieval:
  index: auto
  metric: l2

report:
  qualitative_variant: full-b32
