"""Prompt texts: the system prompt per task, the state, history, and the feedback formats.

The advantage feedback follows the paper's appendix H word for word; the physical feedback and
the parse-failure feedback follow RoCo. Task rules are keyed by the env name's family
(`overcooked/...`, `sort/...`); a new task family adds its rules here. The DV-RoCoBench rules
paraphrase RoCo's task contexts (MandiZhao/robot-collab); the state text (`env.describe`) says
what varies by level: the cubes, the targets, the recipe.
"""

from __future__ import annotations

import dataclasses

from readjax.planning.llm.base import OutputFormat

TASK_RULES = {
    "overcooked": (
        "You control {agents} in the Overcooked kitchen below. The team must cook and deliver one onion soup: "
        "put {onions_per_soup} onions into a cook station (pot), interact with the full pot to start cooking, wait "
        "{cook_time} time steps, take the soup out with a dish, and interact with the server desk to deliver it. "
        "Each robot holds at most one item. Moving toward a table, pot or dispenser turns the robot to face it; "
        "interact acts on the cell the robot faces. Robots cannot walk through each other. "
        "Coordinates are (row, column); row 0 is the top. The episode ends after {horizon} time steps."),
    "sweep": (
        "You control the robots {agents} at a table with cubes on it. Alice holds a dustpan, Bob holds a broom. "
        "The team must sweep every cube of the target colours (the state says which cubes are targets) into "
        "the dustpan and then dump them into the trash bin; the other cubes must stay on the table. "
        "Alice can MOVE her dustpan to a cube, DUMP the dustpan into the trash bin, or WAIT. "
        "Bob can MOVE his broom to a cube, SWEEP a cube into the dustpan, or WAIT. "
        "A SWEEP works only when both the dustpan and the broom are at that cube (both robots MOVE to it "
        "first), and Alice must WAIT while Bob SWEEPs. DUMP needs no MOVE; dump only when the dustpan holds "
        "target cubes. The task is done when every target cube is in the trash bin. Each robot does exactly "
        "one action per step; the episode ends after {horizon} time steps."),
    "sandwich": (
        "You control the robots {agents} at a table with food items and a cutting_board. The team must stack "
        "the recipe in the state on the cutting_board, in order from bottom to top: the first item goes "
        "directly on the cutting_board, each next item on the one before. Chad is on the right side of the "
        "table and Dave on the left side: each robot reaches only the food on its own side, and both reach "
        "the cutting_board. A robot PICKs one food when its gripper is empty, then PUTs the food it holds on "
        "the empty cutting_board, on the top food of the stack, on another uncovered food, or back on the "
        "table. At most one robot may PUT in a step (the other PICKs or WAITs). The task is done "
        "when the stack on the cutting_board equals the recipe, in order. Each robot does exactly one action "
        "per step; the episode ends after {horizon} time steps."),
    "sort": (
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
}

ACTION_HELP = {
    "overcooked": "north / south / east / west move one cell (or turn to face a non-floor cell), "
                  "stay does nothing, interact picks up, puts down, fills, starts cooking or serves.",
    "sweep": "MOVE <cube> brings the robot's tool to the cube, SWEEP <cube> (Bob) sweeps it into the dustpan, "
             "DUMP (Alice) empties the dustpan into the trash bin, WAIT does nothing.",
    "sandwich": "PICK <food> picks up a food with the empty gripper, PUT <food> on <target> puts the held "
                "food on the target, WAIT does nothing.",
    "sort": "PICK <cube> PLACE <panel> picks the cube up and places it on the panel in one step, "
            "WAIT does nothing.",
}
# Vocabularies larger than this are described by their verb patterns and object names: listing
# ~100 multi-word actions would fill the prompt of a small model.
ENUMERATE_UP_TO = 30
SLOT_LABELS = ("object", "target")


def family(env) -> str:
    return env.name.split("/")[0]


def rules(env) -> str:
    fam = family(env)
    if fam not in TASK_RULES:
        raise KeyError(f"no prompt rules for task family {fam!r} (add them to readjax/planning/prompts.py)")
    p = getattr(env, "params", None)
    fields = dataclasses.asdict(p) if dataclasses.is_dataclass(p) else {}
    return TASK_RULES[fam].format(agents=_and(env.agents), **fields)


def _and(names) -> str:
    names = list(names)
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def action_patterns(actions) -> str:
    """A vocabulary as verb patterns and the names in their slots, derived from the texts:
    upper-case words are verbs, a position whose word varies among actions of one shape is a slot
    ("PICK <object>; PUT <object> on <target>; ..., where <object> is one of: ...")."""
    groups: dict[tuple, list[list[str]]] = {}
    for a in actions:
        words = a.split()
        groups.setdefault(tuple(w if w.isupper() else None for w in words), []).append(words)
    patterns, slots = [], {}          # slot label -> its names
    for shape, members in groups.items():
        parts, n = [], 0
        for k, verb in enumerate(shape):
            names = list(dict.fromkeys(m[k] for m in members))
            if verb is not None or len(names) == 1:
                parts.append(names[0])
                continue
            label = SLOT_LABELS[min(n, len(SLOT_LABELS) - 1)]
            n += 1
            base, j = label, 2
            while slots.get(label, names) != names:     # the same label for another set of names
                label, j = f"{base}{j}", j + 1
            slots[label] = names
            parts.append(f"<{label}>")
        patterns.append(" ".join(parts))
    where = "; ".join(f"<{label}> is one of: {', '.join(names)}" for label, names in slots.items())
    return "; ".join(patterns) + (f"; where {where}" if where else "")


def action_syntax(env, agents: tuple[str, ...]) -> str:
    names = env.action_names(0)
    acts = ", ".join(names) if len(names) <= ENUMERATE_UP_TO else action_patterns(names)
    lines = "\n".join(f"NAME {a} ACTION <action>" for a in agents)
    return (f"Actions: {acts}. {ACTION_HELP.get(family(env), '')}\n"
            f"End your answer with exactly these lines, one per robot:\n{lines}")


def output_format(env, agents: tuple[str, ...] | None = None, lead: tuple[str, ...] = (),
                  decision: bool = False) -> OutputFormat:
    return OutputFormat(agents=tuple(agents or env.agents), actions=tuple(env.action_names(0)), lead=lead,
                        decision=decision)


def system_prompt(env, agents: tuple[str, ...] | None = None, extra: str = "") -> str:
    agents = tuple(agents or env.agents)
    text = rules(env) + "\n" + action_syntax(env, agents)
    return text + ("\n" + extra if extra else "")


def plan_line(env, joint_action) -> str:
    return ", ".join(f"NAME {env.agents[i]} ACTION {env.action_names(i)[int(a)]}" for i, a in enumerate(joint_action))


# ---------------------------------------------------------------- feedback (paper appendix H)
def advantage_feedback(who: str, score: float, threshold: float, previous: str, passed: bool,
                       joint: bool = False) -> str:
    subject = f"{who}'s plan" if joint else f"{who}'s action"
    head = f"[Evaluation Score]:\nThe advantage score of {subject} is {score:.4f}!\n"
    if passed:
        return head + "The advantage score is high enough."
    return (head + "The score is low and the plan needs to be changed!\n[Improve Feedback]\n"
            f"{who}'s previous response:\n{previous.strip()}\n"
            f"The advantage score is {score:.3f}, it is too low to run, the answer may contain a misunderstanding "
            f"of the state of the environment, you must change your action to raise the advantage score over "
            f"{threshold:.3g}!")


def physical_feedback(lines: list[str], previous: str) -> str:
    return ("[Environment Feedback]:\nYour previous plan:\n" + previous.strip() + "\n"
            + "\n".join(lines) + "\nRe-plan: change the failing actions.")


def parse_feedback(error: str) -> str:
    return (f"[Format Feedback]:\nYour response could not be parsed: {error}.\n"
            "Answer again and end with one line per robot of the form NAME <robot> ACTION <action>.")


def failed_query_feedback(error: str) -> str:
    return f"[System]: the previous request failed ({error}). Answer the question again."


def history_text(rounds: list[str]) -> str:
    return "[History]:\n" + "\n".join(rounds) if rounds else "[History]: none yet."
