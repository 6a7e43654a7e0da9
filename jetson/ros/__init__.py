"""The ROS 1 node between a navigation stack (move_base + TEB) and the runtime (``clmr ros``).

A thin adapter: the mapping, conventions, odometry and status content are the runtime's
(:mod:`jetson.runtime.nav.nav_mapping`, :mod:`~jetson.runtime.nav.nav_odometry`,
:mod:`~jetson.runtime.nav.nav_status`, :mod:`~jetson.runtime.nav.nav_input`); this package only moves
them between rospy and the loop. :mod:`jetson.ros.rospy_import` finds rospy (a ROS install's
PYTHONPATH, else the known dist-packages folders); :mod:`jetson.ros.ros_settings` holds the node's
parameters; :mod:`jetson.ros.ros_node` the subscriber and the publisher thread;
:mod:`jetson.ros.ros_command` is ``clmr ros``.
"""
