"""The ITS executors: one process (`local`) or a Ray cluster (`coordinator`), the
shard planning they share, their checkpoints, and lower-layer pretraining runs."""
