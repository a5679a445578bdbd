"""Expert labels: a teacher solves instances and subsets, CPU workers write the shards."""
