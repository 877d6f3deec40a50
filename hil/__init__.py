"""Rig signals and wire protocol: encoder/ADC/DAC models, UDP adapter, rig emulator."""
