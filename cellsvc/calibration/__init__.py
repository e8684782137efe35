"""Commissioning in the real cell (pure core, no DB): measured TCP and BASE frames
(KUKA 4-point / ABC 2-point / 3-point and least squares), the part registered from touched
points (robust point-to-plane ICP on its mesh), the measurement files (CSV of E6POS or
joint values, mm/deg) and the misplacement robustness of a planned motion.
"""

from cellsvc.calibration.frames import base_3point, base_least_squares, tcp_4point, tcp_abc_2point
from cellsvc.calibration.registration import RegistrationOptions, register_part
from cellsvc.calibration.results import CalibrationResult, Conditioning, Verdict

__all__ = ["CalibrationResult", "Conditioning", "RegistrationOptions", "Verdict",
           "base_3point", "base_least_squares", "register_part", "tcp_4point",
           "tcp_abc_2point"]
