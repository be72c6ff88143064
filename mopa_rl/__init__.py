"""mopa-rl: TorchRL-based closed-loop learning for coordinated mobile manipulation (MoPA)."""

__version__ = "0.1.0"
