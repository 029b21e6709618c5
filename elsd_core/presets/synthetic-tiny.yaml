# The default model's recipe: the CPU-sized network on the synthetic engine, detector
# and descriptor trained jointly on homography pairs. The bundled preliminary checkpoint
# ran a shortened version of it (docs/model-card.md gives the exact commands).
model:
  preset: tiny
data:
  dataset: synthetic
  train_length: 2000
  val_length: 64
  workers: 2
optim:
  lr: 0.001
  batch_size: 16
  epochs: 60
  milestones: [40, 52]
descriptor_from_epoch: 0
