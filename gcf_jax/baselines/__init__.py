"""Baselines the paper compares GCF with, trained by the same `gcf.fit`."""

from .mlp import MLPField as MLPField, MLPLoss as MLPLoss, fit_mlp as fit_mlp
