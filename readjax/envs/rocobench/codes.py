"""The tabletop tasks' result codes: the per-agent violation codes of `verify`, the WAIT action
and how an arm carries out an action (`arm_carry`). A leaf: the tasks (`base`) and the arms'
planners (`arms/verify.py`, `arms/batched.py`) share them, and it imports nothing."""

# Violation codes of `verify`, one per agent; the ARM_* codes come from the arms' motion planning
# (`arms=True`, host side), the others from the task's rules.
(OK, CANNOT_DO, UNREACHABLE, COLLISION, NOT_HOLDING, HANDS_FULL, TWO_PUTS, TARGET_PANEL, OCCUPIED,
 ALREADY_DONE, TOOLS_NOT_AT_CUBE, MUST_WAIT, NOTHING_TO_DUMP, ARM_OUT_OF_REACH, ARM_IK_FAILED,
 ARM_COLLISION) = range(16)
VIOLATION_NAMES = ("ok", "cannot_do", "unreachable", "collision", "not_holding", "hands_full", "two_puts",
                   "target_panel", "occupied", "already_done", "tools_not_at_cube", "must_wait",
                   "nothing_to_dump", "arm_out_of_reach", "arm_ik_failed", "arm_collision")
WAIT = 0   # action id 0 is WAIT for every robot of every task
# How an agent's arm carries out its action's second part (`arm_carry`): lifted over the table
# (RoCo's waypoints), along the table (Sweep's SWEEP), or lifted, then the tool turned (DUMP).
ARM_LIFT, ARM_SWEEP, ARM_DUMP = range(3)
