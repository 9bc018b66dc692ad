"""The paper tables' honest rows and multiplicity control: copies of another method's episodes
marked "= X" and left out of the Holm family, the star on the Holm-adjusted p, raw and adjusted
p side by side in table.csv, cells without pairs untested, and cells whose critic fails its gate
marked †; a table over K critics (each critic's cells kept, pooled with their range, starred
only where every critic's test holds); the roco table's alpha = 0 columns."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from readjax import stats
from readjax.paper import tables
from readjax.planning import summary


def _episodes(task, method, success, nq, es, seeds=None):
    seeds = range(len(success)) if seeds is None else seeds
    return [{"task": task, "method": method, "seed": i, "llm": "noisy-oracle:eps=0.3", "success": bool(s), "nq": q,
             "es": e, "prompt_tokens": 1, "completion_tokens": 1, "cache_hits": 0, "parse_errors": 0,
             "failed_queries": 0, "simulated": True, "steps": [], "complete": True}
            for i, s, q, e in zip(seeds, success, nq, es)]


def _roco(copy_level_of_mindagent: str = "sweep/Y1_G1", seeds=None):
    """Every roco method on every level, 10 seeds: ReAct's episodes are Central Plan's on every
    level, MindAgent's only on one level; the others are drawn apart."""
    rng = np.random.default_rng(1)
    eps = []
    for t in tables.ROCO_LEVELS:
        central = (rng.random(10) < 0.3, rng.integers(10, 20, 10).astype(float), rng.integers(15, 20, 10).astype(float))
        for m in tables.runs_of("roco")[0].methods:
            if m in ("central", "react") or (m == "mindagent" and t == copy_level_of_mindagent):
                eps += _episodes(t, m, *central)
            else:
                p = 0.9 if m == "read-j" else 0.5
                eps += _episodes(t, m, rng.random(10) < p, rng.integers(10, 40, 10).astype(float),
                                 rng.integers(10, 20, 10).astype(float),
                                 seeds=seeds if (seeds is not None and m == "roco" and t == "sweep/Y1_G1") else None)
    return tables.build("roco", {"runs": summary.summarize(eps)})


def _text(table, row: str, group: str, metric: str) -> str:
    """The text of one cell of table.md."""
    line = next(x for x in table.markdown().splitlines() if x.startswith(f"| {row} |"))
    titles = [f"{g} {m}" for g in table.groups() for m in table.metrics]
    return line.strip("|").split(" | ")[1 + titles.index(f"{group} {metric}")].strip()


def test_a_copied_row_is_marked_and_left_out_of_the_family(tmp_path):
    table = _roco()
    react = [c for c in table.cells if c.group == "ReAct"]
    assert react and all(c.copy_of == "Central Plan" for c in react)          # every level and the average
    assert all(c.comparison is not None and c.comparison.p_adjusted == {} for c in react)
    mind = table.cell("sweep/Y1_G1", "MindAgent")
    assert mind.copy_of == "Central Plan" and table.cell("sweep/Y1_G2", "MindAgent").copy_of == ""
    assert table.cell("average", "MindAgent").copy_of == ""                   # the pooled episodes differ
    assert all(c.copy_of == "" for c in table.cells if c.group == "Central Plan")
    # the family: every other cell's tests (6 methods x 15 columns x 3 metrics, less the copies' and
    # the tests without a p)
    tested = [(c, m) for c in table.cells if c.comparison and not c.copy_of for m in tables.METRICS
              if c.comparison.p[m] is not None]
    assert table.family == len(tested) == (6 * 15 - 15 - 1) * 3
    md = table.markdown()
    row = next(line for line in md.splitlines() if line.startswith("| sweep/Y1_G1 |"))
    assert row.count("= Central Plan") == 2 * 3                              # ReAct and MindAgent, 3 metrics
    assert "Every cell: ReAct = Central Plan." in md
    assert f"Holm family: the {table.family} tests of this table" in md
    assert "exact McNemar test" in md and "Wilcoxon signed-rank test" in md
    table.write_csv(tmp_path / "t.csv")
    lines = list(csv.DictReader(open(tmp_path / "t.csv")))
    r = next(x for x in lines if x["row"] == "sweep/Y1_G1" and x["group"] == "ReAct" and x["metric"] == "SR")
    assert r["copy_of"] == "Central Plan" and r["p_holm"] == "" and r["p_value"] == "1"


