"""Training the 3D networks: synthetic data (``synthetic/``, ``sequences``), the training loop (``train``) and the
run that produced the shipped weights (``default_run``). Inference never imports this package: it reads the
weights file through ``voxeltrack.checkpoint``."""
