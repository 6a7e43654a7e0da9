"""The robot's config: the runtime's sections (:mod:`.settings`), the whole robot.toml
(:mod:`.robot_config`) and its template (:mod:`.robot_template`).
"""
