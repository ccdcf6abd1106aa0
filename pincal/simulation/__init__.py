"""Simulation: synthetic measurements of a known truth.

Synthetic pose sets, any robot measured by any kind, and the paper's virtual testbed of raw
encoder and tracker logs.
"""
