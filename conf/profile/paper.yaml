# @package _global_
# The paper's hyperparameters (224 px, ResNet50, 100 epochs, 10k samples/epoch): for a GPU.
profile: paper
device: {precision: auto, workers: 8}
synth: {train_images: 16000, test_images: 3000, width: 480, height: 360, max_objects: 3, cad_scale: 1,
        models_per_category: null, train_look: randomized, shifted_images: 1000}
prepare: {crop_size: 256, crop_margin: 0.15}
embedding: {epochs: 100, samples_per_epoch: 10000, batch_size: 64, eval_samples: 5000}
regressor: {backbone: resnet50, image_size: 224, epochs: 100, batch_size: 64}
