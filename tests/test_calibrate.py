"""experiments.calibrate: the threshold measured for a critic, stored in critic.json, used by ReAd."""

import json
import math

import jax
import numpy as np
import pytest

import readjax.envs
from experiments import calibrate
from readjax.planning import calibration
from readjax.critic import score
from readjax.planning import methods
from readjax.planning.llm import make as make_llm
from readjax.planning.planner import PlannerConfig

TASK = "overcooked/cramped_room"


@pytest.fixture(scope="module")
def critic_dir(expert_critic_dir, tmp_path_factory):
    """A small critic on expert data, saved as train_critic saves one: a copy of the session's
    (conftest.py), which these tests calibrate."""
    import shutil
    d = tmp_path_factory.mktemp("critic") / "critic"
    shutil.copytree(expert_critic_dir, d)
    return d


def test_round_down_and_rule():
    assert calibration.round_down(-0.0234) == -0.024 and calibration.round_down(0.0567) == 0.056
    assert calibration.round_down(-0.02) == -0.021 and calibration.round_down(0.12) == 0.11
    assert calibration.round_down(123.4) == 120
    for n in (1, 9, 10, 15, 17, 101):
        x = np.random.default_rng(n).normal(size=n)
        alpha, cut = calibration.choose_alpha(x, 0.9)
        assert alpha < cut and np.mean(x > alpha) >= 0.9


def test_the_rule_picks_the_pinned_order_statistic():
    """alpha from scores whose answer is known by hand: n = 20 scores 0.01 .. 0.20 at expert_pass 0.9
    -> rank floor(0.1 * 20) = 2 -> the score 0.03 -> alpha 0.029, and exactly 18 of 20 (0.9) pass;
    at 0.8 rank 4 -> 0.05 -> 0.049 (16 pass); at 0.5 rank 10 -> 0.11 -> 0.10 (10 pass, 0.5)."""
    scores = np.arange(1, 21) / 100
    rng = np.random.default_rng(0)
    for expert_pass, alpha, cut, passing in ((0.9, 0.029, 0.03, 18), (0.8, 0.049, 0.05, 16), (0.5, 0.1, 0.11, 10)):
        got = calibration.choose_alpha(rng.permutation(scores), expert_pass)
        assert got == (pytest.approx(alpha, abs=1e-12), pytest.approx(cut, abs=1e-12))
        assert int(np.sum(scores > got[0])) == passing
    # negative scores round away from zero: -0.0234 -> -0.024; a score of 0 -> -0.001
    assert calibration.choose_alpha([-0.0234] * 10, 0.9) == (-0.024, -0.0234)
    assert calibration.choose_alpha([0.0] * 10, 0.9)[0] == -0.001