def test_the_star_and_the_csv_carry_the_holm_adjusted_p(tmp_path):
    table = _roco()
    family = [(c, m) for c in table.cells if c.comparison and c.comparison.p_adjusted for m in c.comparison.p_adjusted]
    adjusted = stats.holm([c.comparison.p[m] for c, m in family])
    assert [c.comparison.p_adjusted[m] for c, m in family] == pytest.approx(adjusted)
    # raw p < 0.05 on some level cells (ReAd-J's 0.9 against 0.3), none survives the family of ~220
    raw_only = [(c, m) for c, m in family if c.comparison.p[m] < 0.05 and c.row != "average"]
    assert raw_only and not any(c.comparison.differs(m) for c, m in raw_only)
    avg = table.cell("average", "ReAd-J")
    assert avg.comparison.p_adjusted["SR"] < 0.05 and "*" in _text(table, "average", "ReAd-J", "SR")
    c, m = raw_only[0]
    assert "*" not in _text(table, c.row, c.group, m)
    table.write_csv(tmp_path / "t.csv")
    lines = list(csv.DictReader(open(tmp_path / "t.csv")))
    r = next(x for x in lines if x["row"] == "average" and x["group"] == "ReAd-J" and x["metric"] == "SR")
    assert r["test"] == "mcnemar_exact" and r["pairs"] == str(10 * 14) and r["holm_family"] == str(table.family)
    assert float(r["p_holm"]) == pytest.approx(avg.comparison.p_adjusted["SR"], rel=1e-5)
    assert float(r["p_value"]) == pytest.approx(avg.comparison.p["SR"], rel=1e-5)
    assert next(x for x in lines if x["row"] == "average" and x["group"] == "ReAd-J"
                and x["metric"] == "NQ")["test"] == "wilcoxon_signed_rank"


def test_a_cell_whose_seeds_differ_from_its_references_is_not_tested():
    table = _roco(seeds=[0, 1, 2, 3, 4, 5, 6, 7, 8, 11])
    c = table.cell("sweep/Y1_G1", "RoCo")
    assert c.comparison.pairs == 0 and c.comparison.p["SR"] is None and "seeds differ" in c.comparison.unpaired
    assert table.cell("average", "RoCo").comparison.unpaired                   # its pooled pairs differ too
    assert "No test where a cell's seeds differ from its reference's: sweep/Y1_G1 / RoCo" in table.markdown()


def test_cells_whose_critic_fails_its_gate_are_marked_with_the_reason():
    table = tables.mark_gate(_roco(), {("sweep/Y1_G2", None): "held-out R^2 -0.100 on its worst head"},
                             {"read-j", "read-s"})
    assert table.cell("sweep/Y1_G2", "ReAd-J").gate == "sweep/Y1_G2: held-out R^2 -0.100 on its worst head"
    assert table.cell("average", "ReAd-S").gate                                # an average holds that level
    assert table.cell("sweep/Y1_G1", "ReAd-J").gate == "" and table.cell("sweep/Y1_G2", "Central Plan").gate == ""
    assert "†" in _text(table, "sweep/Y1_G2", "ReAd-J", "SR") and "†" in _text(table, "average", "ReAd-J", "ES")
    assert "†" not in _text(table, "sweep/Y1_G2", "RoCo", "SR")
    md = table.markdown()
    assert "† after ours: the cell's critic fails its quality gate" in md and "R^2 -0.100" in md


