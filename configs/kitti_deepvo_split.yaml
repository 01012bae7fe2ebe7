# DeepVO's split (Wang et al. 2017) on renders along the real KITTI trajectories: train 00, 01, 02,
# 08 and 09, test 03, 04, 05, 06, 07 and 10, scored as the devkit scores them, without alignment
# (SPLIT=deepvo scripts/kitti_trajectories.sh --train POSES_DIR). Everything else is
# configs/kitti_split.yaml's (tests/test_model.cpp keeps them so): the three splits compare.
model:
  input_height: 64              # the paper: 192x640; the frames are rendered at this size
  input_width: 192
  encoder_width: 0.25           # FlowNetS channels x 1/4: 16, 32, 64, 64, 128, 128, 128, 128, 256
  encoder_conv6_1: false
  encoder_final_activation: true
  encoder_init: flownet         # flownet: FlowNetPytorch's kaiming normal (a = 0.1), biases 0; pytorch: nn.Conv2d's default
  lstm_hidden: 128              # the paper: 1000
  lstm_layers: 2
  lstm_dropout: 0.2
  head_dropout: 0.2
  head_hidden: 64
  standardize_pose: true        # the paper: false; the last layer predicts standardised motion (all outputs of order one)
  seed: 1
data:
  root: data/kitti-rendered
  train: [00, 01, 02, 08, 09]   # 15,960 pairs
  validate: [03, 04, 05, 06, 07, 10]      # not used for choosing a checkpoint (train.validate is off): they are the test
  test: [03, 04, 05, 06, 07, 10]
  steps: 5                      # T
  stride: 5
  batch: 4
  shuffle: true
  prefetch: 4
  cache_frames: false           # decoding a 192x64 PNG costs far less than a step; caching 14,000 frames would take 2 GB
  stats_every: 5
train:
  epochs: 4                     # as configs/kitti_split.yaml, so that the splits compare
  time_budget_minutes: 90       # a safety net; the run is sized by epochs, so a rerun repeats it exactly
  checkpoint_every: 200
  validate: false               # the split has no validation sequences; last.h5 is the result
  inference_window: 5           # pairs per forward pass when predicting whole sequences (0 here means T)
loss:
  rotation_weight: 1000         # the paper (after DeepVO): 100; measured here, 100 left rotation unlearnt (r_rel 40 vs 28 deg/100 m after 2 epochs)
optimizer:
  type: adam                    # the paper: Adagrad 0.001 (from pretrained FlowNet weights); from scratch Adam converges in the budget
  learning_rate: 0.0001         # measured: at 0.001 the encoder (no batch norm) collapses to a constant output
  schedule: cosine              # down to final_fraction x learning_rate at the last step
  final_fraction: 0.1
clip:
  max_norm: 5.0
  scope: all

gemm:
  backend: auto                 # the host's OpenBLAS on a CPU device, CLBlast on any other (or: clblast, host)
