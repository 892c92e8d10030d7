"""The sensor catalogue: datasheet facts of the common spinning lidars, one entry a model.

A :class:`Sensor` is what a model's data sheet and its driver's calibration file say: the
lasers' elevations in firing order, firings per turn at its rate, the firing period, the range
limits and the pcap decoder that reads its packets. It is not a rig (one unit as mounted on one
vehicle: :mod:`jaxfault.rig`) and not a simulated unit (:class:`jaxfault.sim.SensorConfig`
builds on it with a mount and imperfections). Ring recovery matches found cones to these
tables; the simulator, the stream CLI and the rig take their sensor keys from here.

Each elevation table below is read from a public calibration file (the source is named above
it): tier4/nebula's Hesai and RoboSense calibration files, a Velodyne driver's VLS-128
parameters (radians there), one unit's ``beam_altitude_angles`` from ouster-sdk's sample
metadata, and the Velodyne manuals. Individual units differ from these by a few hundredths of a
degree; ring recovery matches within a third of the local gap.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["CATALOGUE", "Sensor", "by_name", "get_sensor", "sensor_keys"]

# HDL-32E manual: elevation of laser id 0..31 in firing order, degrees. Two interleaved banks:
# even ids -30.67 .. -10.67, odd ids -9.33 .. +10.67, steps of 4/3 degree.
HDL32E = (
    -30.67, -9.33, -29.33, -8.00, -28.00, -6.67, -26.67, -5.33,
    -25.33, -4.00, -24.00, -2.67, -22.67, -1.33, -21.33, 0.00,
    -20.00, 1.33, -18.67, 2.67, -17.33, 4.00, -16.00, 5.33,
    -14.67, 6.67, -13.33, 8.00, -12.00, 9.33, -10.67, 10.67,
)  # fmt: skip
# VLP-16 manual: 2-degree steps, interleaved.
VLP16 = (-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15)
# VLP-32C manual (laser id order): dense near the horizon, sparse below.
VLP32C = (
    -25.0, -1.0, -1.667, -15.639, -11.31, 0.0, -0.667, -8.843,
    -7.254, 0.333, -0.333, -6.148, -5.333, 1.333, 0.667, -4.0,
    -4.667, 1.667, 1.0, -3.667, -3.333, 3.333, 2.333, -2.667,
    -3.0, 7.0, 4.667, -2.333, -2.0, 15.0, 10.333, -1.333,
)  # fmt: skip
# HDL-64E S2 (a factory db.xml, laser id order): upper block +5 .. -11 deg, lower -11 .. -25.
HDL64E = (
    -8.77, -8.36, 2.49, 2.98, -7.78, -7.26, -10.86, -10.36,
    -6.86, -6.26, -9.82, -9.34, -2.59, -2.06, -5.67, -5.19,
    -1.59, -1.15, -4.70, -4.17, -0.57, -0.22, -3.71, -3.19,
    3.50, 4.00, 0.51, 0.98, 4.49, 4.97, 1.45, 1.97,
    -22.73, -22.36, -11.52, -10.95, -21.89, -21.31, -24.85, -24.42,
    -20.86, -20.12, -23.85, -23.18, -16.55, -16.11, -19.57, -19.19,
    -15.69, -15.18, -18.72, -18.22, -14.60, -14.08, -17.76, -17.11,
    -10.54, -9.99, -13.41, -12.97, -9.62, -9.07, -12.42, -12.07,
)  # fmt: skip
# Ouster OS1 data sheet: uniform spacing over the vertical field of view.
OS1_64 = tuple(float(v) for v in np.round(np.linspace(-21.2, 21.2, 64), 3))
OS1_128 = tuple(float(v) for v in np.round(np.linspace(-21.2, 21.2, 128), 3))

# source: umautobots/velodyne 364c499b2b808deee869b12f9b127be18f8f729e
# velodyne_pointcloud/params/VLS128.yaml
# note: ros-drivers/velodyne fork; VLS128.yaml not in index for ros-drivers/velodyne itself.
# vert_correction (rad) -> deg, laser_id 0..127 order
VLS128 = (
    -11.742, -1.99, 3.4, -5.29, -0.78, 4.61, -4.08, 1.31, -6.5, -1.11, 4.28, -4.41, 0.1, 6.48,
    -3.2, 2.19, -3.86, 1.53, -9.244, -1.77, 2.74, -5.95, -0.56, 4.83, -2.98, 2.41, -6.28, -0.89,
    3.62, -5.07, 0.32, 7.58, -0.34, 5.18, -3.64, 1.75, -25, -2.43, 2.96, -5.73, 0.54, 9.7,
    -2.76, 2.63, -7.65, -1.55, 3.84, -4.85, 3.18, -5.51, -0.12, 5.73, -4.3, 1.09, -16.042,
    -2.21, 4.06, -4.63, 0.76, 15, -3.42, 1.97, -6.85, -1.33, -5.62, -0.23, 5.43, -3.53, 0.98,
    -19.582, -2.32, 3.07, -4.74, 0.65, 11.75, -2.65, 1.86, -7.15, -1.44, 3.95, -2.1, 3.29, -5.4,
    -0.01, 4.5, -4.19, 1.2, -13.565, -1.22, 4.17, -4.52, 0.87, 6.08, -3.31, 2.08, -6.65, 1.42,
    -10.346, -1.88, 3.51, -6.06, -0.67, 4.72, -3.97, 2.3, -6.39, -1, 4.39, -5.18, 0.21, 6.98,
    -3.09, 4.98, -3.75, 1.64, -8.352, -2.54, 2.85, -5.84, -0.45, 8.43, -2.87, 2.52, -6.17,
    -1.66, 3.73, -4.96, 0.43
)  # fmt: skip

# source: tier4/nebula bc795d4328e523a8e0a8865dec35708a09634f4b
# nebula_hesai/nebula_decoders_hesai/calibration/Pandar64.csv
PANDAR64 = (
    14.9, 11.05, 8.077, 5.075, 3.058, 2.046, 1.878, 1.706, 1.54, 1.369, 1.202, 1.031, 0.864,
    0.693, 0.526, 0.355, 0.187, 0.018, -0.151, -0.319, -0.49, -0.657, -0.827, -0.995, -1.166,
    -1.333, -1.504, -1.67, -1.842, -2.01, -2.18, -2.347, -2.518, -2.682, -2.855, -3.022, -3.192,
    -3.357, -3.53, -3.694, -3.866, -4.032, -4.203, -4.367, -4.54, -4.702, -4.874, -5.039,
    -5.211, -5.373, -5.547, -5.708, -5.88, -6.043, -7.045, -8.041, -9.042, -10.027, -11.014,
    -11.988, -12.956, -13.912, -18.871, -24.879
)  # fmt: skip

# source: tier4/nebula 4907a10af41a389b4ce2a9c39a1db326b3116744
# nebula_hesai/calibration/Pandar128E4X.csv
# note: nebula name Pandar128E4X (= OT128)
PANDAR_OT128 = (
    15.139, 13.432, 11.919, 10.634, 9.967, 9.3, 8.621, 7.945, 7.595, 7.244, 6.905, 6.55, 6.193,
    5.843, 5.482, 5.116, 4.768, 4.402, 4.04, 3.68, 3.314, 2.94, 2.58, 2.203, 2.081, 1.967,
    1.844, 1.71, 1.596, 1.474, 1.333, 1.23, 1.109, 0.97, 0.856, 0.734, 0.597, 0.477, 0.361,
    0.217, 0.102, -0.012, -0.146, -0.272, -0.387, -0.522, -0.649, -0.757, -0.899, -1.018,
    -1.135, -1.272, -1.397, -1.512, -1.648, -1.777, -1.884, -2.028, -2.146, -2.261, -2.397,
    -2.526, -2.639, -2.775, -2.894, -3.016, -3.154, -3.271, -3.394, -3.534, -3.644, -3.768,
    -3.913, -4.022, -4.149, -4.285, -4.405, -4.52, -4.662, -4.777, -4.896, -5.043, -5.155,
    -5.272, -5.419, -5.539, -5.654, -5.806, -5.907, -6.288, -6.669, -7.039, -7.416, -7.794,
    -8.173, -8.546, -8.915, -9.295, -9.666, -10.041, -10.414, -10.785, -11.15, -11.521, -11.895,
    -12.26, -12.638, -12.992, -13.368, -13.727, -14.096, -14.451, -14.806, -15.167, -15.517,
    -15.881, -16.233, -16.585, -16.934, -17.288, -17.642, -18.332, -19.005, -19.665, -20.318,
    -21.598, -22.989, -24.71
)  # fmt: skip

# source: GreenDinoBV/GD-AWSIM-Labs 3c3239fde67e4a4818958c1f22d3b0da62bb9a18
# Assets/RGLUnityPlugin/Scripts/LidarModels/LaserArrayLibrary.cs (RGL HesaiQT128C2X)
# note: no Hesai calibration file of the QT128 was found; these are that simulator's
# nominal offsets, whose sign convention is positive-down (its XT32 and QT64 tables are
# nebula's negated), negated back, in ring-id order 1..128.
PANDAR_QT128 = (
    -52.627, -51.028, -49.515, -48.074, -46.695, -45.369, -44.09, -42.852, -41.651, -40.482,
    -39.343, -38.231, -37.143, -36.076, -35.03, -34.002, -32.992, -31.996, -31.015, -30.048,
    -29.093, -28.149, -27.216, -26.292, -25.378, -24.473, -23.575, -22.685, -21.802, -20.926,
    -20.056, -19.191, -18.331, -17.477, -16.627, -15.781, -14.94, -14.102, -13.268, -12.436,
    -11.608, -10.783, -9.96, -9.139, -8.32, -7.503, -6.688, -5.874, -5.061, -4.25, -3.439,
    -2.63, -1.82, -1.012, -0.203, 0.606, 1.414, 2.223, 3.033, 3.843, 4.654, 5.466, 6.279, 7.094,
    7.91, 8.728, 9.547, 10.369, 11.194, 12.02, 12.85, 13.683, 14.519, 15.359, 16.202, 17.05,
    17.902, 18.759, 19.621, 20.488, 21.362, 22.241, 23.128, 24.022, 24.923, 25.833, 26.751,
    27.679, 28.618, 29.567, 30.528, 31.502, 32.49, 33.493, 34.512, 35.549, 19.191, 20.056,
    20.926, 21.802, 22.685, 23.575, 24.473, 25.378, 26.292, 27.216, 28.149, 29.093, 30.048,
    31.015, 31.996, 32.992, 34.002, 35.03, 36.076, 37.143, 38.231, 39.343, 40.482, 41.651,
    42.852, 44.09, 45.369, 46.695, 48.074, 49.515, 51.028, 52.627
)  # fmt: skip

# source: tier4/nebula 9ea0c67ceda9f1e18daa98bfa1df9aec1a072311
# nebula_decoders/calibration/hesai/PandarXT16.csv
# note: azimuth column all 0
PANDAR_XT16 = (
    15, 13, 11, 9, 7, 5, 3, 1, -1, -3, -5, -7, -9, -11, -13, -15
)  # fmt: skip

# source: tier4/nebula bc795d4328e523a8e0a8865dec35708a09634f4b
# nebula_hesai/nebula_decoders_hesai/calibration/PandarXT32.csv
PANDAR_XT32 = (
    14.972, 13.952, 12.939, 11.931, 10.926, 9.922, 8.917, 7.917, 6.92, 5.92, 4.922, 3.925, 2.93,
    1.936, 0.945, -0.048, -1.04, -2.036, -3.029, -4.025, -5.02, -6.016, -7.014, -8.014, -9.011,
    -10.011, -11.006, -12.004, -12.996, -13.997, -15.005, -16.024
)  # fmt: skip

# source: tier4/nebula 4907a10af41a389b4ce2a9c39a1db326b3116744
# nebula_hesai/calibration/Pandar40P.csv
PANDAR40P = (
    14.794, 10.944, 7.971, 4.969, 2.952, 1.94, 1.6, 1.263, 0.925, 0.587, 0.249, -0.088, -0.425,
    -0.763, -1.101, -1.439, -1.776, -2.116, -2.453, -2.788, -3.128, -3.463, -3.8, -4.138,
    -4.473, -4.808, -5.145, -5.479, -5.814, -6.149, -7.151, -8.147, -9.148, -10.133, -11.12,
    -12.094, -13.062, -14.018, -18.977, -24.985
)  # fmt: skip

# source: tier4/nebula f54b9f3856ff244dad9e82d812edbc3f0164ec95
# nebula_decoders_base/calibration/hesai/PandarQT64.csv
# note: file lists laser 1 at -52.121 (lowest) ascending to +52.133; kept as read
PANDAR_QT64 = (
    -52.121, -49.785, -47.577, -45.477, -43.465, -41.528, -39.653, -37.831, -36.055, -34.32,
    -32.619, -30.95, -29.308, -27.69, -26.094, -24.517, -22.964, -21.42, -19.889, -18.372,
    -16.865, -15.368, -13.88, -12.399, -10.925, -9.457, -7.994, -6.535, -5.079, -3.626, -2.175,
    -0.725, 0.725, 2.175, 3.626, 5.079, 6.534, 7.993, 9.456, 10.923, 12.397, 13.877, 15.365,
    16.861, 18.368, 19.885, 21.415, 22.959, 24.524, 26.101, 27.697, 29.315, 30.957, 32.627,
    34.328, 36.064, 37.84, 39.662, 41.537, 43.475, 45.487, 47.587, 49.795, 52.133
)  # fmt: skip

# source: tier4/nebula c60082d5119e9041f1cb86d588e50b137f591c4d
# nebula_decoders/calibration/robosense/RobosenseBpearl.csv
# note: headerless 'elevation,azimuth' rows (RoboSense angle.csv style); 0..90 deg hemispherical
# FOV
RS_BPEARL = (
    2.31, 47.32, 5.12, 50.13, 7.93, 52.95, 10.74, 55.77, 13.55, 58.59, 16.35, 61.4, 19.16,
    64.21, 21.97, 67.03, 24.78, 69.83, 27.59, 72.64, 30.41, 75.44, 33.22, 78.25, 36.04, 81.06,
    38.86, 83.87, 41.68, 86.69, 44.5, 89.5
)  # fmt: skip

# source: tier4/nebula f7d3a6767d02b3013fbbdf2cb7cc2561f7670f85
# nebula_decoders/calibration/robosense/RobosenseRubyPlus.csv
# note: headerless 'elevation,azimuth,idx' rows; 3rd column appears to be the ring index (rank by
# elevation); file row order kept
RS_RUBY_PLUS = (
    -11.75, -10.36, -9.25, -8.35, -16.06, -25.05, -19.65, -13.58, -6.5, -6.39, -6.29, -6.2,
    -7.66, -7.16, -6.86, -6.65, -5.69, -5.59, -5.49, -5.39, -6.09, -5.99, -5.89, -5.79, -4.89,
    -4.79, -4.69, -4.59, -5.29, -5.19, -5.09, -4.98, -4.09, -3.99, -3.89, -3.79, -4.48, -4.39,
    -4.29, -4.19, -3.29, -3.19, -3.09, -2.99, -3.69, -3.59, -3.49, -3.39, -2.49, -2.39, -2.29,
    -2.19, -2.89, -2.79, -2.69, -2.59, -1.69, -1.59, -1.49, -1.39, -2.08, -1.99, -1.89, -1.79,
    -0.89, -0.79, -0.69, -0.58, -1.29, -1.19, -1.09, -0.99, -0.09, 0.01, 0.11, 0.21, -0.49,
    -0.39, -0.29, -0.19, 0.71, 0.81, 0.91, 1.01, 0.31, 0.41, 0.51, 0.61, 1.51, 1.61, 1.71, 1.81,
    1.11, 1.21, 1.31, 1.41, 2.31, 2.41, 2.51, 2.61, 1.91, 2.01, 2.1, 2.21, 3.11, 3.21, 3.31,
    3.41, 2.71, 2.81, 2.91, 3.01, 3.96, 4.16, 4.41, 4.71, 3.51, 3.61, 3.71, 3.81, 7.41, 9.01,
    11.52, 15.03, 5.06, 5.46, 5.96, 6.56
)  # fmt: skip

# source: tier4/nebula 7e21fb75e29aad99605c2993ff2fcda418f657b9
# nebula_decoders/calibration/robosense/RobosenseHelios.csv
# note: headerless 'elevation,azimuth' rows (calibrated unit)
RS_HELIOS = (
    14.94, 13.03, 10.92, 8.89, 6.96, 5.46, 3.98, 2.67, 1.33, 0, -1.33, -2.67, -3.96, -5.13,
    -6.53, -7.91, -9.89, -15.97, -12.9, -19.08, -22.02, -27.97, -25.16, -31.15, -34.09, -37.29,
    -40.25, -43.71, -46.7, -49.75, -52.7, -54.6
)  # fmt: skip

# source: ouster-lidar/ouster-sdk 9017b3fb533680f70d2b66fd7bcda3e9c40e2ab6
# tests/pcaps/OS-0-32-U1_v2.2.0_1024x10.json
# note: beam_altitude_angles, prod_line OS-0-32-U1 (one unit's calibration)
OS0_32 = (
    43.88, 40.9, 37.94, 34.98, 32.06, 29.16, 26.25, 23.37, 20.51, 17.66, 14.81, 11.99, 9.17,
    6.35, 3.55, 0.72, -2.09, -4.9, -7.72, -10.55, -13.38, -16.22, -19.06, -21.92, -24.79,
    -27.68, -30.58, -33.49, -36.43, -39.39, -42.38, -45.4
)  # fmt: skip

# source: ouster-lidar/ouster-sdk 59570cd036b22ef256d0e36f3e2a316fe7ed4e52
# tests/pcaps/OS-0-128-U1_v2.3.0_1024x10.json
# note: beam_altitude_angles, prod_line OS-0-128
OS0_128 = (
    45.75, 44.7, 43.93, 43.47, 42.72, 41.68, 40.94, 40.46, 39.7, 38.69, 37.95, 37.47, 36.71,
    35.72, 35, 34.51, 33.74, 32.78, 32.06, 31.56, 30.8, 29.85, 29.13, 28.62, 27.86, 26.93,
    26.23, 25.7, 24.93, 24.03, 23.33, 22.79, 22.03, 21.16, 20.46, 19.91, 19.13, 18.3, 17.6,
    17.04, 16.27, 15.45, 14.76, 14.19, 13.41, 12.62, 11.94, 11.34, 10.55, 9.81, 9.13, 8.51,
    7.71, 6.99, 6.31, 5.68, 4.87, 4.17, 3.5, 2.86, 2.06, 1.37, 0.71, 0.04, -0.77, -1.43, -2.09,
    -2.77, -3.6, -4.23, -4.9, -5.6, -6.43, -7.05, -7.71, -8.43, -9.24, -9.85, -10.51, -11.28,
    -12.07, -12.65, -13.34, -14.1, -14.91, -15.48, -16.16, -16.95, -17.77, -18.32, -18.99,
    -19.8, -20.62, -21.17, -21.84, -22.68, -23.5, -24.02, -24.7, -25.56, -26.39, -26.9, -27.57,
    -28.46, -29.29, -29.78, -30.47, -31.36, -32.21, -32.68, -33.37, -34.29, -35.14, -35.6,
    -36.29, -37.24, -38.11, -38.55, -39.24, -40.21, -41.08, -41.51, -42.23, -43.22, -44.09,
    -44.52, -45.24, -46.26
)  # fmt: skip

# source: ouster-lidar/ouster-sdk 16925d43a482149ceda8e2a80a649a2182999cc5
# tests/pcaps/OS-2-32-U0_v2.0.0_1024x10.json
# note: beam_altitude_angles, prod_line OS-2-32-U0
OS2_32 = (
    10.87, 10.24, 9.56, 8.88, 8.2, 7.52, 6.83, 6.14, 5.44, 4.76, 4.06, 3.35, 2.66, 1.96, 1.27,
    0.56, -0.12, -0.83, -1.51, -2.22, -2.92, -3.61, -4.32, -5.02, -5.7, -6.4, -7.08, -7.77,
    -8.47, -9.14, -9.82, -10.48
)  # fmt: skip

# source: ouster-lidar/ouster-sdk 9017b3fb533680f70d2b66fd7bcda3e9c40e2ab6
# tests/pcaps/OS-2-128-U1_v2.3.0_1024x10.json
# note: beam_altitude_angles, prod_line OS-2-128
OS2_128 = (
    10.76, 10.58, 10.42, 10.24, 10.1, 9.93, 9.76, 9.57, 9.41, 9.24, 9.09, 8.91, 8.75, 8.57,
    8.41, 8.23, 8.08, 7.9, 7.74, 7.55, 7.39, 7.21, 7.03, 6.86, 6.7, 6.53, 6.35, 6.18, 6.02,
    5.83, 5.67, 5.5, 5.32, 5.14, 4.97, 4.81, 4.63, 4.46, 4.28, 4.11, 3.95, 3.76, 3.58, 3.43,
    3.24, 3.07, 2.9, 2.72, 2.55, 2.37, 2.21, 2.03, 1.87, 1.69, 1.51, 1.32, 1.16, 0.98, 0.81,
    0.63, 0.46, 0.29, 0.11, -0.05, -0.25, -0.42, -0.58, -0.76, -0.93, -1.11, -1.28, -1.45,
    -1.63, -1.81, -1.97, -2.16, -2.32, -2.5, -2.68, -2.85, -3.02, -3.19, -3.37, -3.55, -3.73,
    -3.9, -4.07, -4.25, -4.4, -4.58, -4.75, -4.94, -5.11, -5.28, -5.46, -5.64, -5.8, -5.96,
    -6.15, -6.32, -6.49, -6.66, -6.84, -7, -7.17, -7.35, -7.51, -7.69, -7.86, -8.04, -8.22,
    -8.38, -8.55, -8.72, -8.89, -9.06, -9.23, -9.4, -9.57, -9.74, -9.91, -10.07, -10.24, -10.41,
    -10.58, -10.75, -10.92, -11.09
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Sensor:
    """One lidar model's datasheet facts.

    Attributes:
      key: the catalogue key (``--sensor``, ``Rig.sensor``).
      name: the model's name as its maker writes it.
      elevations_deg: elevation of each laser in firing order, degrees.
      firings_per_rev: azimuth steps per turn at `rotation_hz`.
      rotation_hz: the spin rate those firings are given at, Hz.
      firing_period_s: time between consecutive lasers of a firing, seconds.
      min_range, max_range: the measurable range, metres.
      pcap: ``(velodyne-decoder model, factory byte)`` of a unit whose packets the pcap reader
        decodes, else None.
    """

    key: str
    name: str
    elevations_deg: tuple[float, ...]
    firings_per_rev: int
    rotation_hz: float = 10.0
    firing_period_s: float = 0.0
    min_range: float = 1.0
    max_range: float = 100.0
    pcap: tuple[str, int] | None = None

    @property
    def n_lasers(self) -> int:
        return len(self.elevations_deg)


def _entry(key, name, elevations, firings, **facts) -> tuple[str, Sensor]:
    return key, Sensor(key, name, tuple(map(float, elevations)), firings, **facts)


# Firings per turn at 10 Hz from the data sheets' horizontal resolution (the HDL-32E's 20 Hz
# entry is nuScenes' rate).
CATALOGUE: dict[str, Sensor] = dict([
    _entry("hdl32e", "HDL-32E", HDL32E, 2168, firing_period_s=1.152e-6, pcap=("HDL32E", 0x21)),
    _entry("hdl32e_20hz", "HDL-32E", HDL32E, 1084, rotation_hz=20.0, firing_period_s=1.152e-6,
           pcap=("HDL32E", 0x21)),
    _entry("vlp16", "VLP-16", VLP16, 1808, firing_period_s=2.304e-6, pcap=("VLP16", 0x22)),
    _entry("vlp32c", "VLP-32C", VLP32C, 1808, firing_period_s=1.152e-6, max_range=200.0,
           pcap=("VLP32C", 0x28)),
    _entry("hdl64e", "HDL-64E", HDL64E, 2083, firing_period_s=0.5e-6, max_range=120.0),
    _entry("os1_64", "OS1-64", OS1_64, 1024, max_range=120.0),
    _entry("os1_128", "OS1-128", OS1_128, 1024, max_range=120.0),
    _entry("vls128", "VLS-128", VLS128, 1800, firing_period_s=0.33e-6, max_range=245.0),
    _entry("pandar40p", "Pandar40P", PANDAR40P, 1800, firing_period_s=1.5e-6, max_range=200.0),
    _entry("pandar64", "Pandar64", PANDAR64, 1800, firing_period_s=1.0e-6, max_range=200.0),
    _entry("pandar_ot128", "Pandar OT128", PANDAR_OT128, 1800, firing_period_s=0.4e-6,
           max_range=200.0),
    _entry("pandar_qt64", "PandarQT64", PANDAR_QT64, 600, firing_period_s=1.5e-6, min_range=0.1,
           max_range=20.0),
    _entry("pandar_qt128", "PandarQT128", PANDAR_QT128, 900, firing_period_s=0.8e-6,
           min_range=0.05, max_range=50.0),
    _entry("pandar_xt16", "PandarXT-16", PANDAR_XT16, 2000, firing_period_s=3.0e-6,
           min_range=0.05, max_range=120.0),
    _entry("pandar_xt32", "PandarXT-32", PANDAR_XT32, 2000, firing_period_s=1.5e-6,
           min_range=0.05, max_range=120.0),
    _entry("rs_bpearl", "RS-Bpearl", RS_BPEARL, 1800, firing_period_s=1.5e-6, min_range=0.1,
           max_range=30.0),
    _entry("rs_ruby_plus", "RS-Ruby Plus", RS_RUBY_PLUS, 1800, firing_period_s=0.4e-6,
           max_range=250.0),
    _entry("rs_helios", "RS-Helios", RS_HELIOS, 1800, firing_period_s=1.5e-6, min_range=0.2,
           max_range=150.0),
    _entry("os0_32", "OS0-32", OS0_32, 1024, min_range=0.3, max_range=50.0),
    _entry("os0_128", "OS0-128", OS0_128, 1024, min_range=0.3, max_range=50.0),
    _entry("os2_32", "OS2-32", OS2_32, 1024, min_range=0.8, max_range=240.0),
    _entry("os2_128", "OS2-128", OS2_128, 1024, min_range=0.8, max_range=240.0),
])  # fmt: skip


def sensor_keys() -> tuple[str, ...]:
    """The catalogue's keys, one vocabulary everywhere (``--sensor``, ``SourceConfig.sensors``,
    ``Rig.sensor``)."""
    return tuple(CATALOGUE)


def get_sensor(key: str) -> Sensor:
    """The catalogue entry `key`, or ValueError naming the known keys."""
    if key not in CATALOGUE:
        raise ValueError(f"unknown sensor {key!r}; known: {', '.join(CATALOGUE)}")
    return CATALOGUE[key]


def by_name(name: str) -> Sensor | None:
    """The first entry of the model `name` (``HDL-32E``), as ring recovery reports it."""
    return next((s for s in CATALOGUE.values() if s.name == name), None)
