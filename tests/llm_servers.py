"""Local HTTP servers for the openai backend's tests: a fault server (500, 429, garbage JSON,
hangs, flaky, 401, a key echoed in the answer or half of it in a 500 body, a 1 MB answer, a body
or headers trickled one byte every 0.5 s), llama-cpp-python's real OpenAI-compatible server
running SmolLM2, and (benchmarks) llama.cpp's own batching `llama-server`."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

OK_TEXT = "NAME Agent0 ACTION north\nNAME Agent1 ACTION interact\n"
BIG_CHARS = 1_000_000       # the answer of mode "big"
TRICKLE_SECONDS = 0.5       # modes "trickle" / "trickle-headers": one byte this often ...
TRICKLE_BYTES = 16          # ... for this many bytes (8 s), then the rest at once


def _ok_body(text=OK_TEXT):
    return {"id": "x", "object": "chat.completion", "created": 0, "model": "m",
            "choices": [{"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": text}}],
            "usage": {"prompt_tokens": 11, "completion_tokens": 7, "total_tokens": 18}}


class FaultServer:
    """base_url(mode) -> http://127.0.0.1:PORT/MODE/v1; `hits[mode]` counts requests; `bodies[mode]` is
    the JSON body of that mode's last request (None when it was not JSON)."""

    def __init__(self):
        self.hits: dict[str, int] = {}
        self.headers_seen: list[str] = []
        self.bodies: dict[str, dict | None] = {}
        self.cut: dict[str, int] = {}      # trickled answers the client hung up on, by mode
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *a):
                pass

            def do_POST(self):
                mode = self.path.strip("/").split("/")[0]
                server.hits[mode] = server.hits.get(mode, 0) + 1
                server.headers_seen.append(self.headers.get("Authorization", ""))
                raw = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                try:
                    server.bodies[mode] = json.loads(raw)
                except ValueError:
                    server.bodies[mode] = None
                auth = self.headers.get("Authorization", "")
                key = auth.removeprefix("Bearer ")
                if mode == "echo":          # a debugging proxy that hands the key back inside the answer
                    return self._send(200, _ok_body(OK_TEXT + f"(debug: you sent {auth!r}, key={key})\n"))
                if mode == "500-partial":   # an error body quoting all but the last 2 characters of the key
                    return self._send(500, {"error": {"message": f"invalid key {key[:-2]}.."}})
                if mode == "big":
                    return self._send(200, _ok_body(OK_TEXT + "x" * (BIG_CHARS - len(OK_TEXT))))
                if mode == "huge":          # a body past any limit (9 MB)
                    return self._send(200, _ok_body(OK_TEXT + "x" * 9_000_000))
                if mode in ("trickle", "trickle-headers"):
                    return self._trickle(mode, _ok_body(), headers=mode == "trickle-headers")
                if mode == "hang":
                    time.sleep(3)
                    return self._send(200, _ok_body())
                if mode == "garbage":
                    return self._send(200, b"{not json at all", raw=True)
                if mode == "flaky" and server.hits[mode] <= 2:
                    return self._send(503, {"error": {"message": "overloaded"}})
                if mode in ("500", "429", "401"):
                    # A hostile server echoing the caller's key: the backend must not repeat it.
                    return self._send(int(mode), {"error": {"message": f"fault, your key was {auth}"}})
                return self._send(200, _ok_body())

            def _trickle(self, mode, body, headers):
                """Every byte arrives well within any per-read timeout, the whole takes 8 s."""
                data = json.dumps(body).encode()
                head = (f"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\n"
                        f"Content-Length: {len(data)}\r\n\r\n").encode()
                wire, start = head + data, 0 if headers else len(head)
                try:
                    self.wfile.write(wire[:start])
                    for i in range(start, start + TRICKLE_BYTES):
                        self.wfile.write(wire[i:i + 1])
                        time.sleep(TRICKLE_SECONDS)
                    self.wfile.write(wire[start + TRICKLE_BYTES:])
                except (BrokenPipeError, ConnectionResetError):
                    server.cut[mode] = server.cut.get(mode, 0) + 1
                self.close_connection = True

            def _send(self, code, body, raw=False):
                data = body if raw else json.dumps(body).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                try:
                    self.wfile.write(data)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        threading.Thread(target=self.httpd.serve_forever, daemon=True).start()

    def base_url(self, mode: str) -> str:
        return f"http://127.0.0.1:{self.port}/{mode}/v1"

    def close(self):
        self.httpd.shutdown()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_llama_server(model_path: str, timeout: float = 120.0, threads: int | None = None):
    """llama-cpp-python's OpenAI-compatible server on 127.0.0.1; returns (process, base_url).
    `threads`: llama.cpp's --n_threads and --n_threads_batch (None: the server's defaults)."""
    import tempfile
    port = free_port()
    log = tempfile.NamedTemporaryFile(prefix="llama_server_", suffix=".log", delete=False)
    # The server logs a lot: to a file, never a pipe nobody reads (a full pipe blocks it).
    proc = subprocess.Popen([sys.executable, "-m", "llama_cpp.server", "--model", model_path, "--host", "127.0.0.1",
                             "--port", str(port), "--n_ctx", "4096", "--model_alias", "smollm2",
                             *([] if threads is None else ["--n_threads", str(threads), "--n_threads_batch", str(threads)])],
                            stdout=log, stderr=subprocess.STDOUT)
    return _wait_ready(proc, log.name, f"http://127.0.0.1:{port}", "/v1/models", "llama_cpp.server", timeout)


