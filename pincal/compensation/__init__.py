"""Compensation: corrected commands for controllers that keep their nominal kinematics.

Inverse kinematics of the measured frame under any parameter values, corrected joint
configurations and Cartesian targets.
"""
