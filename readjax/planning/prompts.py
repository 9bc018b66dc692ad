"""Prompt texts: the system prompt per task, the state, history, and the feedback formats.

The advantage feedback follows the paper's appendix H word for word; the physical feedback and
the parse-failure feedback follow RoCo. Task rules are keyed by the env name's family
(`overcooked/...`); a new task family adds its rules here.
"""

from __future__ import annotations

from readjax.planning.llm.base import OutputFormat

TASK_RULES = {
    "overcooked": (
        "You control {agents} in the Overcooked kitchen below. The team must cook and deliver one onion soup: "
        "put {onions} onions into a cook station (pot), interact with the full pot to start cooking, wait "
        "{cook_time} time steps, take the soup out with a dish, and interact with the server desk to deliver it. "
        "Each robot holds at most one item. Moving toward a table, pot or dispenser turns the robot to face it; "
        "interact acts on the cell the robot faces. Robots cannot walk through each other. "
        "Coordinates are (row, column); row 0 is the top. The episode ends after {horizon} time steps."),
}

ACTION_HELP = {
    "overcooked": "north / south / east / west move one cell (or turn to face a non-floor cell), "
                  "stay does nothing, interact picks up, puts down, fills, starts cooking or serves.",
}


def family(env) -> str:
    return env.name.split("/")[0]


def rules(env) -> str:
    fam = family(env)
    if fam not in TASK_RULES:
        raise KeyError(f"no prompt rules for task family {fam!r} (add them to readjax/planning/prompts.py)")
    p = getattr(env, "params", None)
    return TASK_RULES[fam].format(agents=" and ".join(env.agents), onions=getattr(p, "onions_per_soup", ""),
                                  cook_time=getattr(p, "cook_time", ""), horizon=getattr(p, "horizon", ""))


def action_syntax(env, agents: tuple[str, ...]) -> str:
    acts = ", ".join(env.action_names(0))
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
