"""A tiny OpenAI-compatible chat-completions server on loopback for tests.

Each POST to ``/v1/chat/completions`` is recorded (parsed JSON body) and answered by
the next scripted behaviour (the last one repeats):
  ("content", text)        200 with message.content = text
  ("refusal", text)        200 with message.content = None, message.refusal = text
  ("status", code)         an HTTP error with an OpenAI-style error body
  ("status", code, message) the same with this error message
  ("sleep", seconds, text) sleeps, then answers like ("content", text)
  ("raw", text)            200 with a body that is not JSON
"""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


class FakeChatServer:
    def __init__(self, script):
        self.script = list(script)
        self.requests: list[dict] = []
        self.paths: list[str] = []
        self._lock = threading.Lock()
        owner = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep test output clean
                pass

            def do_POST(self):
                n = int(self.headers.get("Content-Length") or 0)
                body = self.rfile.read(n)
                with owner._lock:
                    owner.paths.append(self.path)
                    owner.requests.append(json.loads(body or b"{}"))
                    k = len(owner.requests) - 1
                    step = owner.script[min(k, len(owner.script) - 1)]
                kind = step[0]
                try:
                    if kind == "status":
                        msg = step[2] if len(step) > 2 else f"scripted failure {step[1]}"
                        self._send(step[1], {"error": {"message": msg,
                                                       "type": "server_error", "code": None}})
                    elif kind == "raw":
                        data = step[1].encode()
                        self.send_response(200)
                        self.send_header("Content-Type", "text/plain")
                        self.send_header("Content-Length", str(len(data)))
                        self.end_headers()
                        self.wfile.write(data)
                    elif kind == "sleep":
                        time.sleep(step[1])
                        self._send(200, owner.completion(step[2], None))
                    elif kind == "refusal":
                        self._send(200, owner.completion(None, step[1]))
                    else:
                        self._send(200, owner.completion(step[1], None))
                except (BrokenPipeError, ConnectionResetError):  # the client gave up (timeout)
                    pass

            def _send(self, code, doc):
                data = json.dumps(doc).encode()
                self.send_response(code)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(data)))
                self.end_headers()
                self.wfile.write(data)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    @staticmethod
    def completion(content, refusal):
        return {"id": "chatcmpl-test", "object": "chat.completion", "created": 0, "model": "fake-vlm",
                "choices": [{"index": 0, "finish_reason": "stop",
                             "message": {"role": "assistant", "content": content, "refusal": refusal}}],
                "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)


# ---------------------------------------------------------------- shared by the openai reasoner tests

#: a well-formed three-step reply, and the candidate labels it fits
GOOD = {"task": "drink water", "object": "mug",
        "parts": [{"name": "body", "affordance": "holds the drink"}, {"name": "handle", "affordance": "grip"}],
        "part": "handle", "affordance": "grasp the handle to lift and tilt", "reasoning": "a mug serves drinking"}
CANDS = ["mug", "hammer", "knife"]


def clear_proxy_env(monkeypatch) -> None:
    """No proxy and no OpenAI settings from the environment: the tests talk to 127.0.0.1 only."""
    for k in ("HTTP_PROXY", "HTTPS_PROXY", "ALL_PROXY", "http_proxy", "https_proxy", "all_proxy",
              "OPENAI_BASE_URL", "AFFORDGRASP_OPENAI_BASE_URL", "AFFORDGRASP_VLM_MODEL", "OPENAI_API_KEY"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("NO_PROXY", "127.0.0.1,localhost")


def make_reasoner(server, max_retries: int = 2, **kw):
    """The registered openai reasoner pointed at ``server``."""
    from affordgrasp import registry

    cfg = {"base_url": server.base_url, "model": "fake-vlm", "api_key": "test-key", "timeout_s": 2.0,
           "max_retries": max_retries, "retry_base_delay_s": 0.01}
    cfg.update(kw)
    return registry.create("reasoner", "openai", **cfg)
