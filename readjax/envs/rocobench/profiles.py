"""The DV-RoCoBench families' levels and task profiles (prompt rules after RoCo's task contexts,
ReAd's thresholds, the critic's data defaults). Pure Python: registering the names imports no
MuJoCo; `make` imports a family's module when a task is built."""

from __future__ import annotations

import importlib

from readjax.envs.base import TaskProfile

LEVELS = {
    "sweep": ("Y1_G1", "Y1_G2", "Y2_G2", "Y2_G3", "Y3_G3"),
    "sandwich": ("recipe1", "recipe2", "recipe3", "recipe4"),
    "sort": ("sort1", "sort2", "sort3", "sort4", "sort5"),
}
# alpha = -0.02 was measured on sort/sort4 (docs/planning.md); Sweep and Sandwich use the same value
# (same reward unit and gamma) until measured on their own critics; `python -m experiments.calibrate
# --critic DIR` measures a critic's own alpha, which evaluate then prefers. The tabletop tasks
# simulate physics: 2,000 episodes take minutes with C MuJoCo on a CPU, still more than the paper's.
# Their critics' held-out MSE is lowest within the first few thousand Adam steps and rises from there
# (3.7k-16.9k samples; on sandwich/recipe1 at step 750-1,500; docs/critic.md, "Model selection and the
# quality gate"): the held-out split is measured every 250 steps and training stops 80 measurements
# (20,000 steps) after the best one. A refused joint action leaves the state as WAIT does: the data
# records each refused step as a WAIT step too (readjax.critic.collect, `refused_as_wait`).
TABLETOP_CRITIC = dict(select_every=250, patience=80, refused_as_wait=True)
SWEEP = TaskProfile(
    family="sweep",
    rules=(
        "You control the robots {agents} at a table with cubes on it. Alice holds a dustpan, Bob holds a broom. "
        "The team must sweep every cube of the target colours (the state says which cubes are targets) into "
        "the dustpan and then dump them into the trash bin; the other cubes must stay on the table. "
        "Alice can MOVE her dustpan to a cube, DUMP the dustpan into the trash bin, or WAIT. "
        "Bob can MOVE his broom to a cube, SWEEP a cube into the dustpan, or WAIT. "
        "A SWEEP works only when both the dustpan and the broom are at that cube (both robots MOVE to it "
        "first), and Alice must WAIT while Bob SWEEPs. DUMP needs no MOVE; dump only when the dustpan holds "
        "target cubes. The task is done when every target cube is in the trash bin. Each robot does exactly "
        "one action per step; the episode ends after {horizon} time steps."),
    action_help=("MOVE <cube> brings the robot's tool to the cube, SWEEP <cube> (Bob) sweeps it into the dustpan, "
                 "DUMP (Alice) empties the dustpan into the trash bin, WAIT does nothing."),
    threshold=-0.02,
    **TABLETOP_CRITIC,
    arms=True,           # its tasks take arms=True (their robot arms verify each joint action; docs/arms.md)
    paper_episodes={"sweep/Y1_G1": 70, "sweep/Y1_G2": 120, "sweep/Y2_G2": 240, "sweep/Y2_G3": 600,
                    "sweep/Y3_G3": 1400},
)

SANDWICH = TaskProfile(
    family="sandwich",
    rules=(
        "You control the robots {agents} at a table with food items and a cutting_board. The team must stack "
        "the recipe in the state on the cutting_board, in order from bottom to top: the first item goes "
        "directly on the cutting_board, each next item on the one before. Chad is on the right side of the "
        "table and Dave on the left side: each robot reaches only the food on its own side, and both reach "
        "the cutting_board. A robot PICKs one food when its gripper is empty, then PUTs the food it holds on "
        "the empty cutting_board, on the top food of the stack, on another uncovered food, or back on the "
        "table. At most one robot may PUT in a step (the other PICKs or WAITs). The task is done "
        "when the stack on the cutting_board equals the recipe, in order. Each robot does exactly one action "
        "per step; the episode ends after {horizon} time steps."),
    action_help=("PICK <food> picks up a food with the empty gripper, PUT <food> on <target> puts the held "
                 "food on the target, WAIT does nothing."),
    threshold=-0.02,
    **TABLETOP_CRITIC,
    arms=True,
    paper_episodes={f"sandwich/recipe{k}": 60 for k in range(1, 5)},
    # recipe4's critic of 2,000 episodes failed the gate's legal-action part at seed 1 (0.770); with
    # 10,000 it passes at seeds 0-2 (docs/critic.md). The other recipes pass with 2,000 at seeds 0-2.
    task_episodes={"sandwich/recipe4": 10_000},
    disturbance=("recipe3", (0, 1, 2, 3)),     # the paper's Table 1: reset at step n = 0..3
)

SORT = TaskProfile(
    family="sort",
    rules=(
        "You control the robots {agents}. Seven panels lie on the table in a row from left to right: panel1, "
        "..., panel7. There are three cubes; each robot must place its cube on its target panel: Alice "
        "blue_square on panel2, Bob pink_polygon on panel4, Chad yellow_trapezoid on panel6. Each robot has a "
        "limited reach: it can only pick cubes from, and place cubes on, its own panels: Alice panel1, panel2, "
        "panel3; Bob panel3, panel4, panel5; Chad panel5, panel6, panel7. A cube out of a robot's reach must "
        "be handed over: another robot places it on a shared panel (panel3 or panel5) first. A panel that is "
        "another cube's target may not be used, not even as a stop-over, and a panel holds one cube. Two "
        "robots may not pick the same cube or place on the same panel in one step. The task is done when "
        "every cube is on its target panel. Each robot does exactly one action per step; the episode ends "
        "after {horizon} time steps."),
    action_help=("PICK <cube> PLACE <panel> picks the cube up and places it on the panel in one step, "
                 "WAIT does nothing."),
    threshold=-0.02,
    **TABLETOP_CRITIC,
    # 10x the tabletop count: with 2,000 episodes the Sort critics fail the quality gate's legal-action
    # part at some seeds (8 of 15 pass over seeds 0-2), with 20,000 all 15 pass (docs/critic.md).
    episodes=20_000,
    arms=True,
    max_replans=10,      # the paper's limit on Sort Cubes
    paper_episodes={"sort/sort1": 230, "sort/sort2": 240, "sort/sort3": 300, "sort/sort4": 400,
                    "sort/sort5": 510},
)

PROFILES = {"sweep": SWEEP, "sandwich": SANDWICH, "sort": SORT}
# The families whose tasks take arms=True, as their profiles declare (`TaskProfile.arms`).
ARM_FAMILIES = tuple(family for family, profile in PROFILES.items() if profile.arms)


def make(family: str, level: str, **overrides):
    """`readjax.envs.make("<family>/<level>", horizon=..., arms=...)` lands here: the family's task,
    with arms=True wrapped in its robot arms (arms/armed.py)."""
    from readjax.envs.rocobench import base
    params = base.make_params(overrides)
    task = importlib.import_module(f"readjax.envs.rocobench.{family}").make(level, horizon=params.horizon)
    if not params.arms:
        return task
    from readjax.envs.rocobench.arms.armed import ArmedTask
    return ArmedTask(task, params)
