# The default model's recipe: the CPU-sized network on synthetic scenes, with the denser
# regression supervision (3x3 midpoint blocks, line-pixel angles). The bundled checkpoint
# trained the detector first on a pre-rendered set of scenes, then the descriptor branch
# alone; docs/model-card.md gives the exact commands.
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
loss:
  reg_radius: 1
  w_angle_line: 100.0
descriptor_from_epoch: 0
