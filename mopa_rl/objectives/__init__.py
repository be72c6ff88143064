"""Training objectives (TorchRL LossModules): coupled conditional flow matching."""
