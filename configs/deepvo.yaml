# DeepVO (Wang et al., ICRA 2017), the paper's Table 2 comparison, on the same data, loss and
# optimizer as configs/paper.yaml: the FlowNetS encoder with batch norm after each convolution
# (FlowNetS-BN: convolutions without bias, pretrained weights load with their batch norm kept,
# scripts/convert_flownet.py --keep-batch-norm), a 2-layer unidirectional LSTM of 1000 units and one
# linear layer to the pose. Needs a GPU (about 150 million parameters at 192x640).
model:
  frame_channels: 3             # RGB frames; two are stacked into 6 channels per pair
  input_height: 192             # frames are resized to input_height x input_width
  input_width: 640
  encoder_width: 1.0            # channel multiplier of the FlowNetS encoder (1 = Table 1's widths)
  encoder_conv6_1: false        # FlowNetS's conv6_1 after conv6 (Table 1 stops at conv6)
  encoder_final_activation: true  # LeakyReLU(0.1) after the last conv, as FlowNetS
  encoder_batch_norm: true      # FlowNetS-BN: conv (no bias) -> batch norm -> LeakyReLU, norms named conv*.1
  encoder_init: flownet         # flownet: FlowNetPytorch's kaiming normal (a = 0.1), biases 0; pytorch: nn.Conv2d's default
  lstm_hidden: 1000             # units
  lstm_layers: 2
  lstm_bidirectional: false     # DeepVO's LSTM runs forward in time only
  lstm_dropout: 0.5             # between the LSTM layers
  head_dropout: 0.5             # on the LSTM's output, before the linear layer
  head_hidden: 0                # 0: one linear layer, 1000 -> 6
  standardize_pose: false       # true: the last layer predicts standardised motion, pose = mean + std * output, with
                                # the training split's per-component statistics (stored in checkpoints); the paper does not
  seed: 1                       # parameter initialisation
data:
  root: data/kitti              # the KITTI odometry folder: sequences/XX/image_2/*.png and poses/XX.txt
  camera: image_2               # the left colour camera
  train: [00, 02, 04, 06, 08, 10]    # the paper's split
  validate: [03, 05, 07, 09]
  test: "11-21"                 # no ground truth: prediction only
  steps: 6                      # T: frame pairs per window (T+1 frames through the Bi-LSTM)
  stride: 6                     # frames between window starts; = steps covers every pair once per epoch
  batch: 1                      # windows per training step
  shuffle: true                 # windows in a seeded random order each epoch
  prefetch: 4                   # batches decoded ahead on a background thread
  cache_frames: false           # keep preprocessed frames in memory (for small inputs only)
  stats_every: 5                # normalisation statistics from every 5th training frame
loss:
  rotation_weight: 100          # w of equation 5: |t_hat - t|^2 + w |phi_hat - phi|^2
optimizer:
  type: adagrad                 # adagrad | adam | sgd
  learning_rate: 0.001
  weight_decay: 0.0             # L2, added to the gradient
  lr_decay: 0.0                 # Adagrad: lr / (1 + (step - 1) * lr_decay)
  initial_accumulator: 0.0      # Adagrad: starting value of the sum of squares
  adagrad_eps: 1.0e-10
  schedule: constant            # constant | cosine: from learning_rate down to final_fraction x it over all the epochs
  warmup_steps: 0               # linear warm-up from 0 over this many steps (either schedule)
  final_fraction: 0.0           # cosine: the rate at the last step, as a fraction of learning_rate
clip:
  max_norm: 1.0                 # global L2 norm; 0 turns clipping off
  scope: lstm                   # lstm: the LSTM's gradients (as configs/paper.yaml); all: every parameter

gemm:
  backend: auto                 # the host's OpenBLAS on a CPU device, CLBlast on any other (or: clblast, host)
