"""Estimation service: a multi-target EKF tracker turning Detections into Tracks (pure ``step``)."""
