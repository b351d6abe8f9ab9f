"""What a sensor would deliver: tissue phantoms, forward model, simulated and replay sources, training."""
