"""Designer on the Anthropic Messages API (the `anthropic` SDK).

Configuration (argument first, then environment):
- key: `api_key` or `ANTHROPIC_API_KEY`; missing -> `DesignerError` at construction, before any training;
- model: `model` or `FCCA_MODEL` (default `DEFAULT_MODEL`);
- base URL: `base_url` or the SDK's own `ANTHROPIC_BASE_URL` (tests point it at 127.0.0.1);
- `max_retries`: the SDK retries 408/409/429/5xx and connection errors with exponential
  back-off (honouring `retry-after`); `timeout` bounds each try [s].
"""

from __future__ import annotations

import os

from fcca_mj.design.designers.base import (DesignerError, DesignReply, DesignRequest, checked_messages,
                                           connection_error, status_error, timeout_error)
from fcca_mj.design.designers.codeblock import find_python

DEFAULT_MODEL = "claude-sonnet-4-5"


class AnthropicDesigner:
    name = "anthropic"
    is_llm = True

    def __init__(self, model: str | None = None, api_key: str | None = None, base_url: str | None = None,
                 max_retries: int = 4, timeout: float = 300.0, max_tokens: int = 8192,
                 temperature: float | None = None):
        key = api_key or os.environ.get("ANTHROPIC_API_KEY")
        if not key:
            raise DesignerError("anthropic designer: no API key. Set ANTHROPIC_API_KEY (or pass api_key=...) before "
                                "starting a run; to run without a network use the `scripted` or `replay` designer, or "
                                "`openai` with a local server", kind="config")
        try:
            import anthropic
        except ImportError as err:  # pragma: no cover - a declared dependency
            raise DesignerError(f"anthropic designer: the `anthropic` package is missing ({err}); "
                                "pip install anthropic", kind="config") from None
        self._sdk = anthropic
        self.model = model or os.environ.get("FCCA_MODEL") or DEFAULT_MODEL
        self.max_retries, self.timeout, self.max_tokens = int(max_retries), float(timeout), int(max_tokens)
        self.temperature = temperature
        self.client = anthropic.Anthropic(api_key=key, base_url=base_url, max_retries=self.max_retries,
                                          timeout=self.timeout)
        self.base_url = str(self.client.base_url).rstrip("/")

    def __repr__(self) -> str:
        return f"AnthropicDesigner(model={self.model!r}, base_url={self.base_url!r})"

    def design(self, request: DesignRequest) -> DesignReply:
        sdk = self._sdk
        messages = checked_messages(self.name, request)
        extra = {"extra_body": {"temperature": self.temperature}} if self.temperature is not None else {}
        if request.system:
            extra["system"] = request.system
        try:
            resp = self.client.messages.create(model=self.model, max_tokens=self.max_tokens, messages=messages,
                                               **extra)
        except sdk.APITimeoutError:
            raise timeout_error(self.name, self.base_url, self.timeout, self.max_retries) from None
        except sdk.APIStatusError as err:
            raise status_error(self.name, self.base_url, err.status_code, err.message, self.max_retries) from None
        except sdk.APIConnectionError as err:
            raise connection_error(self.name, self.base_url, err, self.max_retries) from None
        text = "".join(getattr(b, "text", "") for b in (resp.content or []) if getattr(b, "type", None) == "text")
        usage = None
        if resp.usage is not None:
            usage = {"input_tokens": resp.usage.input_tokens, "output_tokens": resp.usage.output_tokens}
        return DesignReply(text=text, source=find_python(text), model=resp.model or self.model, usage=usage,
                           stop_reason=resp.stop_reason)
