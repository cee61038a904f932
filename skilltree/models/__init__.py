"""Neural models: the soft decision tree and the VQ skill model."""
