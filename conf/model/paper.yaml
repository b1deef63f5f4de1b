# The paper's decoder: 12 x 512 fully connected, BatchNorm, ReLU, dropout 0.2, tanh.
preset: paper
layers: 12
width: 512
norm: batch
dropout: 0.2
dropout_layers: 12
skip: []
dropout_impl: torch  # nn.Dropout, exactly p; fast: FastDropout (CPU only, p to a multiple of 1/256)