def _wait_ready(proc, log_path: str, url: str, probe: str, name: str, timeout: float):
    """(proc, url/v1) once GET url+probe answers 200; a RuntimeError with the log's tail when the
    server exits first, or when it does not answer within `timeout` (then it is killed)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"{name} exited: {open(log_path).read()[-2000:]}")
        try:
            with urllib.request.urlopen(url + probe, timeout=1) as r:
                if r.status == 200:
                    return proc, url + "/v1"
        except OSError:
            time.sleep(0.5)
    proc.kill()
    raise RuntimeError(f"{name} did not start")


def start_llama_cpp_server(binary: str, model_path: str, parallel: int = 1, threads: int | None = None,
                           ctx_per_slot: int = 4096, timeout: float = 120.0):
    """llama.cpp's own `llama-server` (benchmarks/build_llama_server.sh builds it from the
    llama-cpp-python sdist's vendored llama.cpp) with `parallel` slots and continuous batching, on
    127.0.0.1; returns (process, base_url). Each slot gets `ctx_per_slot` tokens of context."""
    import tempfile
    port = free_port()
    log = tempfile.NamedTemporaryFile(prefix="llama_cpp_server_", suffix=".log", delete=False)
    proc = subprocess.Popen([binary, "-m", model_path, "--host", "127.0.0.1", "--port", str(port),
                             "--parallel", str(parallel), "-c", str(ctx_per_slot * parallel), "--cont-batching",
                             "--alias", "smollm2", *([] if threads is None else ["-t", str(threads), "-tb", str(threads)])],
                            stdout=log, stderr=subprocess.STDOUT)
    return _wait_ready(proc, log.name, f"http://127.0.0.1:{port}", "/health", "llama-server", timeout)


KEY_ENV = "READJAX_TEST_KEY"    # the variable the tests put their fake key in
SECRET = "sk-test-0123456789abcdefXYZ"
MESSAGES = [{"role": "user", "content": "plan"}]


def openai_backend(url, **cfg):
    """The openai backend against a local server, its key read from KEY_ENV."""
    from readjax.planning.llm.openai_client import OpenAIBackend, OpenAIConfig
    return OpenAIBackend(OpenAIConfig(**{"model": "m", "base_url": url, "api_key_env": KEY_ENV, **cfg}))
