"""Training: the generic resumable loop (`loop.fit`) and the paper's stages."""
