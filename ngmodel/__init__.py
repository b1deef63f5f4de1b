"""ngmodel: the NeuralGrasps auto-decoder, trainer, evaluator and downstream tasks.

The learning half is built on top of ngdata's dataset store; see the README for its status.
"""

__version__ = "0.1.0"
