"""ctendo calibration."""
