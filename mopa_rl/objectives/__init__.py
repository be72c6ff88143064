"""Training objectives (TorchRL LossModules): coupled conditional flow matching."""

from mopa_rl.objectives.flow_matching import CoupledFlowMatchingLoss

__all__ = ["CoupledFlowMatchingLoss"]
