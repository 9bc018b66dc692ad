"""Overcooked-AI's task profile: prompt rules, ReAd's threshold, the critic's data defaults."""

from readjax.envs.base import TaskProfile

PROFILE = TaskProfile(
    family="overcooked",
    rules=(
        "You control {agents} in the Overcooked kitchen below. The team must cook and deliver one onion soup: "
        "put {onions_per_soup} onions into a cook station (pot), interact with the full pot to start cooking, wait "
        "{cook_time} time steps, take the soup out with a dish, and interact with the server desk to deliver it. "
        "Each robot holds at most one item. Moving toward a table, pot or dispenser turns the robot to face it; "
        "interact acts on the cell the robot faces. Robots cannot walk through each other. "
        "Coordinates are (row, column); row 0 is the top. The episode ends after {horizon} time steps."),
    action_help=("north / south / east / west move one cell (or turn to face a non-floor cell), "
                 "stay does nothing, interact picks up, puts down, fills, starts cooking or serves."),
    # Slightly below where the expert's own actions score along its cramped_room episode (docs/planning.md).
    threshold=-0.02,
    max_replans=15,
    # The paper trained its Overcooked critics on scripted-policy data. 300,000 episodes: fewer overfit
    # under the paper's 9e5 iterations (docs/critic.md).
    behavior="expert",
    episodes=300_000,
    paper_episodes={"overcooked/cramped_room": 128, "overcooked/forced_coordination": 2048},
    reward_scale=1.0 / 20.0,     # a delivery (20) is one unit of progress
)
