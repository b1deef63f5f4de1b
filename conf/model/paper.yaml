# The paper's decoder: 12 x 512 fully connected, BatchNorm, ReLU, dropout 0.2, tanh.
preset: paper
layers: 12
width: 512
norm: batch
dropout: 0.2
dropout_layers: 12
skip: []
dropout_impl: fast  # fast: numpy SFC64 mask bytes (ngmodel/speed.py) | torch: nn.Dropout
