# Real-image fine-tuning of the tiny network (the default model's recipe since model v5):
# the 41 labelled YorkUrban training photos of `data.root` outside `data.holdout`, each
# several times per epoch, mixed with synthetic scenes (a Wireframe-form folder written by
# `elsd synth wireframe`) so that a few dozen photos are not overfitted; random 256x256
# crops of each image resized to a longer side of 384 (aspect kept), the scale the model
# sees at inference; validation and best.pt on the 10 held-out York photos, scored like
# `elsd eval`. Set `init_from` to a trained tiny checkpoint. docs/model-card.md has the
# exact commands.
model:
  preset: tiny
  input_size: 384
  keep_aspect: true
  length_norm: 128
data:
  dataset: york
  root: ../shared/york-train
  holdout: [P1020831, P1020867, P1030001, P1040811, P1040818, P1040826, P1080005, P1080023,
            P1080049, P1080091]
  repeat: 8
  mix_dataset: wireframe
  mix_root: data/synth-mix
  mix_length: 160
  crop: 256
  clutter: 0.3
  workers: 2
optim:
  lr: 0.0005
  batch_size: 16
  epochs: 20
  milestones: [15]
loss:
  reg_radius: 1
  w_angle_line: 100.0
descriptor_from_epoch: 0
val_refine: true
