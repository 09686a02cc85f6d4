"""QuadWBG-MS: whole-body grasping with a Unitree B1 + Z1 as ManiSkill3 tasks.

Importing the package registers the ``b1_z1`` agents and the ``QuadWBG-*`` tasks with
ManiSkill's registry when ManiSkill is installed. Without it (on the robot) the pure parts
(``quadwbg_ms.perception``, ``quadwbg_ms.reach``) still import.
"""

__version__ = "0.1.0"

try:
    import mani_skill  # noqa: F401
except ImportError:  # pure use: perception / reachability only
    pass
else:
    from quadwbg_ms import tasks as _tasks  # noqa: F401  (registers the tasks)
    from quadwbg_ms.robot import agent as _agent  # noqa: F401  (registers the agents)
    from quadwbg_ms.robot import floating_gripper as _floating_gripper  # noqa: F401
