# Distillation of M-LSD into ELSD's mbv2 network: the MobileNetV2 encoder and M-LSD decoder
# start from M-LSD's public PyTorch weights (init_backbone; Apache-2.0, trained by their
# authors on 5,000 labelled Wireframe photos); ELSD's heads and descriptor branch learn
# from lines that M-LSD gives on real photos (`elsd pseudo-label --teacher`, homographic
# adaptation over 10 views each), mixed with the hand-labelled YorkUrban training photos
# outside data.holdout. Random 256x256 crops of each image resized to a longer side of
# 448 (aspect kept), the scale the model sees at inference. The backbone stays as M-LSD
# trained it; validation on the 10 held-out York photos (with the refinement) is logged,
# and the packaged model is last.pt, chosen by no score. docs/training.md has the commands.
model:
  preset: mbv2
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
  lr: 0.001
  batch_size: 8
  epochs: 16
  milestones: [12]
loss:
  reg_radius: 1
  w_angle_line: 100.0
init_backbone: ../shared/teachers/mlsd/mlsd_tiny_512_retrained.pth
train_parts: heads  # the backbone keeps M-LSD's weights
descriptor_from_epoch: 0
val_refine: true
