"""ManiSkill tasks of QuadWBG-MS, registered in ManiSkill's registry on import.

| id | what |
|---|---|
| ``QuadWBG-PickUp-v1`` | whole-body pick-up of one of 34 objects from the floor or a support |
| ``QuadWBG-Loco5D-v1`` | 5D locomotion command tracking (legged) while the arm moves |
| ``QuadWBG-GraspEval-v1`` | a free-floating D415 and gripper: grasp evaluation of the perception |
"""

from quadwbg_ms.tasks.base import CONTROL_FREQ_HZ, LOW_LEVEL_STEPS_PER_HIGH_LEVEL, SIM_FREQ_HZ, QuadWBGBaseEnv
from quadwbg_ms.tasks.grasp_eval import GraspEvalEnv
from quadwbg_ms.tasks.loco5d import Loco5DEnv
from quadwbg_ms.tasks.pickup import SUPPORT_HEIGHTS_M, PickUpEnv

TASK_IDS = ("QuadWBG-PickUp-v1", "QuadWBG-Loco5D-v1", "QuadWBG-GraspEval-v1")

__all__ = ["CONTROL_FREQ_HZ", "LOW_LEVEL_STEPS_PER_HIGH_LEVEL", "SIM_FREQ_HZ", "SUPPORT_HEIGHTS_M", "TASK_IDS",
           "GraspEvalEnv", "Loco5DEnv", "PickUpEnv", "QuadWBGBaseEnv"]