def test_disturbance_copies_name_the_earlier_method():
    """RoCo-L and RoCo-P with RoCo's episodes (a prompt-blind proposer) are "= RoCo", not tested
    as separate results against ReAd-S."""
    eps, rng = [], np.random.default_rng(2)
    for n in range(4):
        roco = (rng.random(10) < 0.4, rng.integers(10, 20, 10).astype(float), rng.integers(5, 10, 10).astype(float))
        for m in ("read-s", "roco", "roco-l", "roco-p"):
            ep = _episodes("sandwich/recipe3", m, *(roco if m != "read-s" else
                                                    (rng.random(10) < 0.8, np.full(10, 30.0), np.full(10, 6.0))))
            for e in ep:
                e["disturb_at"] = n
            eps += ep
    results = {f"n{n}": summary.summarize([e for e in eps if e["disturb_at"] == n]) for n in range(4)}
    table = tables.build("disturbance", results)
    assert all(table.cell(f"n = {n}", m).copy_of == "RoCo" for n in range(4) for m in ("RoCo-L", "RoCo-P"))
    assert all(table.cell(f"n = {n}", "RoCo").copy_of == "" for n in range(4))
    assert table.family == 4 * 3


def _critic_view(read_j: str):
    """One critic's view of the roco table: Central Plan's episodes the same in every view (the
    method without a critic ran once), ReAd-J's this critic's: "better" succeeds on every seed,
    "same_sr" has Central Plan's successes, "worse" fails every seed; its NQ is Central Plan's + 3
    on every seed, its ES Central Plan's."""
    rng = np.random.default_rng(3)
    eps = []
    for t in tables.ROCO_LEVELS:
        success, nq, es = rng.random(10) < 0.5, rng.integers(10, 20, 10).astype(float), rng.integers(5, 9, 10).astype(float)
        eps += _episodes(t, "central", success, nq, es)
        mine = {"better": np.ones(10, bool), "same_sr": success, "worse": np.zeros(10, bool)}[read_j]
        eps += _episodes(t, "read-j", mine, nq + 3, es)
    return tables.build("roco", {"runs": summary.summarize(eps)})


def test_a_table_over_two_critics_keeps_each_critics_cells_and_pools_them(tmp_path):
    views = [_critic_view("better"), _critic_view("same_sr")]
    table = tables.pool(views, {"read-j", "read-s"})
    c = table.cell("average", "ReAd-J")
    assert [m.ours["SR"][0] for m in c.members] == [views[0].cell("average", "ReAd-J").ours["SR"][0],
                                                     views[1].cell("average", "ReAd-J").ours["SR"][0]]
    low, high = sorted(m.ours["SR"][0] for m in c.members)
    assert c.ours["SR"][0] == pytest.approx((low + high) / 2) and c.spread["SR"][:2] == (low, high) and high == 1.0
    assert c.ours["SR"][1] == pytest.approx(np.mean([m.ours["SR"][1] for m in c.members]))
    central = table.cell("average", "Central Plan")
    assert central.spread == {} and central.ours == views[0].cell("average", "Central Plan").ours   # ran once
    text = _text(table, "average", "ReAd-J", "SR")
    assert text.startswith(f"{c.ours['SR'][0]:.2f} ± {c.ours['SR'][1]:.2f} [{low:.2f}, 1.00]")
    md = table.markdown()
    assert "2 critics per task" in md and "holds for every one of the 2 critics" in md
    table.write_csv(tmp_path / "t.csv")
    lines = [x for x in csv.DictReader(open(tmp_path / "t.csv")) if x["row"] == "average" and x["metric"] == "SR"]
    mine = {x["critic"]: x for x in lines if x["group"] == "ReAd-J"}
    assert set(mine) == {"0", "1", "mean"}
    assert float(mine["0"]["ours_mean"]) == 1.0 and float(mine["1"]["ours_mean"]) == pytest.approx(low)
    assert mine["0"]["holm_family"] == str(views[0].family) and mine["0"]["star"] == "True"
    assert mine["1"]["star"] == "False" and mine["mean"]["star"] == "False"
    assert float(mine["mean"]["critics_min"]) == pytest.approx(low) and mine["mean"]["critics_sd"]
    assert {x["critic"] for x in lines if x["group"] == "Central Plan"} == {"0", "1", "mean"}


