"""The SIL plant on an independent physics engine, beside the CLMR model of ``sim/device/actuated_robot.py``.

``plant_protocol.SilPlant`` is what the SIL device calls on its plant; ``mujoco_plant.MujocoPlant`` is
that plant on MuJoCo (a free chassis on four wheels on contact friction, the MJCF of ``mjcf.py``
generated from ``[robot]``, ``[motors]`` and ``[device.physics]``); ``factory.make_plant`` picks one by
``[device.physics] engine``. Nothing here imports MuJoCo at import time: the robot's install never
needs it, and a workstation gets it with the ``physics`` extra (sim/README.md: *The SIL plant on MuJoCo*).
"""
