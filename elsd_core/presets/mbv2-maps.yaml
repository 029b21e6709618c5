# The mbv2 network with M-LSD's 16 output maps appended to its feature (model.mlsd_maps):
# ELSD's heads read the teacher's line centres and endpoint displacements beside its
# decoder features, and learn ELSD's maps from the same labels as mbv2-distill (M-LSD's
# lines on real photos under homographic adaptation, and the hand-labelled YorkUrban
# training photos outside data.holdout). The encoder, decoder and M-LSD's output layer
# keep M-LSD's weights (init_backbone, train_parts=heads). docs/training.md has the
# commands.
model:
  preset: mbv2
  mlsd_maps: true
  feature_channels: 80
  input_size: 448
  keep_aspect: true
  length_norm: 128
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
  epochs: 12
  milestones: [9]
loss:
  reg_radius: 1
  w_angle_line: 100.0
init_backbone: ../shared/teachers/mlsd/mlsd_tiny_512_retrained.pth
train_parts: heads  # the backbone keeps M-LSD's weights
descriptor_from_epoch: 0
val_refine: true
