"""Sensor error models: MEMS IMU, visual odometry with barometer, scene matching."""
