"""`python -m experiments.report`: one self-contained HTML file, checked in a real headless Chromium
over the DevTools protocol (no network): it loads with no console error or exception, a
screenshot shows the summary table, and the state text of a known step, the LLM answers and the
verdicts are on the page; hostile LLM answers stay text.

Chromium comes from the system packages (`apt-get install -y chromium`); the CDP client is the
`websockets` package. Either missing: the browser tests skip, saying which.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import re
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import readjax.envs
from experiments import report
from readjax.planning import replay
from test_replay import CRAMPED, SANDWICH, logged_runs

pytestmark = pytest.mark.xdist_group("critic_runs")     # on test_replay.py's worker, which makes the runs once

BROWSER = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)
HOSTILE = '<script>console.error("injected")</script><img src=x onerror="console.error(1)">&amp; </details>'


class Chromium:
    """A headless Chromium and one page, driven over the DevTools protocol."""

    def __init__(self, width: int = 1280, height: int = 1000):
        from websockets.sync.client import connect
        self.profile = tempfile.mkdtemp(prefix="chromium-")
        self.proc = subprocess.Popen(
            [BROWSER, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--hide-scrollbars",
             "--remote-debugging-port=0", f"--user-data-dir={self.profile}", f"--window-size={width},{height}",
             "about:blank"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
        deadline, url = time.time() + 60, None
        for line in self.proc.stderr:
            m = re.search(r"DevTools listening on (ws://\S+)", line)
            if m:
                url = m.group(1)
                break
            if time.time() > deadline:
                break
        assert url, "chromium did not start its DevTools endpoint"
        port = url.split(":")[2].split("/")[0]
        pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json"))
        self.stack = contextlib.ExitStack()
        self.ws = self.stack.enter_context(
            connect(next(p for p in pages if p["type"] == "page")["webSocketDebuggerUrl"], max_size=None))
        self.n, self.events = 0, []
        for method in ("Runtime.enable", "Log.enable", "Page.enable"):
            self.call(method)

    def call(self, method: str, **params) -> dict:
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv(timeout=60))
            if msg.get("id") == self.n:
                assert "error" not in msg, msg
                return msg["result"]
            self.events.append(msg)

    def load(self, path: Path) -> None:
        self.events.clear()
        self.call("Page.navigate", url=path.resolve().as_uri())
        while not any(e.get("method") == "Page.loadEventFired" for e in self.events):
            self.events.append(json.loads(self.ws.recv(timeout=60)))
        self.eval("new Promise(r => setTimeout(r, 300))")        # late errors show up too

    def eval(self, js: str):
        r = self.call("Runtime.evaluate", expression=js, returnByValue=True, awaitPromise=True)
        assert "exceptionDetails" not in r, r
        return r["result"].get("value")

    def errors(self) -> list[str]:
        out = []
        for e in self.events:
            m, p = e.get("method"), e.get("params", {})
            if m == "Runtime.exceptionThrown":
                out.append(json.dumps(p["exceptionDetails"])[:300])
            elif m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(" ".join(str(a.get("value")) for a in p.get("args", [])))
            elif m == "Log.entryAdded" and p["entry"].get("level") == "error":
                out.append(p["entry"].get("text", ""))
        return out

    def screenshot(self, full: bool = False) -> bytes:
        return base64.b64decode(self.call("Page.captureScreenshot", format="png", captureBeyondViewport=full)["data"])

    def close(self):
        try:
            self.stack.close()
        finally:
            self.proc.terminate()
            self.proc.wait(timeout=30)
            shutil.rmtree(self.profile, ignore_errors=True)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    return logged_runs(tmp_path_factory)


@pytest.fixture(scope="module")
def page(runs):
    """report.html of the cramped_room run (the first episode animated), with one LLM answer made hostile."""
    folder = runs["base"] / "report-cramped"
    folder.mkdir(exist_ok=True)
    for name in ("run.json", "summary.md", "summary.png", "summary.json"):
        shutil.copy(runs["cramped"] / name, folder / name)
    with open(folder / "episodes.jsonl", "w") as fh:
        for line in (runs["cramped"] / "episodes.jsonl").read_text().splitlines():
            rec = json.loads(line)
            for s in rec["steps"]:
                for q in s["queries"]:
                    if q.get("parse_error") and rec["method"] == "central":
                        q["response"] = HOSTILE
            fh.write(json.dumps(rec) + "\n")
    return report.main([str(folder), "--replays", "1"])


@pytest.fixture(scope="module")
def browser():
    if BROWSER is None:
        pytest.skip("no chromium on PATH: apt-get install -y chromium (Debian) to run the browser tests")
    pytest.importorskip("websockets.sync.client", reason="the DevTools client needs the websockets package")
    b = Chromium()
    yield b
    b.close()


@pytest.mark.slow       # 26 s on the 2-core CPU: the full suite only
def test_the_page_is_one_self_contained_file(page):
    text = page.read_text()
    assert text.count("<script>") == 1                            # ours; none from an LLM answer
    assert not re.search(r"""(src|href)=["']?(https?:|//|file:)""", text)
    srcs = re.findall(r'<img[^>]* src="([^"]+)"', text)
    assert srcs and all(s.startswith(("data:image/png;base64,", "data:image/gif;base64,")) for s in srcs)
    assert any(s.startswith("data:image/gif") for s in srcs)      # the first episode's replay
    assert "SIMULATED LLM" in text
    assert html_escaped(HOSTILE) in text


