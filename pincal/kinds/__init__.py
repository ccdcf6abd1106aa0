"""Measurement kinds: what each device measures, one module per kind.

A kind owns its file (reader and validation), its residual block and nuisance parameters,
its simulation and its rows for experiment design; :mod:`pincal.kinds.registry` finds them.
"""
