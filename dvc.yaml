# The pipeline: synthesize -> prepare -> voxelize / rotation_bins -> train_embedding -> embed_targets
# -> train_regressor -> evaluate -> report. Each stage is one script in stages/ reading params.yaml.
stages:
  synthesize:
    cmd: python stages/synthesize.py
    deps:
      - stages/synthesize.py
      - src/shapepose/atomic.py
      - src/shapepose/categories.py
      - src/shapepose/config.py
      - src/shapepose/data/instances.py
      - src/shapepose/data/matfile.py
      - src/shapepose/geometry/camera.py
      - src/shapepose/geometry/rotations.py
      - src/shapepose/parallel.py
      - src/shapepose/synth
    params:
      - seed
      - data.name
      - data.categories
      - synth
    outs:
      - data/synth
      - data/synth_shifted
      - reports/figures/synth_samples.png:
          cache: false
      - reports/synth_stats.md:
          cache: false

  prepare:
    cmd: python stages/prepare.py
    deps:
      - stages/prepare.py
      - src/shapepose/atomic.py
      - src/shapepose/categories.py
      - src/shapepose/config.py
      - src/shapepose/data/crops.py
      - src/shapepose/data/instances.py
      - src/shapepose/data/matfile.py
      - src/shapepose/data/meshes.py
      - src/shapepose/data/objectnet3d.py
      - src/shapepose/data/pascal3d.py
      - src/shapepose/data/prepared.py
      - src/shapepose/geometry/rotations.py
      - src/shapepose/parallel.py
      - ${data.root}
      - data/synth_shifted
    params:
      - data
      - prepare
      - synth.shifted_images
    outs:
      - data/prepared/instances.parquet
      - data/prepared/crops.npy
      - data/prepared/cad
      - data/prepared/shifted
    metrics:
      - metrics/prepare.json:
          cache: false

  voxelize:
    cmd: python stages/voxelize.py
    deps:
      - stages/voxelize.py
      - src/shapepose/atomic.py
      - src/shapepose/categories.py
      - src/shapepose/config.py
      - src/shapepose/data/matfile.py
      - src/shapepose/data/meshes.py
      - src/shapepose/data/voxels.py
      - src/shapepose/runtime.py
      - data/prepared/cad
    params:
      - voxelize
      - device.workers
    outs:
      - data/voxels
      - reports/figures/voxels.png:
          cache: false

  rotation_bins:
    foreach: ${bins.sizes}
    do:
      cmd: python stages/rotation_bins.py ${item}
      deps:
        - stages/rotation_bins.py
        - src/shapepose/atomic.py
        - src/shapepose/categories.py
        - src/shapepose/config.py
        - src/shapepose/geometry/rotations.py
        - src/shapepose/geometry/so3_grid.py
      params:
        - bins.method
        - seed
      outs:
        - data/bins/so3_${item}.npy
      metrics:
        - metrics/bins/${item}.json:
            cache: false

  train_embedding:
    foreach: ${embedding.kinds}
    do:
      cmd: python stages/train_embedding.py ${item}
      deps:
        - stages/train_embedding.py
        - src/shapepose/atomic.py
        - src/shapepose/categories.py
        - src/shapepose/checkpoint.py
        - src/shapepose/config.py
        - src/shapepose/data/voxels.py
        - src/shapepose/distributed.py
        - src/shapepose/geometry/bins.py
        - src/shapepose/geometry/pose_error.py
        - src/shapepose/geometry/rotations.py
        - src/shapepose/geometry/so3_grid.py
        - src/shapepose/losses.py
        - src/shapepose/models/embedding.py
        - src/shapepose/runtime.py
        - src/shapepose/train/embedding.py
        - src/shapepose/train/epoch_log.py
        - src/shapepose/train/schedule.py
        - data/voxels
        - data/bins/so3_${embedding.bins}.npy
      params:
        - seed
        - embedding
        - bins.alpha
        - bins.beta_deg
        - bins.bce_reduction
        - device
      outs:
        - models/embedding/${item}
      metrics:
        - metrics/embedding/${item}.json:
            cache: false
      plots:
        - metrics/train/embedding/${item}:
            cache: false
        - reports/figures/pose_independence_${item}.png:
            cache: false

  embed_targets:
    foreach: ${embedding.kinds}
    do:
      cmd: python stages/embed_targets.py ${item}
      deps:
        - stages/embed_targets.py
        - src/shapepose/atomic.py
        - src/shapepose/categories.py
        - src/shapepose/checkpoint.py
        - src/shapepose/config.py
        - src/shapepose/data/instances.py
        - src/shapepose/data/matfile.py
        - src/shapepose/data/targets.py
        - src/shapepose/data/voxels.py
        - src/shapepose/distributed.py
        - src/shapepose/geometry/bins.py
        - src/shapepose/geometry/pose_error.py
        - src/shapepose/geometry/rotations.py
        - src/shapepose/geometry/so3_grid.py
        - src/shapepose/losses.py
        - src/shapepose/models/embedding.py
        - src/shapepose/parallel.py
        - src/shapepose/runtime.py
        - src/shapepose/train/embedding.py
        - src/shapepose/train/epoch_log.py
        - src/shapepose/train/schedule.py
        - models/embedding/${item}
        - data/voxels
        - data/prepared/instances.parquet
      params:
        - seed
        - embedding.database_rotations
        - device.workers
      outs:
        - data/targets/${item}

  pretrain:
    cmd: python stages/pretrain.py
    deps:
      - stages/pretrain.py
      - src/shapepose/atomic.py
      - src/shapepose/categories.py
      - src/shapepose/checkpoint.py
      - src/shapepose/config.py
      - src/shapepose/data/augment.py
      - src/shapepose/data/crops.py
      - src/shapepose/data/instances.py
      - src/shapepose/data/matfile.py
      - src/shapepose/data/meshes.py
      - src/shapepose/data/prepared.py
      - src/shapepose/data/targets.py
      - src/shapepose/distributed.py
      - src/shapepose/geometry/bins.py
      - src/shapepose/geometry/camera.py
      - src/shapepose/geometry/rotations.py
      - src/shapepose/geometry/so3_grid.py
      - src/shapepose/losses.py
      - src/shapepose/models/regression.py
      - src/shapepose/models/window_conv.py
      - src/shapepose/parallel.py
      - src/shapepose/runtime.py
      - src/shapepose/train/batches.py
      - src/shapepose/train/epoch_log.py
      - src/shapepose/train/pretrain.py
      - src/shapepose/train/schedule.py
      - data/prepared/instances.parquet
      - data/prepared/crops.npy
      - data/prepared/cad
    params:
      - seed
      - pretrain
      - regressor.backbone
      - regressor.image_size
      - regressor.jitter
      - regressor.blur_p
      - regressor.val_fraction
      - regressor.pretrained_weights
      - device
    outs:
      - models/pretrain
    plots:
      - metrics/train/pretrain:
          cache: false

  train_regressor:
    foreach: ${variants}
    do:
      cmd: python stages/train_regressor.py ${key}
      deps:
        - stages/train_regressor.py
        - src/shapepose/atomic.py
        - src/shapepose/categories.py
        - src/shapepose/checkpoint.py
        - src/shapepose/config.py
        - src/shapepose/data/augment.py
        - src/shapepose/data/crops.py
        - src/shapepose/data/instances.py
        - src/shapepose/data/matfile.py
        - src/shapepose/data/meshes.py
        - src/shapepose/data/prepared.py
        - src/shapepose/data/targets.py
        - src/shapepose/decoding.py
        - src/shapepose/distributed.py
        - src/shapepose/geometry
        - src/shapepose/losses.py
        - src/shapepose/models/regression.py
        - src/shapepose/models/window_conv.py
        - src/shapepose/parallel.py
        - src/shapepose/retrieval_index.py
        - src/shapepose/retrieval_metric.py
        - src/shapepose/runtime.py
        - src/shapepose/train/batches.py
        - src/shapepose/train/epoch_log.py
        - src/shapepose/train/pretrain.py
        - src/shapepose/train/regressor.py
        - src/shapepose/train/schedule.py
        - data/prepared/instances.parquet
        - data/prepared/crops.npy
        - data/prepared/cad
        - data/bins/so3_${item.bins}.npy
        - ${item.targets}
        - models/pretrain
      params:
        - seed
        - variants.${key}
        - regressor
        - pretrain.epochs
        - prepare
        - embedding.dim
        - bins.alpha
        - bins.beta_deg
        - bins.bce_reduction
        - device
      outs:
        - models/regressor/${key}
      plots:
        - metrics/train/regressor/${key}:
            cache: false

  evaluate:
    foreach: ${variants}
    do:
      cmd: python stages/evaluate.py ${key}
      deps:
        - stages/evaluate.py
        - src/shapepose/atomic.py
        - src/shapepose/categories.py
        - src/shapepose/checkpoint.py
        - src/shapepose/config.py
        - src/shapepose/data/augment.py
        - src/shapepose/data/crops.py
        - src/shapepose/data/instances.py
        - src/shapepose/data/matfile.py
        - src/shapepose/data/meshes.py
        - src/shapepose/data/prepared.py
        - src/shapepose/decoding.py
        - src/shapepose/evaluation
        - src/shapepose/geometry
        - src/shapepose/models/regression.py
        - src/shapepose/models/window_conv.py
        - src/shapepose/parallel.py
        - src/shapepose/retrieval_index.py
        - src/shapepose/retrieval_metric.py
        - src/shapepose/runtime.py
        - models/regressor/${key}
        - data/prepared/instances.parquet
        - data/prepared/crops.npy
        - data/prepared/cad
        - data/prepared/shifted
      params:
        - variants.${key}
        - data.categories
        - data.name
        - regressor.batch_size
        - retrieval
        - device.precision
        - device.workers
      outs:
        - data/eval/${key}
      metrics:
        - metrics/eval/${key}.json:
            cache: false
      plots:
        - metrics/eval/cdf/${key}.csv:
            cache: false
            x: error_deg
            y: fraction

  report:
    cmd: python stages/report.py
    deps:
      - stages/report.py
      - src/shapepose/atomic.py
      - src/shapepose/categories.py
      - src/shapepose/config.py
      - src/shapepose/data/instances.py
      - src/shapepose/data/matfile.py
      - src/shapepose/data/meshes.py
      - src/shapepose/data/targets.py
      - src/shapepose/geometry/camera.py
      - src/shapepose/geometry/pose_error.py
      - src/shapepose/geometry/rotations.py
      - src/shapepose/parallel.py
      - src/shapepose/reporting/figures.py
      - src/shapepose/reporting/published.py
      - src/shapepose/reporting/tables.py
      - src/shapepose/synth/render.py
      - ${data.root}
      - metrics/eval
      - metrics/embedding
      - metrics/bins
      - metrics/train
      - data/eval
      - data/targets
      - data/prepared
    params:
      - variants
      - report
      - data.name
      - data.root
    outs:
      - reports/tables:
          cache: false
      - reports/figures/qualitative.png:
          cache: false
      - reports/figures/failures_pose.png:
          cache: false
      - reports/figures/failures_retrieval.png:
          cache: false
      - reports/figures/error_cdf.png:
          cache: false
      - reports/figures/embedding_space.png:
          cache: false
      - reports/figures/training_curves.png:
          cache: false

# `dvc plots show` / `dvc plots diff REV`: the error CDFs; the stages' plots add the DVCLive
# training curves of every variant and network.
plots:
  - metrics/eval/cdf:
      template: linear
      x: error_deg
      y: fraction
      title: Rotation error CDF (default test set)