def html_escaped(s: str) -> str:
    import html
    return html.escape(s, quote=True)


@pytest.mark.slow       # 10 s on the 2-core CPU: the full suite only
def test_loads_in_chromium_without_errors_and_shows_the_table(page, browser, tmp_path):
    browser.load(page)
    assert browser.errors() == []
    assert browser.eval("document.title").startswith("readjax report")
    table = browser.eval("document.querySelector('table.summary').innerText")
    for word in (CRAMPED, "read-j", "read-s", "central", "SR", "NQ"):
        assert word in table
    png = browser.screenshot()
    (tmp_path / "report.png").write_bytes(png)
    im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    assert len(png) > 20_000 and im.shape[1] == 1280
    assert len(np.unique(im.reshape(-1, 3), axis=0)) > 50         # text, table and figure, not a blank page
    # the table is on screen: its box starts within the first screenful
    assert 0 < browser.eval("document.querySelector('table.summary').getBoundingClientRect().top") < 1000


def test_a_known_step_is_on_the_page_with_its_state_text_answers_and_verdicts(runs, page, browser):
    rec = replay.find(replay.read_log(runs["cramped"]), CRAMPED, "read-s", 0)
    env = readjax.envs.make(CRAMPED)
    rep = replay.replay(env, rec, render=False)
    t = next(s["t"] for s in rec["steps"] if s["feedback"])      # a step with rejected proposals
    browser.load(page)
    browser.eval("document.getElementById('expand').click()")
    episode = ("Array.from(document.querySelectorAll('details.episode'))"
               ".find(d => d.dataset.key === 'overcooked/cramped_room read-s seed 0')")
    step = browser.eval(f"{episode}.querySelector('details.step[data-step=\"{t}\"]').innerText")
    assert rep.steps[t].state_text.splitlines()[0] in step
    assert " ".join(rep.steps[t].state_text.split()) in " ".join(step.split())
    for v in rep.steps[t].proposals:
        assert v["verdict"] in step
    assert "advantage" in step and "threshold" in step
    assert browser.errors() == []
    # the hostile answer shows as text, and ran nothing
    assert HOSTILE in browser.eval("document.body.innerText")
    assert browser.eval("document.querySelectorAll('script').length") == 1
    assert browser.eval("document.querySelectorAll('img[src=\"x\"]').length") == 0


def test_a_reproduce_table_folder_leads_with_its_table(runs, tmp_path):
    root = tmp_path / "disturbance"
    (root / "n3").mkdir(parents=True)
    for name in ("episodes.jsonl", "run.json", "summary.md", "summary.png"):
        shutil.copy(runs["disturbed"] / name, root / "n3" / name)
    (root / "table.md").write_text("# Table 1\n\n| method | n = 3 |\n|---|---|\n| Central Plan | **0.0** |\n")
    shutil.copy(runs["disturbed"] / "summary.png", root / "table.png")
    text = report.main([str(root), "--replays", "0"]).read_text()
    assert text.index("<strong>0.0</strong>") < text.index("Episodes")
    assert "n3" in text and "reset at step 3" in text and "environment reset to its start state" in text
    assert text.count("<img") == 2 and "image/gif" not in text     # table.png and n3's summary.png


def test_a_tabletop_run(runs, tmp_path):
    out = report.main([str(runs["sandwich"]), "--replays", "1", "--out", str(tmp_path / "r.html")])
    text = out.read_text()
    assert "sandwich/recipe1" in text and "physics" in text and "dialog" in text
    assert text.count("image/gif") == 1


@pytest.mark.parametrize("make, message", [
    (lambda d: d / "missing", "is not a folder"),
    (lambda d: d, "holds no episodes.jsonl"),
])
def test_bad_input_is_one_line(tmp_path, capsys, make, message):
    with pytest.raises(SystemExit) as e:
        from readjax import config
        config.guard(report.main, [str(make(tmp_path))])
    err = capsys.readouterr().err
    assert e.value.code == 2 and message in err and err.count("\n") == 1
