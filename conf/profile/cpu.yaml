# @package _global_
# The default: the whole pipeline, all variants, budgeted at 30 minutes on 2 CPU cores; the measured times per host are in the README (Per-stage wall times).
profile: cpu
# One thread a stage: `make repro` runs two stages side by side on the two cores (scripts/repro.py).
device: {precision: auto, workers: 1}
synth: {train_images: 20000, test_images: 900, width: 320, height: 240, max_objects: 3, cad_scale: 1,
        models_per_category: null, train_look: randomized, shifted_images: 600}
prepare: {crop_size: 80, crop_margin: 0.15}
bins: {bce_reduction: sum}
embedding: {epochs: 30, samples_per_epoch: 5000, batch_size: 64, eval_samples: 2000, eval_every: 10,
            lr: 3.0e-3, schedule: onecycle, dropout: false, database_rotations: 32,
            pose_hidden: 512}
pretrain: {epochs: 8, batch_size: 64, lr: 2.0e-3, schedule: onecycle, weight_decay: 0.05}
regressor: {backbone: resnet10s4, image_size: 64, epochs: 3, batch_size: 64, lr: 2.0e-3, schedule: onecycle,
            weight_decay: 0.05, loss_weights: {embed: 5.0}}
