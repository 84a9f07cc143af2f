# @package _global_
# A few steps of everything: the whole `dvc repro` in about 3 minutes on 2 CPU cores (used by tests).
# Two CAD models per category (24, against PASCAL3D+'s 79): what a smoke stage does beyond its start-up
# scales with the database (voxelize, embed_targets, evaluate's retrieval, report), and two still leave
# retrieval a choice within each category.
profile: smoke
# One thread a stage: `make repro` runs two stages side by side on the two cores (scripts/repro.py).
device: {precision: auto, workers: 1}
synth: {train_images: 60, test_images: 30, width: 160, height: 120, max_objects: 2, cad_scale: 1,
        models_per_category: 2, train_look: randomized, shifted_images: 24}
prepare: {crop_size: 48, crop_margin: 0.15}
bins: {bce_reduction: sum}
embedding: {epochs: 1, samples_per_epoch: 256, batch_size: 64, eval_samples: 256, lr: 3.0e-3,
            schedule: onecycle, dropout: false, database_rotations: 4, pose_hidden: 512}
pretrain: {epochs: 1, batch_size: 32, lr: 2.0e-3, schedule: onecycle, weight_decay: 0.05}
regressor: {backbone: resnet10s4, image_size: 32, epochs: 1, batch_size: 32, lr: 2.0e-3, schedule: onecycle,
            weight_decay: 0.05, loss_weights: {embed: 10.0}}
