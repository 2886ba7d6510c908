"""Ceilmark SLAM: EKF and UKF over [x, y, heading, landmarks...] with the ceiling corners
as landmarks (motion, observation, filters, data association, consistency metrics, the
2017 thesis's scenario and simulated experiment, image sequences and runs over them)."""
