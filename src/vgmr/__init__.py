"""vgmr: value-guided multi-path reflection for VLM policy optimisation."""

__version__ = "0.1.0"
