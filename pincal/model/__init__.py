"""The robot model: robots, parameters, presets and the calibration model.

URDF robots with mimic joints and their non-mimic twin, parameters as data (targets and
elementary motions), presets, placement chains, configurations and the calibration model
(predicted frames and their twists, evaluated in a workspace).
"""
