"""Designer on any OpenAI-compatible chat server (`openai` SDK, `POST /v1/chat/completions`).

For example a local vLLM serving Qwen2.5-72B-Instruct, as in the paper:

    vllm serve Qwen/Qwen2.5-72B-Instruct --tensor-parallel-size 4 --port 8000
    OPENAI_BASE_URL=http://localhost:8000/v1 FCCA_MODEL=Qwen/Qwen2.5-72B-Instruct ...

Configuration (argument first, then environment):
- base URL: `base_url` or `OPENAI_BASE_URL` (default api.openai.com, which then needs a real key);
- key: `api_key` or `OPENAI_API_KEY`, else "EMPTY" (what vLLM accepts without `--api-key`);
- model: `model` or `FCCA_MODEL` (default `DEFAULT_MODEL`);
- `max_retries` (429/5xx/connection, exponential back-off) and `timeout` per try [s].
"""

from __future__ import annotations

import os

from fcca_mj.design.designers.base import (DesignerError, DesignReply, DesignRequest, checked_messages,
                                           connection_error, status_error, timeout_error)
from fcca_mj.design.designers.codeblock import find_python

DEFAULT_MODEL = "Qwen/Qwen2.5-72B-Instruct"


class OpenAIDesigner:
    name = "openai"
    is_llm = True

    def __init__(self, model: str | None = None, base_url: str | None = None, api_key: str | None = None,
                 max_retries: int = 4, timeout: float = 300.0, max_tokens: int = 8192,
                 temperature: float | None = None, extra_body: dict | None = None):
        base_url = base_url or os.environ.get("OPENAI_BASE_URL")
        key = api_key or os.environ.get("OPENAI_API_KEY")
        if not base_url and not key:
            raise DesignerError("openai designer: set OPENAI_BASE_URL (or base_url=...) to a local OpenAI-compatible "
                                "server such as vLLM, e.g. http://localhost:8000/v1, or OPENAI_API_KEY for "
                                "api.openai.com", kind="config")
        try:
            import openai
        except ImportError as err:  # pragma: no cover - a declared dependency
            raise DesignerError(f"openai designer: the `openai` package is missing ({err}); pip install openai",
                                kind="config") from None
        self._sdk = openai
        self.model = model or os.environ.get("FCCA_MODEL") or DEFAULT_MODEL
        self.max_retries, self.timeout, self.max_tokens = int(max_retries), float(timeout), int(max_tokens)
        self.temperature, self.extra_body = temperature, dict(extra_body or {})
        self.client = openai.OpenAI(api_key=key or "EMPTY", base_url=base_url, max_retries=self.max_retries,
                                    timeout=self.timeout)
        self.base_url = str(self.client.base_url).rstrip("/")

    def __repr__(self) -> str:
        return f"OpenAIDesigner(model={self.model!r}, base_url={self.base_url!r})"

    def design(self, request: DesignRequest) -> DesignReply:
        sdk = self._sdk
        messages = [{"role": "system", "content": request.system}] if request.system else []
        messages += checked_messages(self.name, request)
        options = {"max_tokens": self.max_tokens}
        if self.temperature is not None:
            options["temperature"] = self.temperature
        if self.extra_body:
            options["extra_body"] = self.extra_body
        try:
            resp = self.client.chat.completions.create(model=self.model, messages=messages, **options)
        except sdk.APITimeoutError:
            raise timeout_error(self.name, self.base_url, self.timeout, self.max_retries) from None
        except sdk.APIStatusError as err:
            raise status_error(self.name, self.base_url, err.status_code, err.message, self.max_retries) from None
        except sdk.APIConnectionError as err:
            raise connection_error(self.name, self.base_url, err, self.max_retries) from None
        if not resp.choices:
            raise DesignerError(f"{self.name}: the server at {self.base_url} sent no choices", kind="api")
        choice = resp.choices[0]
        msg = choice.message
        refusal = getattr(msg, "refusal", None)
        text = msg.content or refusal or ""
        stop = "refusal" if (refusal and not msg.content) else choice.finish_reason
        usage = None
        if resp.usage is not None:
            usage = {"input_tokens": resp.usage.prompt_tokens, "output_tokens": resp.usage.completion_tokens}
        return DesignReply(text=text, source=find_python(text), model=resp.model or self.model, usage=usage,
                           stop_reason=stop)
