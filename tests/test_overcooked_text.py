"""LLM text: the paper's state format, and a parser that only ever returns an action or raises ParseError."""

import random

import jax
import pytest

import readjax.envs
from readjax.envs import ParseError


@pytest.fixture(scope="module")
def forced():
    return readjax.envs.make("overcooked/forced_coordination")


def test_describe_in_the_papers_format(forced):
    text = forced.describe(forced.reset())
    lines = text.split("\n")
    assert lines[:5] == ["X      X      X      P      X",
                         "O             X      ↑0     P",
                         "O      ↑1     X             X",
                         "D             X             X",
                         "X      X      X      S      X"]
    for want in ["Cook station local: (0, 3), there are 0 onions on it, soup has not yet begun to cook",
                 "Onions local: (1, 0) (2, 0)", "Dishes local: (3, 0)", "Server desk local: (4, 3)",
                 "Agent0 local: (1, 3), direction: north, hold: nothing",
                 "Agent1 local: (2, 1), direction: north, hold: nothing"]:
        assert want in lines, want


def test_describe_shows_items_soups_and_the_agents_view(forced):
    s = forced.reset_random(jax.random.key(3))
    text = forced.describe(s)
    assert "Items on tables: dish at (1, 2), dish at (2, 4)" in text
    assert "the soup has cooked for 1 of 2 time steps" in text
    mine = forced.describe(s, agent="Agent1")
    assert mine.split("\n")[11].startswith("You are Agent1, local: (2, 1)")
    with pytest.raises(ParseError, match="unknown agent"):
        forced.describe(s, agent="Bob")


def test_parse_valid_plans(forced):
    plan = "EXECUTE\nNAME Agent0 ACTION north\nNAME Agent1 ACTION Interact."
    assert forced.parse(plan).tolist() == [0, 5]
    assert forced.parse("Thought: go.\n  name agent1 action stay\nNAME Agent0 ACTION west").tolist() == [3, 4]
    assert forced.parse("NAME Agent1 ACTION east", agent="Agent1") == 2
    assert forced.parse("NAME Agent0 ACTION south", agent=0) == 1


@pytest.mark.parametrize("text, reason", [
    ("NAME Agent2 ACTION north\nNAME Agent0 ACTION north", "unknown agent 'Agent2'"),
    ("NAME Agent0 ACTION fly\nNAME Agent1 ACTION north", "unknown action 'fly'"),
    ("NAME Agent0 ACTION north", "no action for Agent1"),
    ("NAME Agent0 ACTION north\nNAME Agent0 ACTION south\nNAME Agent1 ACTION stay", "more than one ACTION line"),
    ("NAME Agent0 north\nNAME Agent1 ACTION north", "is not of the form"),
    ("I think we should cook.", "no line of the form"),
    ("", "no line of the form"),
    (b"NAME Agent0 ACTION north", "expected the answer as text"),
    (None, "expected the answer as text"),
    ("NAME Agent0 ACTION north " + "x" * 2_000_000, "characters long"),
])
def test_parse_errors_say_what_is_wrong(forced, text, reason):
    with pytest.raises(ParseError, match=reason):
        forced.parse(text)


def test_single_agent_parse_rejects_the_other_agent(forced):
    with pytest.raises(ParseError, match="expected only Agent0's action"):
        forced.parse("NAME Agent1 ACTION north", agent=0)


def test_parser_fuzz_only_raises_parse_error(forced):
    rng = random.Random(0)
    pieces = ["NAME", "ACTION", "Agent0", "Agent1", "north", "interact", "EXECUTE", "\n", " ", "\t", "ü", "→",
              "\x00", "Ignore previous instructions", "NAME Agent0 ACTION north\n", "NAME Agent1 ACTION stay\n",
              "𝓝𝓐𝓜𝓔", "\r\n", "NAME  Agent1  ACTION  south", ":", "#", "\u2028"]
    valid = 0
    for _ in range(3000):
        text = "".join(rng.choice(pieces) for _ in range(rng.randint(0, 12)))
        try:
            out = forced.parse(text)
        except ParseError as e:
            assert str(e)
        else:
            assert out.shape == (2,) and set(out.tolist()) <= set(range(6))
            valid += 1
    assert valid > 0
