"""What pdem measures on runs: the angle of repose of a pile and the calibration table."""
