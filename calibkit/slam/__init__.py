"""Ceilmark SLAM: EKF and UKF over [x, y, heading, landmarks...] with the ceiling corners
as landmarks (motion, observation, filters, data association, consistency metrics, the
seed's experiment and image sequences)."""
