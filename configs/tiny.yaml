# A tiny configuration for tests: small frames, a narrow encoder and a small Bi-LSTM, so a training
# step takes milliseconds on a CPU. Keys as in configs/paper.yaml.
model:
  input_height: 64
  input_width: 128
  encoder_width: 0.0625         # channels 4, 8, 16, 16, 32, 32, 32, 32, 64
  encoder_conv6_1: false
  lstm_hidden: 16
  lstm_layers: 2
  lstm_dropout: 0.2
  head_dropout: 0.2
  head_hidden: 16
  seed: 7
data:
  root: data/tiny               # rendered by the tests
  train: [00]
  validate: [01]
  test: [02]
  steps: 3
  stride: 3
  batch: 2
  cache_frames: true
loss:
  rotation_weight: 100
optimizer:
  type: adagrad
  learning_rate: 0.01
  schedule: cosine              # so the tests (exact resume among them) run a schedule
  warmup_steps: 3
  final_fraction: 0.1
clip:
  max_norm: 1.0
  scope: all
