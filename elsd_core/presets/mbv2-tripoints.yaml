# The mbv2 network with M-LSD's own line maps as its detector (model.detector_heads:
# tripoints, elsd_core.model.tripoints): encoder, decoder and output layer start from
# M-LSD's public weights (init_backbone; Apache-2.0), so the network detects as M-LSD does
# before any training; ELSD's descriptor branch learns on homographic pairs of M-LSD-labelled
# real photos and the hand-labelled YorkUrban training photos outside data.holdout
# (train_parts: descriptor keeps the detector as it is). docs/training.md has the commands.
model:
  preset: mbv2
  mlsd_maps: true
  feature_channels: 80
  detector_heads: tripoints
  input_size: 512
  keep_aspect: true
  length_norm: 128
  decode:
    threshold: 0.05
    max_lines: 500
    nms_kernel: 3
    centerness_power: 0.0
    min_length: 5.0
    refine:
      enabled: false
data:
  dataset: wireframe
  root: data/teacher-labels
  repeat: 4
  mix_dataset: york
  mix_root: ../shared/york-train
  mix_length: 48
  holdout: [P1020831, P1020867, P1030001, P1040811, P1040818, P1040826, P1080005, P1080023,
            P1080049, P1080091]
  val_dataset: york
  val_root: ../shared/york-train
  crop: 256
  workers: 1
optim:
  lr: 0.002
  batch_size: 8
  epochs: 8
  milestones: [6]
init_backbone: ../shared/teachers/mlsd/mlsd_tiny_512_retrained.pth
train_parts: descriptor
descriptor_from_epoch: 0
val_every: 0
