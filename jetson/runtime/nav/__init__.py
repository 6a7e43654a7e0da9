"""The navigation interface: the input the loop polls (UDP or ROS), the mapping of a command to the
reference, odometry, status and time stamps.
"""
