# The decoder the authors ran (DeepSDF's): 9 x 512 with weight norm, ReLU, dropout 0.2 on the
# first 8 layers, [z, xyz] concatenated again before layer 4, tanh.
preset: authors
layers: 9
width: 512
norm: weight
dropout: 0.2
dropout_layers: 8
skip: [4]
dropout_impl: torch  # nn.Dropout, exactly p; fast: FastDropout (CPU only, p to a multiple of 1/256)
