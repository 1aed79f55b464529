"""Administration: API keys, calibration of drift thresholds, the audit log."""
