# @package _global_
# Large CAD databases (paper §3.1, issue 13): 50 procedural models per category (600 in all, so that
# a classifier sees about 5 training objects per model), sized for CPU. `make sweep-large` runs it
# (scripts/large_cad_sweep.py): ce against triplet at 79 and 600 models, full-b32 only, into
# experiments/large_cad/, and writes reports/large_cad.md. Not a `dvc repro` profile for all variants.
profile: large
device: {precision: auto, workers: 2}
synth: {train_images: 2400, test_images: 600, width: 256, height: 192, max_objects: 3, cad_scale: 1,
        models_per_category: 50, train_look: randomized, shifted_images: 0}
prepare: {crop_size: 80, crop_margin: 0.15}
bins: {bce_reduction: sum}
embedding: {epochs: 5, samples_per_epoch: 4000, batch_size: 64, eval_samples: 1200, lr: 3.0e-3,
            schedule: onecycle, dropout: false}
pretrain: {epochs: 0, batch_size: 64, lr: 2.0e-3, schedule: onecycle, weight_decay: 0.05}
regressor: {backbone: resnet10s, image_size: 64, epochs: 8, batch_size: 64, lr: 2.0e-3, schedule: onecycle,
            weight_decay: 0.05, loss_weights: {embed: 10.0}}
