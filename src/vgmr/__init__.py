"""vgmr: value-guided multi-path reflection for VLM policy optimisation."""

from vgmr.progress import settle_library_bars

__version__ = "0.1.0"

settle_library_bars()  # before any submodule imports transformers
