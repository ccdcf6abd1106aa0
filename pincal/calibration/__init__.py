"""A calibration from measurements, in named steps, and its pipeline.

The identification (analysis, solve, release, workspace prior, uncertainty, statistics), its
result, the choice of model by cross-validation and the one call from files to a result.
"""
