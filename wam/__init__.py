"""wam: world-action models and VLA policies (models, flow matching, training, merging, advantage)."""

__version__ = "0.1.0"
