"""A scripted fake LLM server on 127.0.0.1 for the designer tests (no network, no real API).

Speaks enough of the Anthropic Messages API (`POST /v1/messages`) and the OpenAI chat
API (`POST /v1/chat/completions`) for the real SDKs. Every request takes the next
behaviour from a queue:

    with FakeLLMServer() as srv:
        srv.push(status(429), reply("```python ...```"))
        client = anthropic.Anthropic(api_key="test", base_url=srv.anthropic_url)

Behaviours: `reply(text)`, `status(code)` (with a `retry-after-ms` header so SDK
retries are quick), `slow(seconds)` (answers only after the client's timeout),
`refusal(text)` (Anthropic stop_reason "refusal"; OpenAI `message.refusal`). With
the queue empty the server answers 500 with `x-should-retry: false`. Every request is
recorded in `srv.requests` as (path, json body), its headers in `srv.headers`.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer


@dataclass(frozen=True)
class Behaviour:
    kind: str  # reply | status | slow | refusal
    text: str = ""
    code: int = 200
    seconds: float = 0.0
    stop_reason: str | None = None
    retry_after_ms: int = 1


def reply(text: str, stop_reason: str | None = None) -> Behaviour:
    return Behaviour("reply", text=text, stop_reason=stop_reason)


def status(code: int, retry_after_ms: int = 1) -> Behaviour:
    return Behaviour("status", code=code, retry_after_ms=retry_after_ms)


def slow(seconds: float, text: str = "too late") -> Behaviour:
    return Behaviour("slow", text=text, seconds=seconds)


def refusal(text: str = "I can't help with that.") -> Behaviour:
    return Behaviour("refusal", text=text)


_ANTHROPIC_ERRORS = {400: "invalid_request_error", 401: "authentication_error", 404: "not_found_error",
                     429: "rate_limit_error", 500: "api_error", 529: "overloaded_error"}


class FakeLLMServer:
    def __init__(self):
        self.queue: deque[Behaviour] = deque()
        self.requests: list[tuple[str, dict]] = []
        self.headers: list[dict[str, str]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._counter = 0
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.0"

            def log_message(self, *args):  # keep pytest output clean
                pass

            def do_POST(self):  # noqa: N802
                try:
                    server._handle(self)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.anthropic_url = self.url
        self.openai_url = f"{self.url}/v1"
        self._thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    # --- lifecycle -------------------------------------------------------------

    def start(self) -> "FakeLLMServer":
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(timeout=5)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # --- scripting -------------------------------------------------------------

    def push(self, *behaviours: Behaviour):
        with self._lock:
            self.queue.extend(behaviours)

    def reset(self):
        with self._lock:
            self.queue.clear()
            self.requests.clear()
            self.headers.clear()

    @property
    def bodies(self) -> list[dict]:
        return [b for _, b in self.requests]

    # --- serving ---------------------------------------------------------------

    def _send(self, h: BaseHTTPRequestHandler, code: int, payload: dict, headers: dict | None = None):
        data = json.dumps(payload).encode()
        h.send_response(code)
        h.send_header("Content-Type", "application/json")
        h.send_header("Content-Length", str(len(data)))
        for k, v in (headers or {}).items():
            h.send_header(k, v)
        h.end_headers()
        h.wfile.write(data)

    def _handle(self, h: BaseHTTPRequestHandler):
        length = int(h.headers.get("Content-Length") or 0)
        body = json.loads(h.rfile.read(length) or b"{}")
        path = h.path.split("?")[0]
        if path not in ("/v1/messages", "/v1/chat/completions"):
            self._send(h, 404, {"error": {"message": f"fake server: no route {path}", "type": "not_found"}})
            return
        with self._lock:
            self.requests.append((path, body))
            self.headers.append({k.lower(): v for k, v in h.headers.items()})
            behaviour = self.queue.popleft() if self.queue else None
            self._counter += 1
            n = self._counter
        anthropic = path == "/v1/messages"
        if behaviour is None:
            self._error(h, anthropic, 500, "fake server: no scripted behaviour left", {"x-should-retry": "false"})
            return
        if behaviour.kind == "status":
            self._error(h, anthropic, behaviour.code, f"fake server: scripted HTTP {behaviour.code}",
                        {"retry-after-ms": str(behaviour.retry_after_ms)})
            return
        if behaviour.kind == "slow":
            if self._stop.wait(behaviour.seconds):
                return
        text = behaviour.text
        refused = behaviour.kind == "refusal"
        model = body.get("model", "fake-model")
        n_in = sum(len(str(m.get("content", ""))) for m in body.get("messages", [])) // 4
        n_out = max(1, len(text) // 4)
        if anthropic:
            stop = "refusal" if refused else (behaviour.stop_reason or "end_turn")
            self._send(h, 200, {"id": f"msg_fake_{n}", "type": "message", "role": "assistant", "model": model,
                                "content": [{"type": "text", "text": text}], "stop_reason": stop,
                                "stop_sequence": None, "usage": {"input_tokens": n_in, "output_tokens": n_out}})
        else:
            message = {"role": "assistant", "content": None if refused else text}
            if refused:
                message["refusal"] = text
            finish = behaviour.stop_reason or "stop"
            self._send(h, 200, {"id": f"chatcmpl-fake-{n}", "object": "chat.completion", "created": int(time.time()),
                                "model": model, "choices": [{"index": 0, "message": message, "finish_reason": finish,
                                                             "logprobs": None}],
                                "usage": {"prompt_tokens": n_in, "completion_tokens": n_out,
                                          "total_tokens": n_in + n_out}})

    def _error(self, h, anthropic: bool, code: int, message: str, headers: dict):
        if anthropic:
            payload = {"type": "error", "error": {"type": _ANTHROPIC_ERRORS.get(code, "api_error"), "message": message}}
        else:
            payload = {"error": {"message": message, "type": "server_error" if code >= 500 else "invalid_request_error",
                                 "code": code}}
        self._send(h, code, payload, headers)
