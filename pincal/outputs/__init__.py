"""What leaves the tool: tables, reports, result JSON, calibrated URDF, viewer.

Everything here reads a calibration result; the command line writes it in one transaction.
"""
