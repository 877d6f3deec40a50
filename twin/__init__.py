"""The shared discrete loop, lockstep twin, divergence monitor, MCAP log, meshcat, CLI."""