def test_calibration_seeds_and_their_overlap_with_evaluated_seeds():
    meta = {"calibration": {"seeds": [1000, 1001, 1002]}}
    assert calibration.overlap(meta, range(10)) == []
    assert calibration.overlap(meta, range(995, 1001)) == [1000]
    assert calibration.overlap({"calibration": {"seeds": list(range(10))}}, range(3, 12)) == list(range(3, 10))
    assert calibration.overlap({}, range(3)) == []                      # no calibration: nothing to overlap
    assert calibration.overlap({"calibration": {"alpha": 0.1}}, range(3)) == [0, 1, 2]   # seeds unknown
    assert calibration.seed_text([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"
    assert calibration.CalibrateConfig(critic="d").first_seed == calibration.HELD_OUT_FIRST_SEED == 1000


@pytest.mark.slow       # 40 s alone on the 2-core CPU (the session's expert critic): the full suite only
def test_calibrate_stores_alpha_and_read_j_uses_it(critic_dir, capsys, monkeypatch):
    before = json.loads((critic_dir / "critic.json").read_text())
    cal = calibrate.main(["--critic", str(critic_dir), "--seeds", "3"])
    out = capsys.readouterr().out
    print(out)
    assert "alpha = " in out and "pass rate at alpha" in out

    meta = json.loads((critic_dir / "critic.json").read_text())   # strict JSON: json.loads would take NaN
    assert {k: v for k, v in meta.items() if k != "calibration"} == before     # every other key kept
    c = meta["calibration"]
    assert c == json.loads(json.dumps(cal)) and c["seeds"] == [1000, 1001, 1002] and c["states"] >= 3
    assert c["starts"] == "reset_random" and c["state_kind"] == calibration.STATE_KINDS["reset_random"]
    assert c["avoid_starts"] == 1000 and len(c["state_ids"]) == len(set(c["state_ids"])) > 0
    for k in ("alpha", "rule", "percentiles", "pass_rate_expert", "pass_rate_other"):
        assert k in c
    assert set(c["percentiles"]) == {"expert", "other"} and c["percentiles"]["other"]["n"] > 0
    # the rule: the largest 2-significant-digit number strictly below the recorded cutoff
    assert c["alpha"] == calibration.round_down(c["expert_cutoff"]) < c["expert_cutoff"]
    digits = f"{abs(c['alpha']):.6e}".split("e")[0].replace(".", "").rstrip("0")
    assert len(digits) <= 2
    assert c["pass_rate_expert"] >= c["expert_pass"] == 0.9
    # at the default 0.9, the cutoff is at most the expert's 10th percentile's neighbourhood
    assert c["percentiles"]["expert"]["min"] <= c["expert_cutoff"] <= c["percentiles"]["expert"]["p25"]

    env = readjax.envs.make(TASK)
    critic = score.load(critic_dir, env)
    assert critic.meta["calibration"]["alpha"] == c["alpha"]
    assert PlannerConfig().alpha_and_source(env, critic) == (c["alpha"], "critic")
    assert PlannerConfig(threshold=0.3).alpha_and_source(env, critic) == (0.3, "--threshold")
    assert PlannerConfig().alpha_and_source(env) == (env.profile.threshold, "profile")

    # a ReAd-J planner's scoring starts from the calibrated alpha; --threshold overrides it
    from readjax.planning import advantage_planners
    seen, real = [], advantage_planners.Scoring

    def recording(*a, **kw):
        scoring = real(*a, **kw)
        seen.append(scoring.alpha)
        return scoring

    monkeypatch.setattr(advantage_planners, "Scoring", recording)
    llm = make_llm("noisy-oracle:eps=0.3")
    state = env.reset(jax.random.key(0))
    for pcfg, want in ((PlannerConfig(), c["alpha"]), (PlannerConfig(threshold=0.25), 0.25)):
        planner = methods.make("read-j", env, llm, critic, pcfg)
        planner.begin_episode(0)
        seen.clear()
        plan = planner.plan(state, 0)
        assert seen == [want] and plan.scores and all(math.isfinite(x) for x in plan.scores)


@pytest.mark.slow       # 5 s on the 2-core CPU: the full suite only
def test_evaluate_records_which_alpha_it_used(critic_dir, tmp_path):
    from experiments import evaluate
    if "calibration" not in json.loads((critic_dir / "critic.json").read_text()):
        calibrate.main(["--critic", str(critic_dir), "--seeds", "3"])
    alpha = json.loads((critic_dir / "critic.json").read_text())["calibration"]["alpha"]
    common = ["--task", TASK, "--method", "read-j", "--llm", "noisy-oracle:eps=0.3", "--critic", str(critic_dir),
              "--seeds", "1", "--progress", "false", "--max-replans", "1"]
    evaluate.main(common + ["--out", str(tmp_path / "a")])
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert run["alpha"] == {TASK: {"alpha": alpha, "source": "critic"}}
    evaluate.main(common + ["--out", str(tmp_path / "b"), "--threshold", "0.1"])
    run = json.loads((tmp_path / "b" / "run.json").read_text())
    assert run["alpha"] == {TASK: {"alpha": 0.1, "source": "--threshold"}}


@pytest.mark.slow       # 9 s on the 2-core CPU: the full suite only
def test_read_s_starts_each_agent_from_its_own_local_alpha(critic_dir, monkeypatch, tmp_path):
    """The calibration measures each agent's local-advantage alpha by the same rule as the joint
    one, and ReAd-S's scoring starts agent by agent from it (the paper's single alpha is a departure
    we name: local scores are on another scale, docs/planning.md)."""
    cal = calibrate.main(["--critic", str(critic_dir), "--seeds", "3"])
    env = readjax.envs.make(TASK)
    local = cal["local"]
    critic = score.load(critic_dir, env)
    assert local["order"] == [env.agents[a] for a in critic.order] and set(local["agents"]) == set(env.agents)
    avoid = calibration.avoided(env, calibration.CalibrateConfig(critic=str(critic_dir)))
    m = calibration.measure_local(critic, cal["seeds"], starts=cal["starts"], avoid=avoid)
    for i, who in enumerate(local["order"]):
        c, f = local["agents"][who], m[critic.order[i]]
        assert f["expert"].size == cal["states"] and f["other"].size > 0
        assert (c["alpha"], c["expert_cutoff"]) == calibration.choose_alpha(f["expert"], 0.9)
        assert c["pass_rate_expert"] >= 0.9 and c["percentiles"]["expert"]["n"] == cal["states"]
        assert c["pass_rate_expert_at_joint_alpha"] == float(np.mean(f["expert"] > cal["alpha"]))
    # the expert's local score at a state equals the critic's own local advantage of that action
    state = next(calibration.expert_states(env, cal["seeds"][0], cal["starts"], avoid))[0]
    from readjax.envs.compiled import compiled
    joint = np.asarray(compiled(env).expert(state))
    first = critic.order[0]
    assert m[first]["expert"][0] == pytest.approx(critic.local_advantage(state, [], int(joint[first]), order=critic.order),
                                                  abs=1e-6)        # float32: a batch of 6 vs one

    critic = score.load(critic_dir, env)
    for who in env.agents:
        assert PlannerConfig().alpha_and_source(env, critic, agent=who) == (local["agents"][who]["alpha"], "critic-local")
        assert PlannerConfig(threshold=0.3).alpha_and_source(env, critic, agent=who) == (0.3, "--threshold")
    from readjax.planning import advantage_planners
    seen, real = [], advantage_planners.Scoring

    def recording(*a, **kw):
        scoring = real(*a, **kw)
        seen.append((kw.get("who"), scoring.alpha))
        return scoring

    monkeypatch.setattr(advantage_planners, "Scoring", recording)
    planner = methods.make("read-s", env, make_llm("noisy-oracle:eps=0.3"), critic)
    planner.begin_episode(0)
    planner.plan(state, 0)
    assert seen == [(env.agents[a], local["agents"][env.agents[a]]["alpha"]) for a in critic.order]

    from experiments import evaluate
    evaluate.main(["--task", TASK, "--method", "read-s", "--llm", "noisy-oracle:eps=0.3", "--critic", str(critic_dir),
                   "--seeds", "1", "--progress", "false", "--max-replans", "1", "--out", str(tmp_path / "s")])
    run = json.loads((tmp_path / "s" / "run.json").read_text())
    assert run["alpha"][TASK]["local"] == {w: {"alpha": local["agents"][w]["alpha"], "source": "critic-local"}
                                           for w in env.agents}


@pytest.mark.slow       # 10 s on the 2-core CPU: the full suite only
def test_evaluate_refuses_a_critic_calibrated_on_the_evaluated_seeds(critic_dir, tmp_path, capsys):
    """A threshold fit on the evaluated episodes (--starts reset on the evaluated seeds) is refused
    with one line and exit 2; allowed on purpose, run.json and summary.md name the overlap. On
    other seeds, Overcooked's single start state still overlaps."""
    import shutil
    from experiments import evaluate
    from readjax import config
    d = tmp_path / "critic"
    shutil.copytree(critic_dir, d)
    calibrate.main(["--critic", str(d), "--first-seed", "1", "--seeds", "2", "--starts", "reset"])      # seeds 1-2
    common = ["--task", TASK, "--method", "read-j", "--llm", "noisy-oracle:eps=0.3", "--critic", str(d),
              "--seeds", "2", "--progress", "false", "--max-replans", "1"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        config.guard(evaluate.main, common + ["--out", str(tmp_path / "refused")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1
    assert "calibrated on seeds 1-2" in err and "1 of the evaluated seeds (1)" in err and "--allow-calibration-overlap" in err
    assert not (tmp_path / "refused" / "episodes.jsonl").exists()
    # --threshold: the calibration is not used, so nothing overlaps
    evaluate.main(common + ["--out", str(tmp_path / "flag"), "--threshold", "0.1"])
    # on purpose: the run says so
    evaluate.main(common + ["--out", str(tmp_path / "allowed"), "--allow-calibration-overlap", "true"])
    assert "CALIBRATION OVERLAP" in (tmp_path / "allowed" / "summary.md").read_text()
    notices = json.loads((tmp_path / "allowed" / "summary.json").read_text())["notices"]
    assert any(n.startswith("CALIBRATION OVERLAP") for n in notices) and any("no quality record" in n for n in notices)
    alpha = json.loads((tmp_path / "allowed" / "run.json").read_text())["alpha"][TASK]
    assert alpha["calibration_overlap"] == [1] and alpha["calibration_start_overlap"] == [0, 1]
    # seeds 3-4 are not seeds 1-2, but their start state is the one start state calibrated on
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        config.guard(evaluate.main, common[:-4] + ["--first-seed", "3", "--progress", "false", "--max-replans", "1",
                                                   "--out", str(tmp_path / "apart")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1
    assert "include the start state of 2 of the evaluated seeds (3-4)" in err and "--allow-calibration-overlap" in err
    assert not (tmp_path / "apart" / "episodes.jsonl").exists()


@pytest.mark.slow       # 11 s on the 2-core CPU: the full suite only
def test_the_default_calibration_scores_no_evaluated_start_state(critic_dir, tmp_path, capsys):
    """Overcooked has one start state (reset ignores its key): the default calibration (expert
    episodes from env.reset_random) scores other states, names its start kind, and evaluate runs
    with it on seeds that include 1000-1001 (the calibration's own seeds) without an overlap."""
    import shutil
    from experiments import evaluate
    d = tmp_path / "critic"
    shutil.copytree(critic_dir, d)
    cal = calibrate.main(["--critic", str(d), "--seeds", "2"])
    env = readjax.envs.make(TASK)
    start = calibration.state_id(env, env.reset(jax.random.key(0)))
    assert set(calibration.start_ids(env, range(5))) == {start}               # one start state
    assert cal["starts"] == "reset_random" and start not in cal["state_ids"]
    assert cal["state_identity"]["of"] == "features" and cal["states"] >= len(cal["state_ids"]) > 0
    meta = json.loads((d / "critic.json").read_text())
    assert calibration.start_overlap(meta, env, range(1005)) == [] and calibration.overlap(meta, range(1005)) == []
    evaluate.main(["--task", TASK, "--method", "read-j", "--llm", "noisy-oracle:eps=0.3", "--critic", str(d),
                   "--seeds", "2", "--first-seed", "1000", "--progress", "false", "--max-replans", "1",
                   "--out", str(tmp_path / "ok")])
    assert "CALIBRATION OVERLAP" not in (tmp_path / "ok" / "summary.md").read_text()
    # the same critic calibrated from env.reset (named, not the default) holds the start state
    again = calibrate.main(["--critic", str(d), "--seeds", "2", "--starts", "reset", "--write", "false"])
    assert again["starts"] == "reset" and again["state_kind"] == calibration.STATE_KINDS["reset"]
    assert start in again["state_ids"] and again["skipped_states"] == 0
    # a record without state identities (an older one) shows nothing held out: every seed overlaps
    old = {"calibration": {k: v for k, v in cal.items() if k != "state_ids"}}
    assert calibration.start_overlap(old, env, range(3)) == [0, 1, 2]


def test_the_calibration_never_scores_a_state_it_avoids():
    """A start state of seeds below --avoid-starts is stepped through, not scored: with every
    state of the expert's episode from env.reset avoided, nothing is."""
    env = readjax.envs.make(TASK)
    states = [s for s, _ in calibration.expert_states(env, 0, "reset")]
    every = {calibration.state_id(env, s) for s in states}
    found = {"ids": [], "skipped": 0}
    assert list(calibration.expert_states(env, 0, "reset", every, found)) == [] and found["skipped"] == len(states)
    assert calibration.state_id(env, env.reset(jax.random.key(0))) in every


@pytest.mark.slow       # 7 s alone on the 2-core CPU: the full suite only
def test_sort_and_sandwich_starts_are_identified_by_their_configuration():
    """Sort's starts jitter the cubes of a level's few configurations, Make Sandwich's are spot
    layouts: a state's identity is its configuration, so jittered starts of one configuration are
    one identity (sort1: its 14 configurations), and env.reset_random can draw one of them."""
    from readjax.envs.rocobench import sort
    env = readjax.envs.make("sort/sort1")
    assert calibration.identity_source(env) == "configuration"
    ids = calibration.start_ids(env, range(200))
    assert len(set(ids)) == len(sort.level_configs("sort1")) == 14
    twin = next(s for s in range(1, 200) if ids[s] == ids[0])
    a, b = env.reset(jax.random.key(0)), env.reset(jax.random.key(twin))
    assert not np.array_equal(np.asarray(env.features(a)), np.asarray(env.features(b)))      # jittered apart
    drawn = [calibration.state_id(env, env.reset_random(jax.random.key(s))) for s in range(1000, 1040)]
    assert set(drawn) & set(ids)          # reset_random can start from a level's configuration: avoided
    assert calibration.identity_source(readjax.envs.make("sandwich/recipe1")) == "configuration"
    assert calibration.identity_source(readjax.envs.make("sweep/Y1_G1")) == "features"


def test_a_positive_threshold_is_named_where_it_starts():
    """positive_note names exactly the positive thresholds; record_alphas reads a calibration record's
    joint and per-agent ones."""
    cal = {"alpha": -0.02, "local": {"agents": {"Alice": {"alpha": 0.013}, "Bob": {"alpha": 0.0}}}}
    assert calibration.record_alphas(cal) == {"ReAd-J": -0.02, "ReAd-S Alice": 0.013, "ReAd-S Bob": 0.0}
    assert calibration.record_alphas(None) == {}
    note = calibration.positive_note("sweep/Y2_G2", calibration.record_alphas(cal))
    assert note.startswith("NOTE:") and "(ReAd-S Alice 0.013)" in note and "Bob" not in note and "ReAd-J" not in note
    assert calibration.positive_note("t", {"ReAd-J": -0.1, "ReAd-S Bob": 0.0}) is None
    assert calibration.positive_note("t", {}) is None


@pytest.mark.slow       # 5 s on the 2-core CPU: the full suite only
def test_evaluate_notes_a_positive_threshold_in_its_summary(critic_dir, tmp_path):
    """summary.md and summary.json carry the NOTE for a run that starts ReAd from a positive threshold,
    and not for a negative one."""
    from experiments import evaluate
    common = ["--task", TASK, "--method", "read-j", "--llm", "noisy-oracle:eps=0.3", "--critic", str(critic_dir),
              "--seeds", "1", "--progress", "false", "--max-replans", "1", "--first-seed", "5"]
    for threshold, noted in (("0.1", True), ("-0.1", False)):
        out = tmp_path / threshold
        evaluate.main(common + ["--threshold", threshold, "--out", str(out)])
        notices = json.loads((out / "summary.json").read_text())["notices"]
        lines = [n for n in notices if n.startswith("NOTE: ReAd's starting threshold")]
        assert len(lines) == noted and (f"(ReAd-J {threshold})" in lines[0] if noted else True)
        assert (f"is positive (ReAd-J {threshold})" in (out / "summary.md").read_text()) == noted
