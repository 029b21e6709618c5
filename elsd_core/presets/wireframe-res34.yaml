# The paper's main model (Table 1, ELSD-Res34): ResNet34 U-Net, 512 input, 170 epochs,
# lr / 10 at epochs 100 and 150. Train the detector first, then jointly (supplementary).
model:
  preset: res34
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
