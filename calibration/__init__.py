"""Fundamental-diagram calibration: trajectory and aggregated readers (readers), Edie's generalized
definitions on a space-time grid (edie), robust three-parameter FD fit (fit) and the calibration job
and result file (calibrate). See docs/calibration.md.

Submodules are imported explicitly (``from calibration.edie import edie_fields``) so that the SUMO
sensing, which needs only numpy, does not pay for pandas or scipy.
"""
