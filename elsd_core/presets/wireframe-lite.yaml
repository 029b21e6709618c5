# ELSD-Lite (Table 1): 256 input with one more decoder block, 256x256 heads.
model:
  preset: lite
data:
  dataset: wireframe
  root: data/wireframe
  workers: 8
optim:
  lr: 0.001
  weight_decay: 0.00001
  batch_size: 16
  epochs: 170
  milestones: [100, 150]
descriptor_from_epoch: 100
