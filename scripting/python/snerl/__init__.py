"""snerl: semantic-aware neural radiance fields for reinforcement learning.

The numerical engine is Rust (``snerl._snerl``); this package holds the environments,
data tools, recipes' building blocks and the ``snerl`` command line.
"""

__version__ = "0.1.0"