def test_a_pooled_cell_is_starred_only_where_every_critics_test_holds_with_one_sign():
    """Critic 0's SR test holds, critic 1's does not: no star; both hold: a star; both hold with
    opposite signs: no star. NQ (+3 on every seed for every critic) holds everywhere: a star."""
    needs = {"read-j", "read-s"}
    one_fails = tables.pool([_critic_view("better"), _critic_view("same_sr")], needs)
    assert one_fails.cell("average", "ReAd-J").members[0].comparison.differs("SR")
    assert not one_fails.cell("average", "ReAd-J").members[1].comparison.differs("SR")
    assert "*" not in _text(one_fails, "average", "ReAd-J", "SR")
    assert "*" in _text(one_fails, "average", "ReAd-J", "NQ")
    both = tables.pool([_critic_view("better"), _critic_view("better")], needs)
    assert "*" in _text(both, "average", "ReAd-J", "SR")
    opposite = tables.pool([_critic_view("better"), _critic_view("worse")], needs)
    assert all(m.comparison.differs("SR") for m in opposite.cell("average", "ReAd-J").members)
    assert "*" not in _text(opposite, "average", "ReAd-J", "SR")


def test_one_critic_is_the_table_as_it_was():
    view = _critic_view("better")
    assert tables.pool([view], {"read-j"}) is view and not view.views
    assert "Holm family: the " in view.markdown()


def test_the_roco_table_has_the_papers_alpha_0_rule_beside_the_calibrated_threshold():
    rng = np.random.default_rng(4)
    eps = {"runs": [], "alpha0": []}
    for t in tables.ROCO_LEVELS:
        for run, m in (("runs", "read-j"), ("runs", "central"), ("alpha0", "read-j"), ("alpha0", "read-s")):
            eps[run] += _episodes(t, m, rng.random(10) < 0.7, rng.integers(10, 30, 10).astype(float),
                                  rng.integers(5, 9, 10).astype(float))
    table = tables.build("roco", {k: summary.summarize(v) for k, v in eps.items()})
    groups = table.groups()
    assert groups.index("ReAd-J (alpha = 0)") == groups.index("ReAd-J") + 1
    assert groups.index("ReAd-S (alpha = 0)") == groups.index("ReAd-S") + 1
    c = table.cell("sweep/Y1_G1", "ReAd-J (alpha = 0)")
    assert c.method == "read-j" and c.ours is not None and c.comparison.reference == "Central Plan"
    assert c.paper == table.cell("sweep/Y1_G1", "ReAd-J").paper                 # the paper's ReAd: its alpha = 0 rule
    assert table.cell("sweep/Y1_G1", "ReAd-S").ours is None                      # not in this fake's calibrated run
    assert "the paper's rule" in table.markdown()


def test_critics_md_lists_each_critic_of_a_seeds_run_with_its_runs_data(tmp_path):
    run = tmp_path / "critics-seeds2" / "overcooked" / "cramped_room"
    (run / "seed_1").mkdir(parents=True)
    (run / "config.json").write_text('{"mix": null}')
    for i, alpha in ((0, 0.25), (1, -0.5)):
        d = run / f"seed_{i}"
        d.mkdir(exist_ok=True)
        (d / "metrics.json").write_text('{"dataset_steps": 152}')
        (d / "critic.json").write_text(f'{{"behavior": "expert", "calibration": {{"alpha": {alpha}}}}}')
    md = tables.critics_markdown([run / "seed_0", run / "seed_1"])
    rows = md.splitlines()[2:]
    assert rows[0].startswith("| overcooked/cramped_room/seed_0 | expert | 152 ") and " 0.25 " in rows[0]
    assert rows[1].startswith("| overcooked/cramped_room/seed_1 | expert | 152 ") and " -0.5 " in rows[1]
